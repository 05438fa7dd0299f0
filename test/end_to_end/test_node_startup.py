"""Starting the nodes as a ROS user does: integers for floats, one-line startup errors, the log lines.

Each bad parameter (a wrong type, out of range, not a choice, a parameter file without
``ros__parameters``, a malformed ``-p``) ends the node with one line naming it and exit code 2;
``-p body_mass_kg:=72`` runs; the nodes log a start line, a throttled line per step and an exit line.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy")

from live_harness import Harness, _start_pair, _stop, parameter_msg  # noqa: E402
from rcl_interfaces.srv import GetParameters, SetParameters  # noqa: E402

from running_load.signal.synthetic import running_stream  # noqa: E402

NO_ROS_PARAMETERS = "load_estimator:\n  ros_parameters:\n    body_mass_kg: 70.0\n"
NOT_A_MAPPING = "load_estimator:\n  ros__parameters: 3\n"
MISSPELT_NODE = "load_estimater:\n  ros__parameters:\n    body_mass_kg: 70.0\n"

BAD = [
    ("load_estimator", ["-p", "body_mass_kg:=-5.0"], "body_mass_kg"),
    ("load_estimator", ["-p", "body_mass_kg:=5.0"], "body_mass_kg"),  # below a runner's mass
    ("load_estimator", ["-p", "body_mass_kg:=abc"], "body_mass_kg"),
    ("load_estimator", ["-p", "model:=msdd"], "model"),
    ("load_estimator", ["-p", "n_starts:=2.5"], "n_starts"),
    ("load_estimator", ["-p", "body_mass_kg"], "body_mass_kg"),  # no value
    ("load_estimator", ["--params-file", "{no_ros_parameters}"], "ros__parameters"),
    ("load_estimator", ["--params-file", "{not_a_mapping}"], "params file"),
    ("load_estimator", ["--params-file", "{misspelt_node}"], "'load_estimater'"),  # rcl would ignore the section
    ("stance_detector", ["-p", "accel_units:=G"], "accel_units"),
    ("stance_detector", ["-p", "min_contact_s:=true"], "min_contact_s"),
]


@pytest.mark.parametrize(("node", "args", "named"), BAD, ids=[" ".join(a) for _, a, _ in BAD])
def test_a_bad_parameter_is_one_line_and_exit_2(tmp_path: Path, node: str, args: list[str], named: str) -> None:
    files = {"no_ros_parameters": tmp_path / "no_ros.yaml", "not_a_mapping": tmp_path / "not_map.yaml",
             "misspelt_node": tmp_path / "misspelt.yaml"}
    files["no_ros_parameters"].write_text(NO_ROS_PARAMETERS)
    files["not_a_mapping"].write_text(NOT_A_MAPPING)
    files["misspelt_node"].write_text(MISSPELT_NODE)
    args = [a.format(**{k: str(v) for k, v in files.items()}) for a in args]
    res = subprocess.run(
        [sys.executable, "-m", f"running_load.nodes.{node}", "--ros-args", *args],
        capture_output=True,
        text=True,
        timeout=60,
    )
    out = (res.stdout + res.stderr).strip()
    assert res.returncode == 2, out
    assert len(out.splitlines()) == 1, out
    assert out.startswith("error: invalid parameters:") and named in out and "Traceback" not in out


def _stream():
    s = running_stream(duration_s=6.0, start_s=1_700_000_000.0, seed=7)
    return (s.t_s * 1e9).round().astype("int64"), s.accel_mps2


@pytest.mark.slow
def test_integer_for_float_runs_and_the_nodes_say_what_they_do(harness: Harness, tmp_path: Path) -> None:
    """``-p body_mass_kg:=72`` (and a YAML 16, a SetParameters integer) is taken as the float."""
    params = tmp_path / "params.yaml"
    params.write_text("stance_detector:\n  ros__parameters:\n    accel_range_g: 16\n    qos_reliability: reliable\n")
    procs = _start_pair(tmp_path, ["--params-file", str(params)], ["-p", "body_mass_kg:=72"])
    try:
        harness.wait_for_graph(tmp_path)
        got = harness.call(
            GetParameters, "/load_estimator/get_parameters", GetParameters.Request(names=["body_mass_kg"])
        )
        assert got.values[0].double_value == 72.0
        res = harness.call(
            SetParameters,
            "/load_estimator/set_parameters",
            SetParameters.Request(parameters=[parameter_msg("body_mass_kg", 73)]),
        )
        assert res.results[0].successful, res.results[0].reason
        t_ns, acc = _stream()
        harness.publish(t_ns, acc, rate_factor=3.0)
        assert harness.wait_for(lambda: len(harness.steps) >= 8, 60)
        time.sleep(0.5)
    finally:
        codes = _stop(procs)
    det, est = (tmp_path / "det.log").read_text(), (tmp_path / "est.log").read_text()
    assert codes == [0, 0], det[-2000:] + est[-2000:]
    assert dict(zip(harness.steps[-1].name, harness.steps[-1].position))["body_mass_kg"] == 73.0
    # start: topics, model, body mass; per step (throttled to 1/s: fewer lines than steps); exit
    assert "listening on /imu" in det and "publishing /stance" in det
    assert "listening on /stance" in est and "model msd:constrained" in est and "body mass 72.0 kg" in est
    step_lines = [line for line in est.splitlines() if "]: step " in line]
    assert 1 <= len(step_lines) < len(harness.steps), est
    assert "contact" in step_lines[0] and "active" in step_lines[0]
    assert any("]: stance " in line for line in det.splitlines())
    assert "stopped:" in det and "stances published" in det
    assert f"{len(harness.steps)} steps published" in est
    assert "Traceback" not in det + est


@pytest.mark.slow
def test_log_steps_false_keeps_only_start_and_exit(harness: Harness, tmp_path: Path) -> None:
    quiet = ["-p", "log_steps:=false"]
    procs = _start_pair(tmp_path, [*quiet, "-p", "qos_reliability:=reliable"], [*quiet, "-p", "model:=direct"])
    try:
        harness.wait_for_graph(tmp_path)
        t_ns, acc = _stream()
        harness.publish(t_ns[:2000], acc[:2000], rate_factor=3.0)
        assert harness.wait_for(lambda: len(harness.steps) >= 3)
        time.sleep(0.3)
    finally:
        _stop(procs)
    est = (tmp_path / "est.log").read_text()
    assert "listening on" in est and "stopped:" in est
    assert not [line for line in est.splitlines() if "]: step " in line]


HANGING_TEARDOWN = """
import ctypes
import sys
import time
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from running_load.nodes import shutdown
from running_load.nodes.common import build, end, init, spin, stopped_while_starting

