"""Writing generated sections into a markdown report.

And their figures into a results file, without touching the rest.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

#: the results file beside the report: every section's figures by name (``make validate`` writes it)
FIGURES_NAME = "figures.json"
#: the figures are kept to this many significant digits (a run on another machine moves the fits by ~1e-6)
SIGNIFICANT_DIGITS = 6


def timings_path(report: Path) -> Path:
    """Where the run times of a report's sections go: beside it, untracked (``*_timings.md`` in .gitignore).

    Times change from run to run; kept out of the report, a ``make validate`` that changes no
    figure leaves the tracked report as it was.
    """
    return report.with_name(f"{report.stem}_timings.md")


def figures_path(report: Path) -> Path:
    """The results file beside a report."""
    return report.with_name(FIGURES_NAME)


def replace_section(path: Path, name: str, text: str, figures: Mapping[str, Any] | None = None) -> None:
    """Replace (or append) the block between ``<!-- BEGIN name -->`` and ``<!-- END name -->``; its figures likewise.

    ``figures``: the section's numbers by name (nested mappings of numbers), written to the results
    file beside the report (:func:`figures_path`) under ``name``.
    """
    begin, end = f"<!-- BEGIN {name} -->", f"<!-- END {name} -->"
    block = f"{begin}\n{text.rstrip()}\n{end}\n"
    old = path.read_text() if path.exists() else "# Validation on real recordings\n\n"
    if begin in old and end in old:
        head, rest = old.split(begin, 1)
        _, tail = rest.split(end, 1)
        new = head + block + tail.lstrip("\n")
    else:
        new = old.rstrip("\n") + "\n\n" + block
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(new)
    if figures is not None:
        write_figures(figures_path(path), name, figures)


def _rounded(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _rounded(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_rounded(v) for v in value]
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    v = float(value)
    if not math.isfinite(v):
        return None  # JSON has no NaN: a figure that could not be computed
    if isinstance(value, int) or v == 0.0:
        return value if isinstance(value, int) else 0.0
    return float(f"{v:.{SIGNIFICANT_DIGITS}g}")


def write_figures(path: Path, section: str, figures: Mapping[str, Any]) -> None:
    """Set one section of the results file (the others are kept)."""
    data = json.loads(path.read_text()) if path.exists() else {}
    data[section] = _rounded(figures)
    path.write_text(json.dumps(data, indent=1, sort_keys=True, allow_nan=False) + "\n")


def read_figures(path: Path) -> dict[str, Any]:
    """The results file (every section's figures)."""
    return json.loads(path.read_text())


def row_figures(
    rows: Iterable[Mapping[str, Any]], keys: Iterable[str], label: str = "label"
) -> dict[str, dict[str, Any]]:
    """Table rows as figures: ``{row[label]: {key: row[key]}}`` for the keys a row has."""
    wanted = list(keys)
    return {str(r[label]).strip("*"): {k: r[k] for k in wanted if k in r} for r in rows}


__all__ = [
    "FIGURES_NAME",
    "figures_path",
    "read_figures",
    "replace_section",
    "row_figures",
    "timings_path",
    "write_figures",
]
