"""The layers of ``docs/architecture.md``: the package's folders.

Every module lies in a documented layer's folder, nothing imports a higher layer, no import circle,
nothing below the nodes imports ROS, and the package imports nothing of the lab.

Imports are read from the source (every ``import`` statement, inside functions too), so a lazy
import counts like any other.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "running_load"
DOC = REPO / "docs" / "architecture.md"


def _documented_layers() -> tuple[tuple[str, str], ...]:
    """(layer, folder) of the table's rows, bottom to top; the package's own files are the folder ``.``."""
    rows = re.findall(r"^\| ([^|]+?) \| `([^`]+)`[^|]*\|", DOC.read_text(), flags=re.M)
    return tuple((name.strip(), folder.strip().strip("/") or ".") for name, folder in rows if name.strip() != "layer")


#: bottom to top; a module may import its own layer and the layers below
LAYERS = _documented_layers()
ROS_MODULES = (
    "rclpy",
    "builtin_interfaces",
    "diagnostic_msgs",
    "geometry_msgs",
    "rcl_interfaces",
    "rosgraph_msgs",
    "sensor_msgs",
    "std_msgs",
    "trajectory_msgs",
)


def _modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = list(path.relative_to(REPO).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _layer(module: str) -> int:
    """Rank of a module: its folder's layer (the package's own files: the ``.`` layer)."""
    parts = module.split(".")[1:]
    folder = parts[0] if parts and (len(parts) > 1 or (PACKAGE / parts[0]).is_dir()) else "."
    for rank, (_name, f) in enumerate(LAYERS):
        if f == folder:
            return rank
    raise AssertionError(f"{module} lies in no documented layer: add its folder to docs/architecture.md")


def _imports(path: Path) -> tuple[set[str], set[str]]:
    """(modules of the package, top-level names of other packages) that a file imports."""
    own, other = set(), set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
            names += [f"{node.module}.{a.name}" for a in node.names if f"{node.module}.{a.name}" in MODULES]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        for n in names:
            if n == "running_load" or n.startswith("running_load."):
                own.add(n)
            else:
                other.add(n.split(".")[0])
    return {n for n in own if n in MODULES and n != "running_load"}, other


GRAPH = {m: _imports(p)[0] for m, p in MODULES.items() if m != "running_load"}


def test_every_module_has_a_layer() -> None:
    for m in GRAPH:
        _layer(m)


def test_nothing_imports_a_higher_layer() -> None:
    up = [
        f"{m} ({LAYERS[_layer(m)][0]}) imports {d} ({LAYERS[_layer(d)][0]})"
        for m, deps in GRAPH.items()
        for d in deps
        if _layer(d) > _layer(m)
    ]
    assert up == []


def test_no_import_circle() -> None:
    state: dict[str, int] = {}
    circles: list[list[str]] = []

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        stack.append(m)
        for d in sorted(GRAPH.get(m, ())):
            if state.get(d) == 1:
                circles.append(stack[stack.index(d) :] + [d])
            elif d not in state:
                visit(d, stack)
        stack.pop()
        state[m] = 2

    for m in sorted(GRAPH):
        if m not in state:
            visit(m, [])
    assert circles == []


def test_nothing_below_the_nodes_imports_ros() -> None:
    """The core runs without ROS: only the nodes and the tools above them import rclpy or messages."""
    nodes = next(k for k, (name, _) in enumerate(LAYERS) if name == "nodes")
    offenders = sorted(
        f"{m} imports {n}"
        for m, p in MODULES.items()
        if m != "running_load" and _layer(m) < nodes
        for n in _imports(p)[1]
        if n in ROS_MODULES
    )
    assert offenders == []


def test_the_layers_are_the_package_folders() -> None:
    folders = {p.name for p in PACKAGE.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert {f for _, f in LAYERS} == folders | {"."}
    assert [name for name, _ in LAYERS][0] == "vocabulary" and len(LAYERS) == len(folders) + 1


def test_the_package_imports_nothing_of_the_lab() -> None:
    offenders = sorted(f"{m} imports {n}" for m, p in MODULES.items() for n in _imports(p)[1] if n == "lab")
    assert offenders == []