shutdown.SHUTDOWN_TIMEOUT_S = float(sys.argv[1])


class Stuck(Node):
    def __init__(self):
        super().__init__("stuck_teardown")

    def exit_line(self):
        return "stopped: 0 stances"

    def destroy_node(self):
        if sys.argv[2] == "holding the interpreter lock":
            ctypes.PyDLL(None).sleep(120)  # a C call that blocks and keeps the lock: no Python thread runs
        time.sleep(120)  # the middleware's teardown that never returns


def main():
    init(None)
    node = None
    try:
        node = build(Stuck)
        spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        if node is None:
            stopped_while_starting("stuck_teardown")
    finally:
        end(node)


main()
"""


@pytest.mark.slow
@pytest.mark.parametrize(
    ("timeout_s", "interrupts", "how", "said"),
    [
        (1.0, 1, "in Python", "did not end within 1 s; exiting without it"),  # the bound
        (
            60.0,
            2,
            "in Python",
            "was interrupted; exiting without it",
        ),  # a second Ctrl-C leaves at once, without a traceback
        # no Python thread can run: the C-level watchdog writes the stacks, then ends the process
        (1.0, 1, "holding the interpreter lock", "in destroy_node"),
    ],
)
def test_a_teardown_that_hangs_does_not_hang_the_exit(
    tmp_path: Path, timeout_s: float, interrupts: int, how: str, said: str
) -> None:
    script = tmp_path / "stuck.py"
    script.write_text(HANGING_TEARDOWN)
    log = tmp_path / "stuck.log"
    proc = subprocess.Popen(
        [sys.executable, str(script), str(timeout_s), how], stdout=log.open("w"), stderr=subprocess.STDOUT, text=True
    )
    try:
        deadline = time.monotonic() + 60
        while "started" not in log.read_text():  # up and spinning (rclpy installs its Ctrl-C handler in init)
            assert proc.poll() is None and time.monotonic() < deadline, log.read_text()
            time.sleep(0.1)
        t0 = time.monotonic()
        for _ in range(interrupts):
            proc.send_signal(signal.SIGINT)
            time.sleep(0.5)
        proc.wait(timeout=30)
        waited_s = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
    out = log.read_text()
    assert proc.returncode == 0, out
    assert "stopped: 0 stances" in out and said in out and "Traceback" not in out, out
    assert waited_s < 10.0, (waited_s, out)


HELD_LOCK = """
import ctypes
import sys
import time
from running_load.nodes.shutdown import exit_watchdog

code = int(sys.argv[1])
if sys.argv[2] == "hangs":
    with exit_watchdog(1.5, code) as armed:
        print("armed" if armed else "faulthandler only", flush=True)
        ctypes.PyDLL(None).sleep(60)  # a C call that keeps the interpreter lock
else:
    with exit_watchdog(1.0, code):
        pass  # the teardown ended: both timers cancelled
    time.sleep(2.5)
    print("alive", flush=True)
