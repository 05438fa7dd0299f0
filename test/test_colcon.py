"""colcon (from PyPI) builds the ament_python package where ``ros2 run`` looks for it."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
EXECUTABLES = (
    "stance_detector",
    "load_estimator",
    "replay_bag",
    "estimate_csv",
    "import_csv",
    "reprocess_bag",
    "live_demo",
    "compile_kernels",
)


@pytest.mark.slow
def test_colcon_build_installs_executables_and_index(tmp_path: Path) -> None:
    colcon = Path(sys.executable).parent / "colcon"
    if not colcon.exists():
        found = shutil.which("colcon")
        if found is None:
            pytest.fail("colcon is not installed (it is pinned in requirements.txt)")
        colcon = Path(found)
    src = tmp_path / "ws" / "src" / "running_load"
    shutil.copytree(
        REPO,
        src,
        ignore=shutil.ignore_patterns(".venv", ".git", "build", "install", "log", "*.egg-info", "__pycache__", "data"),
    )
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1")
    # colcon runs setup.py with the interpreter on PATH: make it the venv's
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    res = subprocess.run(
        [str(colcon), "build"],
        cwd=tmp_path / "ws",
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    prefix = tmp_path / "ws" / "install" / "running_load"
    lib = prefix / "lib" / "running_load"
    for exe in EXECUTABLES:
        assert (lib / exe).is_file(), f"{exe} missing from {lib}: {sorted(p.name for p in lib.iterdir())}"
        assert os.access(lib / exe, os.X_OK)
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / "running_load").is_file()
    assert (prefix / "share" / "running_load" / "package.xml").is_file()
    assert (prefix / "share" / "running_load" / "config" / "params.yaml").is_file()
    assert (prefix / "share" / "running_load" / "launch" / "running_load.launch.py").is_file()
    # the README's commands as typed: colcon's setup puts <prefix>/bin (the wrappers) on PATH
    for exe in EXECUTABLES:
        assert os.access(prefix / "bin" / exe, os.X_OK), f"{exe} missing from {prefix / 'bin'}"
    assert any(p.name.startswith("path.") for p in (prefix / "share" / "running_load" / "hook").iterdir())
    # run one installed executable, with the environment colcon's setup would give it
    site = next((prefix / "lib").glob("python3*/site-packages"))
    run_env = dict(env, PYTHONPATH=f"{site}{os.pathsep}{env.get('PYTHONPATH', '')}")
    out = subprocess.run([str(lib / "import_csv"), "--help"], env=run_env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "force_plate" in out.stdout
    # sourcing colcon's setup, then the bare name, as the README types it
    setup_sh = tmp_path / "ws" / "install" / "setup.sh"
    out = subprocess.run(
        ["sh", "-c", f". {setup_sh} && command -v reprocess_bag && reprocess_bag --help"],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
    )
    assert (
        out.returncode == 0
        and str(prefix / "bin" / "reprocess_bag") in out.stdout
        and "usage: reprocess_bag" in out.stdout
    ), out.stderr
    out = subprocess.run(
        [
            str(lib / "import_csv"),
            str(REPO / "data/sample/alcantara2022_trial03_3.33mps_0deg.csv"),
            "-o",
            str(tmp_path / "bag"),
        ],
        env=run_env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "bag" / "metadata.yaml").is_file()
