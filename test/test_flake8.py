"""The ament_python lint test: flake8 over the package, with the project's settings from setup.cfg."""

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PATHS = ("running_load", "test", "launch", "lab", "setup.py")


def test_flake8() -> None:
    ament_flake8 = pytest.importorskip("ament_flake8.main")
    rc, errors = ament_flake8.main_with_errors(
        argv=["--config", str(REPO / "setup.cfg"), *(str(REPO / p) for p in PATHS)]
    )
    assert rc == 0, f"Found {len(errors)} code style errors / warnings:\n" + "\n".join(errors)