"""


@pytest.mark.slow
@pytest.mark.parametrize(("code", "body"), [(0, "hangs"), (3, "hangs"), (3, "ends")])
def test_a_tool_ends_with_its_code_while_a_thread_holds_the_interpreter_lock(
    tmp_path: Path, code: int, body: str
) -> None:
    """replay_bag and live_demo wrap their teardown with the code they will return; a caller goes on once it ended."""
    script = tmp_path / "held.py"
    script.write_text(HELD_LOCK)
    t0 = time.monotonic()
    res = subprocess.run([sys.executable, str(script), str(code), body], capture_output=True, text=True, timeout=30)
    waited_s = time.monotonic() - t0
    if body == "ends":
        assert res.returncode == 0 and res.stdout.strip() == "alive" and "Timeout" not in res.stderr, (
            res.stdout,
            res.stderr,
        )
        return
    assert res.stdout.strip() == "armed", res.stdout + res.stderr  # Linux: the POSIX timer, not faulthandler's exit
    assert res.returncode == code, res.stderr
    assert (
        "Timeout (0:00:00.500000)!" in res.stderr and "in <module>" in res.stderr
    ), res.stderr  # the stacks, a second before
    assert waited_s < 10.0, waited_s


INTERRUPTED_START = """
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from running_load.nodes.common import build, end, init, spin, stopped_while_starting


class Starting(Node):
    def __init__(self):
        super().__init__("starting")
        raise KeyboardInterrupt  # Ctrl-C while the kernels load (or compile, on a first start)


def main():
    init(None)
    node = None
    try:
        node = build(Starting)
        spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        if node is None:
            stopped_while_starting("starting_node")
    finally:
        end(node)


main()
"""


def test_a_node_stopped_while_starting_says_so(tmp_path: Path) -> None:
    """Ctrl-C during a node's construction (its warm-up): one line, exit 0, no traceback."""
    script = tmp_path / "starting_node.py"
    script.write_text(INTERRUPTED_START)
    res = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.stderr
    assert res.stderr.strip().splitlines() == [
        "[starting_node] stopped while starting: nothing was received or published"
    ]


