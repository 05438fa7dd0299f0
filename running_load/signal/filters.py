"""Signal helpers shared by segmentation, the models and the evaluation (no ROS import).

Imports only the vocabulary (gravity) and the compiled/plain switch (:mod:`running_load.compiled`): it
sits near the bottom of the layers (``docs/architecture.md``).
"""

from __future__ import annotations

import functools

import numpy as np
import numpy.typing as npt
import scipy.signal

from running_load import compiled

#: a 1-D (or 2-D) array of float64 samples
FloatArray = npt.NDArray[np.float64]


@functools.lru_cache(maxsize=32)
def lowpass_sos(order: int, cutoff_hz: float, rate_hz: float) -> FloatArray:
    """Butterworth low-pass design as second-order sections, cached.

    Designing costs more than filtering a stance, so every caller shares one cache of designs by
    ``(order, cutoff_hz, rate_hz)``.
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


@functools.lru_cache(maxsize=32)
def _sos_zi(sos_bytes: bytes, n_sections: int) -> FloatArray:
    return scipy.signal.sosfilt_zi(np.frombuffer(sos_bytes).reshape(n_sections, 6))


def sosfiltfilt(sos: FloatArray, x: npt.ArrayLike) -> FloatArray:
    """Zero-phase filter of a 1-D signal: scipy's ``sosfiltfilt`` (odd padding of its default length), the same numbers.

    Why compiled: the detector filters three short windows per stance and the fit one, and on a
    few hundred samples scipy's ``sosfiltfilt`` spends most of a call on argument handling, padding
    and its ``sosfilt_zi`` design rather than on the arithmetic. The kernel runs scipy's steps
    (odd extension, forward ``sosfilt`` from ``zi * x[0]``, backward from ``zi * y[-1]``, the same
    transposed direct form II in the same operation order), so the result is bit for bit scipy's
    (``test/test_compiled.py``); on the plain path it is scipy's.
    """
    xa = np.asarray(x, dtype=float)
    sos = np.ascontiguousarray(sos, dtype=float)
    if not compiled.ENABLED or xa.ndim != 1:
        return scipy.signal.sosfiltfilt(sos, xa)
    n_taps = 2 * len(sos) + 1 - min(int(np.sum(sos[:, 2] == 0)), int(np.sum(sos[:, 5] == 0)))
    edge = 3 * n_taps
    if xa.shape[0] <= edge or not np.all(sos[:, 3] == 1.0):
        return scipy.signal.sosfiltfilt(sos, xa)  # scipy's own error (too short) or normalisation
    return _sosfiltfilt_odd(sos, _sos_zi(sos.tobytes(), len(sos)), np.ascontiguousarray(xa), edge)


#: ``sosfiltfilt_fast``'s checks and ``zi`` per design, keyed by the design's identity (the arrays of ``lowpass_sos``)
_PLANS: dict[int, tuple[FloatArray, FloatArray, FloatArray | None, int]] = {}


def sosfiltfilt_fast(sos: FloatArray, x: FloatArray) -> FloatArray:
    """:func:`sosfiltfilt` with the per-design work done once: the same numbers.

    For the stance detector's compiled path, which filters two or three windows a stance with
    one design: on such windows the checks, the ``zi`` lookup and the conversions of
    :func:`sosfiltfilt` are most of its cost. ``x`` is 1-D float64.
    """
    plan = _PLANS.get(id(sos))
    if plan is None or plan[0] is not sos:
        sos_c = np.ascontiguousarray(sos, dtype=float)
        n_taps = 2 * len(sos_c) + 1 - min(int(np.sum(sos_c[:, 2] == 0)), int(np.sum(sos_c[:, 5] == 0)))
        usable = compiled.ENABLED and bool(np.all(sos_c[:, 3] == 1.0))
        zi = _sos_zi(sos_c.tobytes(), len(sos_c)) if usable else None
        if len(_PLANS) > 64:
            _PLANS.clear()
        plan = _PLANS[id(sos)] = (sos, sos_c, zi, 3 * n_taps)
    _, sos_c, zi, edge = plan
    if zi is None or x.shape[0] <= edge:
        return sosfiltfilt(sos, x)
    return _sosfiltfilt_odd(sos_c, zi, np.ascontiguousarray(x), edge)


@compiled.njit
def _sosfiltfilt_odd(
    sos: FloatArray, zi: FloatArray, x: FloatArray, edge: int
) -> FloatArray:  # pragma: no cover (compiled)
    n = x.shape[0]
    m = n + 2 * edge
    ext = np.empty(m)
    for i in range(edge):
        ext[i] = 2.0 * x[0] - x[edge - i]
        ext[edge + n + i] = 2.0 * x[n - 1] - x[n - 2 - i]
    for i in range(n):
        ext[edge + i] = x[i]
    n_sec = sos.shape[0]
    z = np.empty((n_sec, 2))
    y = np.empty(m)
    for rnd in range(2):
        src = ext if rnd == 0 else y
        start = src[0] if rnd == 0 else y[m - 1]
        for s in range(n_sec):
            z[s, 0] = zi[s, 0] * start
            z[s, 1] = zi[s, 1] * start
        for j in range(m):
            k = j if rnd == 0 else m - 1 - j
            xc = src[k]
            for s in range(n_sec):
                xn = sos[s, 0] * xc + z[s, 0]
                z[s, 0] = sos[s, 1] * xc - sos[s, 4] * xn + z[s, 1]
                z[s, 1] = sos[s, 2] * xc - sos[s, 5] * xn
                xc = xn
            y[k] = xc
    return y[edge : edge + n].copy()


__all__ = ["FloatArray", "level_crossing", "lowpass_sos", "sosfiltfilt", "sosfiltfilt_fast"]
