"""The stance detector's running state in small parts (no ROS import).

Each part is per-sample or per-stance state with one job; :class:`~running_load.segmentation.detector.StanceDetector`
composes them. The per-sample methods are scalar Python on purpose: at one sample numpy's
per-call overhead is larger than the arithmetic.
"""

from __future__ import annotations

import collections
import heapq
import math
from typing import Any, Deque, Iterator

import numpy as np
import scipy.signal

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
import running_load.segmentation.kernels as kn
from running_load.signal.filters import FloatArray


class ReorderBuffer:
    """Samples that may arrive a little out of order, released in time order after a wait.

    Attributes:
        newest_t: the newest stamp offered so far.
    """

    def __init__(self) -> None:
        self._heap: list[tuple[float, int, Any]] = []
        self._seq = 0
        self.newest_t = -math.inf

    def holds(self, t: float) -> bool:
        """A sample with this stamp is waiting (a duplicate)."""
        return any(t == item[0] for item in self._heap)

    def offer(self, t: float, sample: Any) -> None:
        heapq.heappush(self._heap, (t, self._seq, sample))
        self._seq += 1
        self.newest_t = max(self.newest_t, t)

    def ready(self, window_s: float) -> Iterator[Any]:
        """The samples older than ``window_s`` behind the newest, oldest first."""
        while self._heap and self._heap[0][0] <= self.newest_t - window_s:
            yield heapq.heappop(self._heap)[2]

    def drain(self) -> Iterator[Any]:
        """Every waiting sample, oldest first (end of stream)."""
        while self._heap:
            yield heapq.heappop(self._heap)[2]


class CausalLowpass:
    """A 2nd-order Butterworth applied one sample at a time: ``sosfilt``'s transposed direct form II.

    ``scipy.signal.sosfilt`` costs about 220 us per call for one sample (measured here, most of
    it argument handling); this loop over the same scipy-designed sections costs about 2 us and
    gives the same numbers (test_detector.py checks it against ``sosfilt``).

    Attributes:
        lag_s: the filter's group delay at low frequency, sqrt(2) / (2 pi fc) (s).
    """

    def __init__(self) -> None:
        self.rows: list[tuple[float, ...]] = []
        self._init: list[tuple[float, float]] = []
        self._zi: list[list[float]] = []
        self.lag_s = 0.0

    def design(self, cutoff_hz: float, rate_hz: float) -> None:
        """The sections for this cut-off at this rate (clipped below Nyquist); the state restarts."""
        nyq = 0.5 * rate_hz
        fc = min(cutoff_hz, 0.9 * nyq)
        sos = scipy.signal.butter(2, fc / nyq, output="sos")
        self.rows = [tuple(float(v) for v in row) for row in sos]
        self._init = [(float(r[0]), float(r[1])) for r in scipy.signal.sosfilt_zi(sos)]
        self.lag_s = math.sqrt(2.0) / (2.0 * math.pi * fc)
        self._zi = []

    def restart(self) -> None:
        """The next sample starts the filter in its steady state (after a gap)."""
        self._zi = []

    def __call__(self, x: float) -> float:
        zi = self._zi
        if not zi:
            for row in self._init:
                zi.append([row[0] * x, row[1] * x])
        y = x
        for (b0, b1, b2, _a0, a1, a2), z in zip(self.rows, zi):
            out = b0 * y + z[0]
            z[0] = b1 * y - a1 * out + z[1]
            z[1] = b2 * y - a2 * out
            y = out
        return y


class AdaptiveLevels:
    """Flight baseline and stance peak of the filtered vertical signal.

    The minimum and maximum of each block (``level_block_s``), median over the last three blocks
    (independent of the detection itself). The baseline is not taken below free fall (0): the
    dips a rotating pelvis or upper trunk adds in flight would lower the hysteresis levels until
    the flight's bumps cross them.
    """

    def __init__(self) -> None:
        self._mins: Deque[float] = collections.deque(maxlen=3)
        self._maxs: Deque[float] = collections.deque(maxlen=3)
        self._start = math.nan
        self._lo = math.inf
        self._hi = -math.inf
        self._cache: tuple[float, float] | None = None

    def seed(self, low: float, high: float) -> None:
        """Levels before the first block ends (the warm-up's percentiles)."""
        self._mins.append(low)
        self._maxs.append(high)
        self._cache = None

    def update(self, t: float, f: float, block_s: float) -> None:
        """One filtered sample; a block closes after ``block_s``."""
        if math.isnan(self._start):
            self._start = t
        if f < self._lo:
            self._lo = f
        if f > self._hi:
            self._hi = f
        if t - self._start >= block_s:
            self._mins.append(self._lo)
            self._maxs.append(self._hi)
            self._cache = None
            self._start, self._lo, self._hi = t, math.inf, -math.inf

    def levels(self) -> tuple[float, float]:
        """``(baseline, peak)``."""
        if self._cache is None:
            self._cache = (max(float(np.median(self._mins)), 0.0), float(np.median(self._maxs)))
        return self._cache


class ForwardAxis:
    """The forward axis, signed: the horizontal force of a stance brakes first and propels second.

    The mean horizontal specific force of a stance's second half minus its first half points
    forward in every stance, while its sideways part changes sign with the foot; averaged over
    stances it is the forward direction. (The principal axis of the horizontal signal, used before,
    is the sideways sway at the upper back and at slow speeds.)
    """

    def __init__(self) -> None:
        self._drift: FloatArray | None = None
        self.axis: FloatArray | None = None  # unit, sensor frame; None until a stance showed it

    def update(self, t: FloatArray, acc: FloatArray, fv: FloatArray, up: FloatArray, td: float, to: float) -> None:
        """One stance: samples ``t``, specific force ``acc``, its vertical ``fv`` along ``up``, events."""
        self.update_horizontal(t, acc - fv[:, None] * up, up, td, to)

    def update_horizontal(
        self, t: FloatArray, h: FloatArray, up: FloatArray, td: float, to: float, compiled_path: bool = False
    ) -> None:
        """:meth:`update` given the horizontal part ``h`` of the specific force; ``compiled_path``: the halves' means in a kernel."""
        if compiled_path:
            # the same sums in one loop (kernels.half_means: 19 -> 1.5 us a stance)
            ok, d0, d1, d2 = kn.half_means(t, h, td, to)
            if not ok:
                return
            d = np.array([d0, d1, d2])
        else:
            mid = 0.5 * (td + to)
            first = h[(t >= td) & (t < mid)]
            second = h[(t >= mid) & (t <= to)]
            if not (len(first) and len(second)):
                return
            d = np.mean(second, axis=0) - np.mean(first, axis=0)
        d -= (d @ up) * up
        self._drift = d if self._drift is None else 0.8 * self._drift + 0.2 * d
        n = float(np.linalg.norm(self._drift))
        if n > 0.05 * G:
            self.axis = self._drift / n


__all__ = ["AdaptiveLevels", "CausalLowpass", "ForwardAxis", "ReorderBuffer"]
