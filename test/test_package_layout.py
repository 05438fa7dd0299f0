"""The ament_python layout: package.xml and setup.py agree, setup.cfg installs where ros2 run looks.

(That the core imports no ROS module is checked with the layers, in ``test_architecture.py``.)
"""

from __future__ import annotations

import ast
import configparser
import xml.etree.ElementTree as ET
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _setup_kwargs() -> dict:
    tree = ast.parse((REPO / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "id", "") == "setup":
            out = {}
            for kw in node.keywords:
                try:
                    out[kw.arg] = ast.literal_eval(kw.value)
                except ValueError:
                    if isinstance(kw.value, ast.Name):
                        out[kw.arg] = kw.value.id
            return out
    raise AssertionError("no setup() call")


def test_package_xml_matches_setup_py() -> None:
    root = ET.parse(REPO / "package.xml").getroot()
    assert root.get("format") == "3"
    kw = _setup_kwargs()
    assert root.findtext("name") == "running_load" and kw["name"] == "PACKAGE"
    assert root.findtext("version") == kw["version"]
    assert root.findtext("description") == kw["description"]
    assert root.findtext("license") == kw["license"]
    assert root.findtext("maintainer") == kw["maintainer"]
    assert root.find("maintainer").get("email") == kw["maintainer_email"]
    deps = {e.text for e in root.findall("exec_depend")}
    assert {
        "rclpy",
        "sensor_msgs",
        "geometry_msgs",
        "std_msgs",
        "diagnostic_msgs",
        "python3-numpy",
        "python3-scipy",
    } <= deps
    assert root.find("export/build_type").text == "ament_python"


def test_setup_cfg_installs_into_lib_package() -> None:
    cfg = configparser.ConfigParser()
    cfg.read(REPO / "setup.cfg")
    assert cfg["develop"]["script_dir"] == "$base/lib/running_load"
    assert cfg["install"]["install_scripts"] == "$base/lib/running_load"
    assert (REPO / "resource" / "running_load").exists()


def test_bin_wrappers_put_every_console_script_on_path() -> None:
    """bin/ holds one wrapper per console script (setup.py installs them to <prefix>/bin, make venv to .venv/bin)."""
    import os

    scripts = {s.split("=")[0].strip() for s in _setup_kwargs_entry_points()}
    wrappers = {p.name for p in (REPO / "bin").iterdir()}
    assert wrappers == scripts
    for name in wrappers:
        path = REPO / "bin" / name
        assert os.access(path, os.X_OK), name
        assert 'lib/running_load/$(basename "$0")' in path.read_text()
    assert '("bin", sorted(glob("bin/*")))' in (REPO / "setup.py").read_text()
    assert "bin/* $(VENV)/bin/" in (REPO / "Makefile").read_text()


def _setup_kwargs_entry_points() -> list[str]:
    tree = ast.parse((REPO / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == "entry_points":
            return ast.literal_eval(node.value)["console_scripts"]
    raise AssertionError("no entry_points")
