"""Every command of the README's shell blocks runs as typed, so that the README cannot drift from the code.

The blocks run in the README's order, in a temporary folder holding the repository's ``data/`` and
``config/``, with ``../shared`` beside it as beside the repository (the README's commands are typed
at the repository's root), after the README's setup:
``make venv`` and ``source .venv/bin/activate`` (the venv's ``bin/`` first on PATH). The colcon
block runs in a temporary workspace whose ``src/`` holds a copy of the repository, and the tools must
then be on PATH from its ``install/setup.bash``. A node (``stance_detector``, ``load_estimator``) is
started as in its own terminal and stopped with Ctrl-C (SIGINT) when the rest of its block is done;
the live block must connect as written: the estimator publishes steps of the replayed bag.
``make test`` is this suite (not run again); ``make demo`` runs and leaves nothing in the temporary
folder.
"""

from __future__ import annotations

import pytest

import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
VENV_BIN = Path(sys.executable).parent
NODES = ("stance_detector", "load_estimator")


def readme_blocks() -> list[list[str]]:
    """The README's ```bash blocks, as lists of command lines (comments and blank lines left out)."""
    blocks = re.findall(r"^```bash\n(.*?)^```", (REPO / "README.md").read_text(), flags=re.S | re.M)
    out = []
    for block in blocks:
        lines = [line.strip() for line in block.splitlines()]
        out.append([line for line in lines if line and not line.startswith("#")])
    return out


def test_readme_shows_the_setup_and_the_tools() -> None:
    commands = [line for block in readme_blocks() for line in block]
    assert "make venv" in " ".join(commands) and any(c.startswith("source .venv/bin/activate") for c in commands)
    for tool in ("import_csv", "estimate_csv", "reprocess_bag", "calibrate_athlete", "replay_bag", *NODES):
        assert any(c.startswith(tool + " ") for c in commands), tool
    assert any("colcon build" in c for c in commands)


def _env(tmp: Path) -> dict[str, str]:
    # PYTHONFAULTHANDLER: a node that does not end after Ctrl-C is sent SIGABRT, which then prints
    # every thread's stack into its log (a node hung after its exit line in 2 of about 8 full runs today: where?)
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1", MPLBACKEND="Agg", TMPDIR=str(tmp), PYTHONFAULTHANDLER="1")
    # what `source .venv/bin/activate` does
    env["VIRTUAL_ENV"] = str(VENV_BIN.parent)
    env["PATH"] = f"{VENV_BIN}{os.pathsep}{env.get('PATH', '')}"
    env.pop("PYTHONHOME", None)
    return env


def _run(line: str, cwd: Path, env: dict[str, str], timeout: float = 600) -> subprocess.CompletedProcess:
    res = subprocess.run(["bash", "-c", line], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert (
        res.returncode == 0
    ), f"README command failed ({res.returncode}): {line}\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}"
    return res


def _start_node(line: str, cwd: Path, env: dict[str, str], log: Path) -> subprocess.Popen:
    argv = shlex.split(line, comments=True)
    exe = shutil.which(argv[0], path=env["PATH"])
    assert exe is not None, f"{argv[0]} is not on PATH after the README's setup"
    proc = subprocess.Popen([exe, *argv[1:]], cwd=cwd, env=env, stdout=log.open("w"), stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 60
    while "listening on" not in log.read_text():
        assert proc.poll() is None, f"{line} exited with {proc.returncode}:\n{log.read_text()}"
        assert time.monotonic() < deadline, f"{line} did not come up:\n{log.read_text()}"
        time.sleep(0.1)
    return proc


def _stop_nodes(nodes: list[tuple[str, subprocess.Popen, Path]]) -> None:
    time.sleep(1.5)  # the last stance is fitted after its toe-off
    for _, proc, _ in nodes:
        proc.send_signal(signal.SIGINT)
    for line, proc, log in nodes:
        try:
            code = proc.wait(timeout=40)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGABRT)  # the stacks into the log, for the message below
            try:
                code = proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                code = proc.wait()
        text = log.read_text()
        assert code == 0 and "Traceback" not in text, f"{line} ended with {code}:\n{_stacks_first(text)}"
        assert "stopped:" in text, text[-2000:]


def _stacks_first(text: str) -> str:
    """A node's log for a failure message: a SIGABRT's thread stacks first, then the log's end.

    The long list of extension modules that follows the stacks is left out.
    """
    start = text.find("Fatal Python error")
    if start < 0:
        return text[-3000:]
    stacks = text[start:].split("Extension modules:")[0]
    return f"{stacks[:6000]}\n--- the log before it ---\n{text[:start][-2000:]}"


def _colcon_block(block: list[str], tmp: Path, env: dict[str, str]) -> None:
    ws = tmp / "ws"
    shutil.copytree(
        REPO,
        ws / "src" / "running_load",
        ignore=shutil.ignore_patterns(".venv", ".git", "build", "install", "log", "*.egg-info", "__pycache__", "data"),
    )
    script = " && ".join(block) + " && command -v reprocess_bag && reprocess_bag --help"
    res = _run(script, ws, env)
    assert str(ws / "install" / "running_load" / "bin" / "reprocess_bag") in res.stdout, res.stdout


@pytest.mark.slow
def test_every_readme_command_runs_as_typed(tmp_path: Path) -> None:
    work = tmp_path / "work"
    work.mkdir()
    for name in ("data", "config"):
        (work / name).symlink_to(REPO / name)
    # ../shared beside the repository (CI lays it there): the lab-data example reads its marker files
    if (REPO.parent / "shared").is_dir():
        (tmp_path / "shared").symlink_to(REPO.parent / "shared")
    env = _env(tmp_path / "tmp")
    (tmp_path / "tmp").mkdir()
    ran: list[str] = []
    live_logs: list[Path] = []
    for k, block in enumerate(readme_blocks()):
        if any(line.startswith("colcon build") for line in block):
            _colcon_block(block, tmp_path, env)
            ran += block
            continue
        nodes: list[tuple[str, subprocess.Popen, Path]] = []
        try:
            for line in block:
                word = line.split()[0]
                if line.startswith("source .venv/bin/activate"):
                    assert (VENV_BIN / "activate").is_file()  # _env() did what it does
                elif line.startswith("make "):
                    target = line.split()[1]
                    assert re.search(rf"^{target}:", (REPO / "Makefile").read_text(), flags=re.M), target
                    if target == "test":
                        continue  # this very suite
                    _run(f"make {target}", REPO, env)
                elif word in NODES:
                    log = tmp_path / f"block{k}_{word}_{len(nodes)}.log"
                    nodes.append((line, _start_node(line, work, env, log), log))
                    live_logs.append(log)
                else:
                    _run(line, work, env)
                ran.append(line)
        finally:
            if nodes:
                _stop_nodes(nodes)
    assert len(ran) >= 12, ran
    # the live block connected as written: the estimator fitted the replayed steps
    est = [p.read_text() for p in live_logs if "load_estimator" in p.name]
    assert any(re.search(r"stopped: (\d+) stances received, ([1-9]\d+) steps published", t) for t in est), est
    # make demo leaves nothing in the temporary folder
    assert list((tmp_path / "tmp").iterdir()) == []
    # and the outputs the README names are there
    assert (work / "athlete.yaml").is_file() and (work / "session" / "metrics.json").is_file()
