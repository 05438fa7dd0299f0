"""launch/running_load.launch.py, tested as far as a machine without ``launch`` allows.

The ``launch`` and ``launch_ros`` packages are not installable from PyPI here, so the file is
compiled, then run against stand-ins of the few names it imports: it must start the package's real
executables with its real parameter file and remap the topics from its arguments. setup.py
installs it (share/running_load/launch), and colcon's build does (test_colcon.py).
"""

from __future__ import annotations

import ast
import sys
import types
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
LAUNCH = REPO / "launch" / "running_load.launch.py"


def _console_scripts() -> set[str]:
    tree = ast.parse((REPO / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == "entry_points":
            scripts = ast.literal_eval(node.value)["console_scripts"]
            return {s.split("=")[0].strip() for s in scripts}
    raise AssertionError("no entry_points in setup.py")


class _Recorded:
    """A stand-in that records how it was built."""

    def __init__(self, *args, **kwargs) -> None:
        self.args, self.kwargs = args, kwargs


class _Config(_Recorded):
    def __repr__(self) -> str:
        return f"LaunchConfiguration({self.args[0]!r})"


def _run_with_stand_ins(monkeypatch, share: Path):
    stubs = {
        "launch": {"LaunchDescription": _Recorded},
        "launch.actions": {"DeclareLaunchArgument": _Recorded},
        "launch.substitutions": {"LaunchConfiguration": _Config},
        "launch_ros": {},
        "launch_ros.actions": {"Node": _Recorded},
        "ament_index_python": {},
        "ament_index_python.packages": {"get_package_share_directory": lambda pkg: str(share / pkg)},
    }
    for name, attrs in stubs.items():
        mod = types.ModuleType(name)
        mod.__dict__.update(attrs)
        monkeypatch.setitem(sys.modules, name, mod)
    scope: dict = {"__name__": "running_load_launch"}
    exec(compile(LAUNCH.read_text(), str(LAUNCH), "exec"), scope)  # noqa: S102
    return scope["generate_launch_description"]()


def test_launch_file_compiles_and_is_installed() -> None:
    compile(LAUNCH.read_text(), str(LAUNCH), "exec")
    setup = (REPO / "setup.py").read_text()
    assert 'glob("launch/*.launch.py")' in setup and "share/{PACKAGE}/launch" in setup


def test_launch_file_starts_the_real_executables_with_the_real_params_file(monkeypatch, tmp_path: Path) -> None:
    desc = _run_with_stand_ins(monkeypatch, tmp_path / "share")
    entities = desc.args[0]
    arguments = {e.args[0]: e.kwargs for e in entities if not isinstance(e, _Recorded) or "executable" not in e.kwargs}
    nodes = [e.kwargs for e in entities if "executable" in e.kwargs]
    scripts = _console_scripts()
    assert {n["executable"] for n in nodes} == {"stance_detector", "load_estimator"} <= scripts
    assert all(n["package"] == "running_load" for n in nodes)
    # the parameter file's default is the installed config/params.yaml, which setup.py installs from config/
    default = Path(arguments["params_file"]["default_value"])
    assert default == tmp_path / "share" / "running_load" / "config" / "params.yaml"
    assert (REPO / "config" / default.name).is_file()
    assert set(arguments) == {"params_file", "imu_topic", "stance_topic"}
    for n in nodes:
        assert [repr(p) for p in n["parameters"]] == ["LaunchConfiguration('params_file')"]
        assert n["name"] == n["executable"]  # the node names the parameter file's sections use
    det = next(n for n in nodes if n["executable"] == "stance_detector")
    est = next(n for n in nodes if n["executable"] == "load_estimator")
    assert (
        {(a, repr(b)) for a, b in det["remappings"]}
        == {("imu", "LaunchConfiguration('imu_topic')"), ("stance", "LaunchConfiguration('stance_topic')")}
    )
    assert {(a, repr(b)) for a, b in est["remappings"]} == {("stance", "LaunchConfiguration('stance_topic')")}
    # the topics remapped are the nodes' real ones
    from running_load.messages.topics import IMU, STANCE

    assert (IMU.name, STANCE.name) == ("imu", "stance")
    assert "IMU.name" in (REPO / "running_load/nodes/stance_detector.py").read_text()
    assert "STANCE.name" in (REPO / "running_load/nodes/load_estimator.py").read_text()
