"""Writing generated sections into a markdown report without touching the rest."""

from __future__ import annotations

from pathlib import Path


def timings_path(report: Path) -> Path:
    """Where the run times of a report's sections go: beside it, untracked (``*_timings.md`` in .gitignore).

    Times change from run to run; kept out of the report, a ``make validate`` that changes no
    figure leaves the tracked report as it was.
    """
    return report.with_name(f"{report.stem}_timings.md")


def replace_section(path: Path, name: str, text: str) -> None:
    """Replace (or append) the block between ``<!-- BEGIN name -->`` and ``<!-- END name -->``."""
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
