"""Every program the package installs names itself in its usage line as the user types it."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

SETUP = (Path(__file__).resolve().parents[2] / "setup.py").read_text()
SCRIPTS = re.findall(r'"(\w+) = (running_load\.[\w.]+):main"', SETUP)


def test_the_console_scripts_are_read() -> None:
    assert len(SCRIPTS) >= 10 and ("reprocess_bag", "running_load.cli.reprocess_bag") in SCRIPTS


@pytest.mark.parametrize("name, module", SCRIPTS)
def test_help_names_the_program_not_its_file(name: str, module: str) -> None:
    """``python -m running_load.cli.x --help`` and the installed ``x --help`` say the same: "usage: x ..."."""
    res = subprocess.run([sys.executable, "-m", module, "--help"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith(f"usage: {name} "), res.stdout[:200]
    assert ".py" not in res.stdout.splitlines()[0]