@pytest.mark.slow
def test_the_demo_that_gets_no_step_fails(tmp_path: Path) -> None:
    """A demo on a recording without running (standing) shows no step: it says so and exits 1, not 0."""
    from running_load.signal.synthetic import standing_stream

    s = standing_stream(duration_s=3.0)
    csv = tmp_path / "standing.csv"
    rows = "\n".join(f"{t - s.t_s[0]:.4f},{a[0]:.5f},{a[1]:.5f},{a[2]:.5f}" for t, a in zip(s.t_s, s.accel_mps2))
    csv.write_text("time_s,acc_x,acc_y,acc_z\n" + rows + "\n")
    res = subprocess.run(
        [sys.executable, "-m", "running_load.cli.live_demo", str(csv), "--body-mass-kg", "70"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 1, res.stdout + res.stderr
    assert "summary: 0 steps received" in res.stdout and "error: no step came back from the nodes" in res.stderr
    assert "stance_detector: " in res.stderr and "Traceback" not in res.stderr  # the nodes' own lines say why


@pytest.mark.slow
def test_the_demo_names_the_node_that_did_not_start(tmp_path: Path) -> None:
    """A node that ends before it comes up (a bad parameter file): the demo says which, with its line, and exits 1."""
    import re

    params = (Path(__file__).resolve().parents[2] / "config" / "params.yaml").read_text()
    bad = tmp_path / "bad.yaml"
    bad.write_text(re.sub(r"(?m)^(\s*)model: .*$", r"\1model: msdd", params))
    sample = Path(__file__).resolve().parents[2] / "data" / "sample" / "alcantara2022_trial03_3.33mps_0deg.csv"
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "running_load.cli.live_demo",
            str(sample),
            "--body-mass-kg",
            "76.8",
            "--params-file",
            str(bad),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 1, res.stdout + res.stderr
    assert "error: load_estimator exited with 2 before it came up" in res.stderr
    assert (
        "load_estimator: error: invalid parameters: model must be one of" in res.stderr
        and "Traceback" not in res.stderr
    )


@pytest.mark.parametrize("node", ["stance_detector", "load_estimator"])
def test_help_describes_the_node_and_its_parameters_without_starting_it(node: str) -> None:
    from running_load.pipeline.config import NODE_DECLARED_PARAMS

    res = subprocess.run(
        [sys.executable, "-m", f"running_load.nodes.{node}", "--help"], capture_output=True, text=True, timeout=60
    )
    assert res.returncode == 0 and "listening on" not in res.stdout + res.stderr, res.stderr
    assert res.stdout.startswith(f"usage: {node} [--ros-args")
    for spec in NODE_DECLARED_PARAMS[node]:
        assert f"\n    {spec.name} = {spec.default!r}  ({spec.range_text() or 'any'}" in res.stdout, spec.name
    assert (
        "What you set:" in res.stdout and "``" not in res.stdout and ":mod:" not in res.stdout
    )  # plain text, no markup
    assert (
        node != "load_estimator" or "body_mass_kg = 0.0  ([20.0, 300.0] kg or 0 (unknown))" in res.stdout
    )  # 0 is a value it takes
    # after --ros-args it is rcl's to parse: an unknown ROS argument, one line and exit code 2
    bad = subprocess.run(
        [sys.executable, "-m", f"running_load.nodes.{node}", "--ros-args", "--help"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bad.returncode == 2 and bad.stderr.strip().splitlines() == [
        "error: unknown ROS argument(s) ['--help'] after --ros-args (-p NAME:=VALUE, --params-file FILE, -r FROM:=TO;"
        " --help goes before --ros-args)"
    ], bad.stderr


@pytest.mark.parametrize(
    "args, line",
    [
        (
            ["-m", "running_load.nodes.stance_detector"],
            "[stance_detector] stopped while starting: nothing was received or published",
        ),
        (["-m", "running_load.cli.reprocess_bag", "no_such.bag", "-o", "out"], "reprocess_bag: interrupted (Ctrl-C)"),
    ],
)
@pytest.mark.parametrize("inherited", ["default", "ignored"])
def test_ctrl_c_while_the_modules_load_is_one_line(tmp_path: Path, args: list[str], line: str, inherited: str) -> None:
    """Ctrl-C in the first second (numpy, scipy, numba, rclpy loading): the program's own line, no traceback.

    Also with SIGINT inherited ignored, as a program started with ``&`` from a script has it: the
    first SIGINT stops it (it was lost, and the node came up and ran until a second one).
    """
    proc = subprocess.Popen(
        [sys.executable, *args],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_sigint_default if inherited == "default" else _sigint_ignored,
    )
    time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise AssertionError("the first SIGINT did not stop it") from None
    assert err.strip().splitlines() == [line], err
    assert proc.returncode in (0, -signal.SIGINT)
    assert not (tmp_path / "out").exists()


def _sigint_default() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _sigint_ignored() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


#: stands for a library's optional import that a Ctrl-C interrupts inside a compiled module's
#: initialisation: pybind11 turns it into "ImportError: initialization failed" (measured in scipy's
#: HiGHS bindings), which the library either drops (``except ImportError``) or lets out
INTERRUPTED_IMPORT = """
import os, signal, sys, time

class CtrlCInAnImport:
    def find_spec(self, name, path=None, target=None):
        if name == "running_load.pipeline.config":
            sys.meta_path.remove(self)
            try:
                try:
                    os.kill(os.getpid(), signal.SIGINT)
                    time.sleep(0.5)  # the handler raises in here
                except KeyboardInterrupt as exc:
                    raise ImportError("initialization failed") from exc
            except ImportError:
                if os.environ["LIBRARY"] == "lets_it_out":
                    raise
        return None

sys.meta_path.insert(0, CtrlCInAnImport())
"""


@pytest.mark.parametrize("library", ["drops_it", "lets_it_out"])
def test_ctrl_c_that_a_library_turns_into_an_import_error_is_still_ctrl_c(tmp_path: Path, library: str) -> None:
    """The tool stops with its one line: not "no such bag" as if nothing was pressed, not an ImportError traceback."""
    (tmp_path / "sitecustomize.py").write_text(INTERRUPTED_IMPORT)
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")]),
        "LIBRARY": library,
    }
    res = subprocess.run(
        [sys.executable, "-m", "running_load.cli.reprocess_bag", "no_such.bag", "-o", "out"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
        preexec_fn=_sigint_default,
    )
    assert res.stderr.strip().splitlines() == ["reprocess_bag: interrupted (Ctrl-C)"], res.stderr
    assert res.returncode == -signal.SIGINT and not (tmp_path / "out").exists()  # the shell's 130, as for any Ctrl-C


def test_ctrl_c_in_a_program_that_imports_the_package_keeps_its_traceback(tmp_path: Path) -> None:
    """The hook speaks only for the package's own programs: a user's script keeps Python's behaviour."""
    script = "import time\nimport running_load\nprint('ready', flush=True)\ntime.sleep(30)\n"
    # also from a folder named like the package (a clone, a colcon src/running_load): "-c" is no script of it
    for cwd in (tmp_path, tmp_path / "running_load"):
        cwd.mkdir(exist_ok=True)
        proc = subprocess.Popen(
            [sys.executable, "-c", script],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            preexec_fn=_sigint_default,
            cwd=cwd,
        )
        assert proc.stdout.readline().strip() == "ready"
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
        assert "Traceback" in err and err.strip().endswith("KeyboardInterrupt"), (cwd, err)
