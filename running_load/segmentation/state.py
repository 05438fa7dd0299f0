"""The parts of the stance detector's state that live outside its kernel's arrays (no ROS import)."""

from __future__ import annotations

import math

import numpy as np
import scipy.signal

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
import running_load.segmentation.kernels as kn
from running_load.signal.filters import FloatArray


def detection_filter(
    cutoff_hz: float, rate_hz: float
) -> tuple[list[tuple[float, ...]], list[tuple[float, float]], float]:
    """The detection's causal low-pass: a 2nd-order Butterworth as sections, their steady-state start, its delay.

    Returns:
        The sections (``sosfilt``'s rows), ``sosfilt_zi``'s rows (the state for a unit input) and
        the filter's group delay at low frequency, ``sqrt(2) / (2 pi fc)`` (s). The cut-off is
        clipped below Nyquist.
    """
    nyq = 0.5 * rate_hz
    fc = min(cutoff_hz, 0.9 * nyq)
    sos = scipy.signal.butter(2, fc / nyq, output="sos")
    rows = [tuple(float(v) for v in row) for row in sos]
    zi = [(float(r[0]), float(r[1])) for r in scipy.signal.sosfilt_zi(sos)]
    return rows, zi, math.sqrt(2.0) / (2.0 * math.pi * fc)


class ForwardAxis:
    """The forward axis, signed: the horizontal force of a stance brakes first and propels second.

    The mean horizontal specific force of a stance's second half minus its first half points
    forward in every stance, while its sideways part changes sign with the foot; averaged over
    stances it is the forward direction. (The principal axis of the horizontal signal is the
    sideways sway at the upper back and at slow speeds.)
    """

    def __init__(self) -> None:
        self._drift: FloatArray | None = None
        self.axis: FloatArray | None = None  # unit, sensor frame; None until a stance showed it

    def update_horizontal(self, t: FloatArray, h: FloatArray, up: FloatArray, td: float, to: float) -> None:
        """One stance: samples ``t``, the horizontal part ``h`` of the specific force, the vertical ``up``, events."""
        ok, d0, d1, d2 = kn.half_means(t, h, td, to)
        if not ok:
            return
        d = np.array([d0, d1, d2])
        d -= (d @ up) * up
        self._drift = d if self._drift is None else 0.8 * self._drift + 0.2 * d
        n = float(np.linalg.norm(self._drift))
        if n > 0.05 * G:
            self.axis = self._drift / n


__all__ = ["ForwardAxis", "detection_filter"]
