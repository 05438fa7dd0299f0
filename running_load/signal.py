"""Signal helpers shared by segmentation, the models and the evaluation (no ROS import).

Imports nothing of the package: it sits at the bottom of the layers (``docs/architecture.md``).
"""

from __future__ import annotations

import functools

import numpy as np
import numpy.typing as npt
import scipy.signal

#: a 1-D (or 2-D) array of float64 samples
FloatArray = npt.NDArray[np.float64]


@functools.lru_cache(maxsize=32)
def lowpass_sos(order: int, cutoff_hz: float, rate_hz: float) -> FloatArray:
    """Butterworth low-pass design as second-order sections, cached.

    Designing costs more than filtering a stance (measured 1.2 ms), so every caller shares one
    cache of designs by ``(order, cutoff_hz, rate_hz)``.
    """
    return scipy.signal.butter(order, cutoff_hz / (0.5 * rate_hz), output="sos")


def level_crossing(t0: float, t1: float, f0: float, f1: float, level: float) -> float:
    """The time at which the line through ``(t0, f0)`` and ``(t1, f1)`` reaches ``level``.

    Linear interpolation between two samples, the weight clipped to ``[0, 1]`` so that the answer
    stays between the two stamps; two equal values give ``t1``.
    """
    if f1 == f0:
        return float(t1)
    w = (level - f0) / (f1 - f0)
    return float(t0 + min(max(w, 0.0), 1.0) * (t1 - t0))


__all__ = ["FloatArray", "level_crossing", "lowpass_sos"]
