"""An offline, published-style baseline for stance events from a sacral accelerometer.

Events from the sensor's own vertical and anterior-posterior axes (after Auvinet et al. 2002 and
Lee et al. 2010): touch-down at the AP local maximum that precedes the braking dip, toe-off at the
AP local minimum that ends propulsion, each searched around the crossings of 25 % of the vertical
signal's range (5th to 95th percentile of the whole recording). It is offline (whole-recording
levels, zero-phase filtering) and needs the mounting to be known (which axis is AP); the streaming
:class:`~running_load.segmentation.detector.StanceDetector` needs neither.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import scipy.signal
from running_load.signal.filters import FloatArray


def _window_extremum(t: FloatArray, x: FloatArray, lo: float, hi: float, maximum: bool) -> float:
    """Stamp of the window's extremum (edges allowed, as in the published methods)."""
    idx = np.flatnonzero((t >= lo) & (t <= hi))
    if not len(idx):
        return float("nan")
    return float(t[idx[np.argmax(x[idx]) if maximum else np.argmin(x[idx])]])


def baseline_events(
    t_s: npt.ArrayLike, vertical: npt.ArrayLike, ap: npt.ArrayLike, cutoff_hz: float = 20.0
) -> list[tuple[float, float]]:
    """Return ``(touchdown_s, toeoff_s)`` pairs found in a whole recording."""
    t = np.asarray(t_s, dtype=float)
    rate = 1.0 / float(np.median(np.diff(t)))
    sos = scipy.signal.butter(2, min(cutoff_hz, 0.45 * rate) / (0.5 * rate), output="sos")
    v = scipy.signal.sosfiltfilt(sos, np.asarray(vertical, dtype=float))
    a = scipy.signal.sosfiltfilt(sos, np.asarray(ap, dtype=float))
    lo, hi = np.percentile(v, [5, 95])
    level = lo + 0.25 * (hi - lo)
    above = v > level
    ups = np.flatnonzero(np.diff(above.astype(np.int8)) == 1)
    downs = np.flatnonzero(np.diff(above.astype(np.int8)) == -1)
    out = []
    for k in ups:
        later = downs[downs > k]
        if not len(later):
            break
        j = int(later[0])
        td = _window_extremum(t, a, t[k] - 0.05, t[k] + 0.01, maximum=True)
        to = _window_extremum(t, a, t[j] - 0.02, t[j] + 0.04, maximum=False)
        if np.isfinite(td) and np.isfinite(to) and 0.08 <= to - td <= 0.45:
            out.append((td, to))
    return out
