"""Reference contacts from a recorded force (force plate or instrumented treadmill)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from running_load.constants import CONTACT_MERGE_GAP_S, CONTACT_THRESHOLD_N, MIN_REFERENCE_CONTACT_S
from running_load.errors import SettingsError
from running_load.signal.filters import level_crossing


@dataclass(frozen=True)
class ReferenceContact:
    """One contact seen by the force: stamps interpolated at the threshold crossings.

    Attributes:
        touchdown_s: upward threshold crossing (s).
        toeoff_s: downward threshold crossing (s).
        start_index: first sample above the threshold.
        stop_index: one past the last sample above the threshold.
    """

    touchdown_s: float
    toeoff_s: float
    start_index: int
    stop_index: int

    @property
    def contact_time_s(self) -> float:
        return self.toeoff_s - self.touchdown_s


def reference_contacts(
    t_s: npt.ArrayLike,
    force_n: npt.ArrayLike,
    threshold_n: float = CONTACT_THRESHOLD_N,
    min_contact_s: float = MIN_REFERENCE_CONTACT_S,
    merge_gap_s: float = CONTACT_MERGE_GAP_S,
) -> list[ReferenceContact]:
    """Find the complete contacts in a force signal.

    A contact is a run of samples above ``threshold_n`` (20 N, as in the papers). Runs separated by
    less than ``merge_gap_s`` are merged (force-plate noise around the threshold), runs shorter than
    ``min_contact_s`` are dropped, and runs touching the recording's first or last sample are
    incomplete and left out.

    Args:
        t_s: sample stamps (s), increasing.
        force_n: vertical force (N).
        threshold_n: contact threshold (N).
        min_contact_s: shortest contact kept (s).
        merge_gap_s: longest below-threshold gap merged into one contact (s).

    Returns:
        The contacts in time order.
    """
    t = np.asarray(t_s, dtype=float)
    f = np.asarray(force_n, dtype=float)
    if t.shape != f.shape or t.ndim != 1:
        raise SettingsError(f"t_s and force_n must be 1-D of equal length, got {t.shape} and {f.shape}")
    if not np.isfinite(threshold_n) or threshold_n <= 0:
        raise SettingsError(f"threshold_n must be finite and > 0, got {threshold_n!r}")
    above = np.nan_to_num(f, nan=-np.inf) > threshold_n
    edges = np.diff(np.r_[0, above.astype(np.int8), 0])
    starts = list(np.flatnonzero(edges == 1))
    stops = list(np.flatnonzero(edges == -1))
    runs: list[list[int]] = []
    for a, b in zip(starts, stops):
        if runs and t[a] - t[runs[-1][1] - 1] < merge_gap_s:
            runs[-1][1] = b
        else:
            runs.append([a, b])
    out: list[ReferenceContact] = []
    n = len(t)
    for a, b in runs:
        if a == 0 or b >= n:
            continue
        td = level_crossing(t[a - 1], t[a], f[a - 1], f[a], threshold_n)
        to = level_crossing(t[b - 1], t[b], f[b - 1], f[b], threshold_n)
        if to - td >= min_contact_s:
            out.append(ReferenceContact(td, to, int(a), int(b)))
    return out
