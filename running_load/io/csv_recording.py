"""Generic wearable CSV export: ``time_s, acc_x, acc_y, acc_z[, force_z][, force_left_z, force_right_z]``.

``time_s`` in seconds, strictly increasing; ``acc_*`` the sensor-frame specific force (m/s^2 or g,
gravity included); ``force_z`` an optional reference vertical force (N), ``force_left_z`` and
``force_right_z`` each foot's (a split treadmill; both or neither). Extra columns are ignored
(and named in :attr:`CsvRecording.extra_columns`, so that the tools can say so).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.errors import DataFormatError
from running_load.signal.filters import FloatArray

#: each foot's vertical force (N), both or neither
FOOT_COLUMNS = ("force_left_z", "force_right_z")
REQUIRED_COLUMNS = ("time_s", "acc_x", "acc_y", "acc_z")


@dataclass(frozen=True)
class CsvRecording:
    """A recording read from CSV.

    Attributes:
        t_s: stamps (s), strictly increasing.
        accel_mps2: specific force (m/s^2), shape (N, 3), sensor frame.
        force_n: reference vertical force (N), or None.
        bad_rows: ``(line number, reason)`` of every row left out.
        extra_columns: header names that are neither required nor a force column (not read).
        force_left_n / force_right_n: each foot's vertical force (N), or None.
    """

    t_s: FloatArray
    accel_mps2: FloatArray
    force_n: FloatArray | None
    bad_rows: list[tuple[int, str]] = field(default_factory=list)
    extra_columns: tuple[str, ...] = ()
    force_left_n: FloatArray | None = None
    force_right_n: FloatArray | None = None


#: over whole strides the mean specific force is g straight up, whatever the gait or mounting: a
#: norm of the mean below this (m/s^2) is a recording in g, above ``G * G_UNITS_LIMIT`` one in m/s^2
#: read as g (the stance detector's own test of the units uses the same 3.5)
G_UNITS_LIMIT = 3.5


def units_mismatch(accel_mps2: npt.ArrayLike, claimed: str) -> str | None:
    """Why acceleration converted from ``claimed`` units cannot be a body's specific force, or None.

    ``accel_mps2`` is already in m/s^2 (converted from ``claimed``); the norm of its mean over the
    recording is ~9.81 for a moving body in any orientation.
    """
    acc = np.asarray(accel_mps2, dtype=float).reshape(-1, 3)
    if not len(acc):
        return None
    norm = float(np.linalg.norm(np.mean(acc, axis=0)))
    if norm < G_UNITS_LIMIT:
        return f"the mean specific force is {norm:.2f} m/s^2 read as {claimed}, gravity is {G:.2f}: " + (
            "the values are in g (use --accel-units g)"
            if claimed == "mps2" and abs(norm - 1.0) < 0.5
            else "not a body's acceleration"
        )
    if norm > G * G_UNITS_LIMIT:
        return f"the mean specific force is {norm:.1f} m/s^2 read as {claimed}, gravity is {G:.2f}: " + (
            "the values are in m/s^2 (use --accel-units mps2)"
            if claimed == "g" and abs(norm / G - G) < 0.5 * G
            else "not a body's acceleration"
        )
    return None


def read_csv_recording(path: str | Path, accel_units: str = "mps2", max_bad_fraction: float = 0.01) -> CsvRecording:
    """Read a CSV recording, leaving out (and reporting) bad rows.

    Args:
        path: the CSV file.
        accel_units: ``"mps2"`` or ``"g"`` (converted with standard gravity).
        max_bad_fraction: more bad rows than this fraction is an error, not a drop.

    Raises:
        DataFormatError: missing file or columns, no good rows, or too many bad rows; the
            message names the first bad lines.
    """
    if accel_units not in ("mps2", "g"):
        raise DataFormatError(f"accel_units must be 'mps2' or 'g', got {accel_units!r}")
    p = Path(path)
    try:
        fh = open(p, newline="")
    except OSError as exc:
        raise DataFormatError(f"cannot open {p}: {exc.strerror}") from exc
    with fh:
        reader = csv.reader(fh)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise DataFormatError(f"{p} is empty") from None
        missing = [c for c in REQUIRED_COLUMNS if c not in header]
        if missing:
            raise DataFormatError(f"{p}: missing column(s) {missing}; header is {header}")
        idx = [header.index(c) for c in REQUIRED_COLUMNS]
        fidx = header.index("force_z") if "force_z" in header else None
        feet = [c for c in FOOT_COLUMNS if c in header]
        if len(feet) == 1:
            raise DataFormatError(f"{p}: column {feet[0]} without its pair ({' and '.join(FOOT_COLUMNS)} go together)")
        opt = ([fidx] if fidx is not None else []) + [header.index(c) for c in feet]
        rows: list[list[float]] = []
        bad: list[tuple[int, str]] = []
        last_t = -math.inf
        for line_no, row in enumerate(reader, start=2):
            if not row or all(not c.strip() for c in row):
                continue
            try:
                vals = [float(row[i]) for i in idx + opt]
            except (ValueError, IndexError):
                bad.append((line_no, f"non-numeric or missing value in {row!r}"))
                continue
            if not all(math.isfinite(v) for v in vals):
                bad.append((line_no, "non-finite value"))
                continue
            if vals[0] <= last_t:
                bad.append((line_no, f"time {vals[0]} not after {last_t}"))
                continue
            last_t = vals[0]
            rows.append(vals)
    n_total = len(rows) + len(bad)
    if not rows:
        raise DataFormatError(f"{p}: no usable rows" + (f"; first bad line {bad[0][0]}: {bad[0][1]}" if bad else ""))
    if len(bad) > max_bad_fraction * n_total:
        listed = ", ".join(f"line {n}: {why}" for n, why in bad[:5])
        raise DataFormatError(f"{p}: {len(bad)} of {n_total} rows are bad ({listed})")
    arr = np.asarray(rows, dtype=float)
    acc = arr[:, 1:4] * (G if accel_units == "g" else 1.0)
    extra = tuple(h for h in header if h not in REQUIRED_COLUMNS and h not in ("force_z", *FOOT_COLUMNS))
    k = 5 if fidx is not None else 4  # the first foot column in ``arr``
    return CsvRecording(
        t_s=arr[:, 0],
        accel_mps2=acc,
        force_n=arr[:, 4] if fidx is not None else None,
        bad_rows=bad,
        extra_columns=extra,
        force_left_n=arr[:, k] if feet else None,
        force_right_n=arr[:, k + 1] if feet else None,
    )
