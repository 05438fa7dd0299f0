"""How an output was made: the package's version, the input, the model, every parameter not at its default.

``reprocess_bag`` writes it as ``provenance.json`` beside its outputs and as the last section of
``summary.md``, so that a result read weeks later says which code, settings and recording made it.
"""

from __future__ import annotations

import datetime
import platform
import sys
from pathlib import Path
from typing import Any

from running_load import __version__, compiled
from running_load.pipeline.config import ALGORITHM_PARAMS


def _size_bytes(path: Path) -> int:
    """A file's size, or a folder's (a rosbag2 folder: every file in it)."""
    if path.is_dir():
        return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    return path.stat().st_size if path.exists() else 0


def non_defaults(params: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """The given parameters that differ from their declared defaults, per node (tuples as lists)."""
    out: dict[str, dict[str, Any]] = {}
    for node, specs in ALGORITHM_PARAMS.items():
        given = params.get(node, {})
        for spec in specs:
            if spec.name in given and given[spec.name] != spec.default:
                value = given[spec.name]
                out.setdefault(node, {})[spec.name] = list(value) if isinstance(value, tuple) else value
    return out


def provenance(
    source: Path, params: dict[str, dict[str, Any]], model_name: str, body_mass_kg: float | None, mass_note: str,
    imu_topic: str, reference_topic: str | None, argv: list[str] | None = None,
) -> dict[str, Any]:
    """The record of one run (JSON-ready)."""
    return {
        "package": "running_load",
        "version": __version__,
        "created_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "command": list(sys.argv if argv is None else argv),
        "input": {"path": str(source.resolve()), "size_bytes": _size_bytes(source), "imu_topic": imu_topic,
                  "reference_topic": reference_topic},
        "model": model_name,
        "body_mass_kg": body_mass_kg,
        "body_mass_source": mass_note or ("given" if body_mass_kg else "unknown"),
        "parameters_not_default": non_defaults(params),
        "compiled_kernels": compiled.ENABLED,
        "python": platform.python_version(),
        "platform": platform.platform(),
    }


def provenance_md(record: dict[str, Any]) -> list[str]:
    """The record as the last section of summary.md."""
    changed = record["parameters_not_default"]
    settings = "; ".join(
        f"{node}: " + ", ".join(f"`{k}` {v}" for k, v in values.items()) for node, values in changed.items()
    )
    src = record["input"]
    return [
        "",
        "## How this was made",
        "",
        f"- running_load {record['version']}, {record['created_utc']}, model `{record['model']}`"
        + ("" if record["compiled_kernels"] else " (plain Python kernels)") + ".",
        f"- Input: `{src['path']}` ({src['size_bytes']} bytes), IMU topic `{src['imu_topic']}`"
        + (f", reference `{src['reference_topic']}`" if src["reference_topic"] else "") + ".",
        f"- Parameters that differ from the defaults: {settings or 'none'}.",
        "- The same in `provenance.json`, with the command line.",
    ]


__all__ = ["non_defaults", "provenance", "provenance_md"]
