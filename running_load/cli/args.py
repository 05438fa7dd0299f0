"""Command-line options that several tools share, built from the parameters' declarations."""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from running_load.segmentation.settings import DETECTOR_PARAMS

#: the detector's settings that a tool takes as options: the sensor's mounting and units
MOUNTING = ("vertical_axis", "ap_axis", "sensor_site", "accel_units")
_SPECS = {s.name: s for s in DETECTOR_PARAMS}


def add_mounting_options(parser: argparse.ArgumentParser, names: Sequence[str] = MOUNTING) -> None:
    """``--vertical-axis``, ``--ap-axis``, ``--sensor-site``, ``--accel-units``: the parameters' choices and texts.

    Unset (None) they leave the parameter file's value, or the default; :func:`mounting_overrides` collects them.
    """
    for name in names:
        spec = _SPECS[name]
        parser.add_argument(
            "--" + name.replace("_", "-"), choices=spec.choices, default=None,
            help=f"{spec.description} (default: {spec.default})",
        )


def mounting_overrides(args: argparse.Namespace, names: Sequence[str] = MOUNTING) -> dict[str, str]:
    """The mounting options given on the command line, by parameter name."""
    return {n: getattr(args, n) for n in names if getattr(args, n, None) is not None}


def axis_values_joined(argv: Sequence[str]) -> list[str]:
    """``--vertical-axis -z`` as ``--vertical-axis=-z``: argparse takes a value that starts with ``-`` for an option."""
    out: list[str] = []
    it = iter(argv)
    for arg in it:
        if arg in ("--vertical-axis", "--ap-axis"):
            value = next(it, None)
            out.append(arg if value is None else f"{arg}={value}")
        else:
            out.append(arg)
    return out


__all__ = ["MOUNTING", "add_mounting_options", "axis_values_joined", "mounting_overrides"]
