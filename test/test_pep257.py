"""The ament_python lint test: pydocstyle (ament_pep257) over the package's docstrings.

The project writes Google-style docstrings (summary on the first line, ``Args:`` sections), so the
check uses pydocstyle's google convention; like ament's own default it does not require a
docstring on every module, class and function (D100-D107).
"""

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PATHS = ("running_load", "test", "launch", "lab", "setup.py")
#: nothing is left out
EXCLUDE: tuple[str, ...] = ()


def test_pep257() -> None:
    ament_pep257 = pytest.importorskip("ament_pep257.main")
    argv = [
        "--convention",
        "google",
        "--add-ignore",
        "D100",
        "D101",
        "D102",
        "D103",
        "D104",
        "D105",
        "D106",
        "D107",
        "--exclude",
        *(str(REPO / p) for p in EXCLUDE),
        "--",
        *(str(REPO / p) for p in PATHS),
    ]
    rc = ament_pep257.main(argv=argv)
    assert rc == 0, "Found code style errors / warnings (printed above)"
