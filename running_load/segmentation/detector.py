"""Streaming stance detection from a trunk-worn IMU (no ROS import).

Samples (stamp, 3-axis specific force, optional orientation) go in one by one or in chunks, in
sensor time; completed stances come out soon after their toe-off. The result for a stream does not
depend on how it is chunked: every sample goes through the same per-sample path.

Pipeline, per accepted sample:

1. Checks: non-finite samples, duplicated or out-of-order stamps (a small reorder window is kept),
   gaps (the open stance is aborted), backwards time jumps (full reset), saturation at
   ``accel_range_g`` (the stance is flagged CLIPPED). Every drop is counted in :class:`DetectorCounters`.
2. Warm-up (``warmup_s``): units (m/s^2 or g, ``accel_units``), nominal rate, gravity direction
   and signal levels are estimated from the first samples, which are then processed, so no early
   step is lost.
3. Gravity: over whole strides the mean specific force is ``+g`` straight up, whatever the
   mounting (tilted, upside down). A slow exponential mean of the specific force (``gravity_tau_s``)
   gives the vertical; or the message's orientation when ``use_orientation`` is set.
4. Detection: hysteresis on the causally low-passed vertical specific force (``scipy.signal.sosfilt``
   with kept state), with levels that adapt to the runner's flight baseline and stance peak.
5. Event timing (``event_method``): ``ap_extrema`` (default) times touch-down at the local maximum of
   the anterior-posterior (AP) specific force that precedes the braking dip, and toe-off at its
   local minimum at the end of propulsion (sacral-accelerometer events, after Auvinet et al. 2002
   and Lee et al. 2010); ``vertical_levels`` uses crossings of the vertical signal near its flight
   baseline. Both run on a zero-phase filtered copy of the buffered window.
6. Plausibility: contact, flight and step durations within bounds, a refractory time, and a
   minimum stance amplitude: walking, standing or a sensor on a table yield no steps and the
   ``running`` flag stays False.
"""

from __future__ import annotations

import collections
import itertools
import math
import statistics
from dataclasses import dataclass, field
from typing import Deque, NamedTuple

import numpy as np
import numpy.typing as npt

from running_load import compiled
from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.errors import SettingsError
import running_load.segmentation.kernels as kn
from running_load.segmentation.foot import FootLabel, FootLabeller
from running_load.segmentation.settings import EDGE_LAG_REF_STEP_S, EDGE_LAG_STEP_RANGE_S, DetectorSettings
from running_load.signal.filters import (
    FloatArray, level_crossing, lowpass_sos, sosfiltfilt, sosfiltfilt_fast, vertical_excursion_m,
)
from running_load.segmentation.state import AdaptiveLevels, CausalLowpass, ForwardAxis, ReorderBuffer
from running_load.signal.stance import Stance, StanceFlag, shared_impulse_period, trunk_impulse

#: data kept past the toe-off search window for the zero-phase event filter, in its periods
#: (0.05 / 20 Hz = 2.5 ms; on the 21 shared trials 0.05 and 0.1 give the same events, 0.03 moves toe-off)
_SETTLE_PERIODS = 0.05
#: a fall below the OFF level this early in a contact ends it only if the signal stays low this long (s)
_DIP_MAX_S = 0.03
#: stances over which the toe-off cues' consistency is compared
_CUE_WINDOW = 10
#: stances over which the rhythm is judged, and its limits
_RHYTHM_WINDOW = 8  # the lags' rhythm reads up to rhythm_steps - 1 of them (settings.RHYTHM_STEPS_MAX)
_RHYTHM_MAX_CV = 0.25
_RHYTHM_MAX_REJECTED = 0.25


#: a trunk turns at a few rad/s in running (pelvis and upper trunk peaks 3-6 rad/s); a gyro reading above
#: this (1150 deg/s) is not a trunk's: deg/s sent as rad/s, or a sensor shaking loose
MAX_TRUNK_RATE_RADPS = 20.0


@dataclass
class DetectorCounters:
    """Everything the detector received, dropped or rejected (robot_localization style)."""

    samples_received: int = 0
    samples_accepted: int = 0
    dropped_non_finite: int = 0
    dropped_duplicate: int = 0
    dropped_out_of_order: int = 0
    dropped_units_refused: int = 0
    saturated_samples: int = 0
    gaps: int = 0
    time_resets: int = 0
    stances_emitted: int = 0
    stances_aborted_gap: int = 0
    stances_rejected_contact: int = 0
    stances_rejected_step: int = 0
    stances_rejected_amplitude: int = 0
    stances_rejected_partial: int = 0
    stances_at_sensor_gyro_implausible: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass
class DetectorStatus:
    """What the detector currently believes about the stream.

    Attributes:
        warmed_up: units, rate and gravity are estimated.
        units: ``mps2`` or ``g`` as received (None before warm-up).
        units_converted: the stream was in g and is converted (a warning to report).
        units_refused: the stream looked like g but ``accel_units`` is ``mps2``: nothing is detected.
        rate_hz: nominal sample rate.
        gravity_direction: unit vector of "up" in the sensor frame.
        tilt_deg: angle between "up" and the sensor's most aligned axis.
        upside_down: "up" points along that axis' negative direction.
        running: a valid stance was seen within ``running_timeout_s``.
        rhythm_trusted: the last stances make a steady rhythm: step times within 25 % of their
            median (coefficient of variation below ``_RHYTHM_MAX_CV``) and at most one in four
            candidate contacts rejected. A stream that is not steady (walking, stumbling, a
            loose sensor, a signal the detector misreads) keeps its steps but says so.
        rhythm_cv: coefficient of variation of the recent step times (NaN before 4 steps).
    """

    warmed_up: bool = False
    units: str | None = None
    units_converted: bool = False
    units_refused: bool = False
    rate_hz: float = float("nan")
    gravity_direction: tuple[float, float, float] = (float("nan"),) * 3
    tilt_deg: float = float("nan")
    upside_down: bool = False
    running: bool = False
    rhythm_trusted: bool = False
    rhythm_cv: float = float("nan")


class _Sample(NamedTuple):
    t: float
    a: tuple[float, float, float]
    q: tuple[float, float, float, float] | None
    w: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class DetectedStance:
    """A stance with the detector's context.

    Attributes:
        stance: the stance (window samples, events, step time, flags) for the load models.
        index: running count of emitted stances.
        declared_at_s: sensor stamp of the sample that completed it.
        tilt_deg: sensor tilt at that time.
        foot: left or right foot, with its confidence (empty without angular velocity).
        toeoff_cue: the cue that timed the toe-off (``free_fall_edges``: ``edge``, ``ap_minimum`` or
            ``free_fall_level``; ``level`` where that fell back to the vertical levels; empty for
            the other methods).
    """

    stance: Stance
    index: int
    declared_at_s: float
    tilt_deg: float
    foot: FootLabel = FootLabel(None, 0.0, math.nan)
    toeoff_cue: str = ""


def _up_from_quaternion(q: tuple[float, float, float, float]) -> FloatArray:
    """World +z expressed in the sensor frame, for a sensor-to-world quaternion (x, y, z, w)."""
    x, y, z, w = q
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    # third row of R(q): R^T e_z
    return np.array([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)])


@dataclass
class StanceDetector:
    """Streaming stance detector. Feed with :meth:`push` or :meth:`push_many`.

    Attributes:
        settings: the settings (replace with :meth:`update_settings` between steps).
        counters: drops and rejections so far.
        status: current units, rate, gravity and running state.
        compiled_path: run the per-sample steps in the compiled kernel (``segmentation.kernels``);
            False: the scalar Python path, the reference (the default follows ``RUNNING_LOAD_COMPILED``).
        compiled_completion: complete the stances with the compiled helpers (``segmentation.kernels``,
            the same numbers); False: the plain numpy helpers, the reference; None: as ``compiled_path``.
            Apart from ``compiled_path`` only so that the two can be compared on one per-sample path
            (``lab/benchmarks/bench_detector_completions.py``, ``test/test_detector_kernel.py``).
    """

    settings: DetectorSettings = field(default_factory=DetectorSettings)
    counters: DetectorCounters = field(default_factory=DetectorCounters)
    status: DetectorStatus = field(default_factory=DetectorStatus)
    compiled_path: bool = field(default_factory=lambda: compiled.ENABLED, repr=False, compare=False)
    compiled_completion: bool | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        self._compiled_completion = self.compiled_path if self.compiled_completion is None else self.compiled_completion
        self._reset_stream()

    # ----------------------------------------------------------------------------------- state
    def _reset_stream(self) -> None:
        """Forget the stream (start, backwards time jump): counters are kept."""
        self._reorder = ReorderBuffer()
        self._last_t = -math.inf
        self._warm: list[_Sample] = []
        self._buf: Deque[tuple[float, float, float, float, float]] = collections.deque()  # t, ax, ay, az, fv
        self._scale = 1.0
        self._gvec: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._levels = AdaptiveLevels()
        self._lowpass = CausalLowpass()  # the detection filter, designed at the end of the warm-up
        self._gap_s = math.inf
        self._saturation_mps2 = math.inf
        self._fixed_up: tuple[float, float, float] | None = None
        if self.settings.vertical_axis != "auto":
            self._fixed_up = _axis_unit(self.settings.vertical_axis)
        self._forward_axis = ForwardAxis()
        # the compiled path keeps the per-sample state in arrays; the attributes here mirror its
        # scalars between kernel calls (_kernel_in, _kernel_out), and it replaces the deque, the
        # levels and the reorder buffer (the low-pass object only designs the filter)
        self._ks: kn.KernelState | None = None
        self._attrs_newer = True  # the kernel's scalars are to be loaded from the attributes
        if self.compiled_path:
            self._ks = kn.KernelState()
            self._buf = self._ks  # type: ignore[assignment]
            self._levels = self._ks  # type: ignore[assignment]
            self._one = np.zeros((1, kn.IN_COLS))  # push's one-sample chunk
            self._one_row = self._one[0]
        self._in_contact = False
        self._rise_t = math.nan
        self._fall_t = math.nan
        self._dip_t = math.nan  # OFF crossing of a stance still too short to have ended
        self._open_clipped = 0
        self._open_gap = False
        self._prev_fv = math.nan
        self._prev_t = math.nan
        self._last_td = math.nan
        self._last_valid_t = -math.inf
        self._seen_flight = False
        self._open_started_after_flight = False
        self._gap_end_t = -math.inf  # first sample after the last gap: no stance window may reach before it
        self._feet = FootLabeller()
        self._rhythm: Deque[float] = collections.deque(maxlen=_RHYTHM_WINDOW)  # step time, or NaN: a rejected contact
        self._cue_ct: Deque[tuple[float, float, float]] = collections.deque(maxlen=_CUE_WINDOW)  # contact time by each toe-off cue
        self.status = DetectorStatus()

    def reset(self) -> None:
        """Forget the stream and zero the counters."""
        self.counters = DetectorCounters()
        self._reset_stream()

    def update_settings(self, settings: DetectorSettings) -> None:
        """Apply new settings from the next sample on (an open stance is kept)."""
        rate_dependent = (
            settings.detect_cutoff_hz != self.settings.detect_cutoff_hz
            or settings.accel_units != self.settings.accel_units
            or settings.use_orientation != self.settings.use_orientation
        )
        self.settings = settings
        if rate_dependent:
            self._reset_stream()

    @property
    def declaration_pending(self) -> bool:
        """A stance's toe-off search is running: the stance is declared within ``to_search_s`` of stream time.

        A live node that batches its input (sleeps between wake-ups) stays awake while this holds,
        so that the sample which completes the search is handled as it arrives.
        """
        ks = self._ks
        if ks is not None and not self._attrs_newer:
            return not math.isnan(float(ks.fs[kn.F_FALL_T]))
        return not math.isnan(self._fall_t)

    # ------------------------------------------------------------------------------- ingestion
    def push(
        self,
        t_s: float,
        accel: tuple[float, float, float] | npt.ArrayLike,
        orientation: tuple[float, float, float, float] | None = None,
        gyro: tuple[float, float, float] | None = None,
    ) -> list[DetectedStance]:
        """Feed one sample; return the stances it completed (usually none).

        ``gyro`` is the angular velocity (rad/s, sensor frame) when the IMU reports it: it labels
        the feet.
        """
        if self._ks is not None:
            # one row through the kernel: cheaper than the scalar path (lab/benchmarks/bench_reprocess.py)
            if isinstance(accel, (tuple, list)) and len(accel) == 3:
                ax, ay, az = float(accel[0]), float(accel[1]), float(accel[2])
            else:
                ax, ay, az = (float(v) for v in np.asarray(accel, dtype=float).reshape(3))
            row = self._one_row
            row[0:4] = (float(t_s), ax, ay, az)
            has_q, has_w = orientation is not None, gyro is not None
            if has_q:
                row[4:8] = orientation
            if has_w:
                row[8:11] = gyro
            ks = self._ks
            if ks.settings is not self.settings or self._attrs_newer:
                return self._run_kernel(self._one, has_q, has_w)
            code = self._kernel_counts(kn.run(self._one, 0, has_q, has_w, ks.cs, ks.fs, ks.ist, ks.ring, ks.reorder, ks.warm))
            return [] if code == kn.EV_END else self._run_kernel(self._one, has_q, has_w, code=code)
        self.counters.samples_received += 1
        if isinstance(accel, (tuple, list)) and len(accel) == 3:
            ax, ay, az = float(accel[0]), float(accel[1]), float(accel[2])
        else:
            ax, ay, az = (float(v) for v in np.asarray(accel, dtype=float).reshape(3))
        t = float(t_s)
        if not (math.isfinite(t) and math.isfinite(ax) and math.isfinite(ay) and math.isfinite(az)):
            self.counters.dropped_non_finite += 1
            return []
        if orientation is not None and not all(math.isfinite(v) for v in orientation):
            orientation = None
        if gyro is not None:
            gyro = (float(gyro[0]), float(gyro[1]), float(gyro[2]))
            if not all(math.isfinite(v) for v in gyro):
                gyro = None
        out: list[DetectedStance] = []
        if t < self._reorder.newest_t - self.settings.time_jump_reset_s:
            # looped replay, /clock reset: the open step is dropped, the stream starts again
            self.counters.time_resets += 1
            self._reset_stream()
        if t <= self._last_t:
            if t == self._last_t:
                self.counters.dropped_duplicate += 1
            else:
                self.counters.dropped_out_of_order += 1
            return out
        if self._reorder.holds(t):
            self.counters.dropped_duplicate += 1
            return out
        self._reorder.offer(t, _Sample(t, (ax, ay, az), orientation, gyro))
        for s in self._reorder.ready(self.settings.reorder_window_s):
            out.extend(self._release(s))
        return out

    def push_many(
        self,
        t_s: npt.ArrayLike,
        accel: npt.ArrayLike,
        orientation: npt.ArrayLike | None = None,
        gyro: npt.ArrayLike | None = None,
    ) -> list[DetectedStance]:
        """Feed a chunk of samples (stamps (N,), accel (N, 3), orientation (N, 4), gyro (N, 3) or None)."""
        t = np.asarray(t_s, dtype=float).reshape(-1)
        a = np.asarray(accel, dtype=float).reshape(-1, 3)
        if len(t) != len(a):
            raise SettingsError(f"push_many needs as many stamps as samples, got {len(t)} and {len(a)}")
        q = None if orientation is None else np.asarray(orientation, dtype=float).reshape(-1, 4)
        g = None if gyro is None else np.asarray(gyro, dtype=float).reshape(-1, 3)
        if g is not None and len(g) != len(t):
            raise SettingsError(f"push_many needs as many gyro rows as samples, got {len(g)} and {len(t)}")
        if q is not None and len(q) != len(t):
            raise SettingsError(f"push_many needs as many orientation rows as samples, got {len(q)} and {len(t)}")
        if self._ks is not None:
            x = np.empty((len(t), kn.IN_COLS))
            x[:, 0] = t
            x[:, 1:4] = a
            x[:, 4:8] = math.nan if q is None else q
            x[:, 8:11] = math.nan if g is None else g
            return self._run_kernel(x, q is not None, g is not None)
        out: list[DetectedStance] = []
        qs = [None] * len(t) if q is None else [tuple(row) for row in q.tolist()]
        ws = [None] * len(t) if g is None else [tuple(row) for row in g.tolist()]
        for tk, ak, qk, wk in zip(t.tolist(), a.tolist(), qs, ws):
            out.extend(self.push(tk, ak, qk, wk))
        return out

    def flush(self) -> list[DetectedStance]:
        """End of stream: release the reorder window and complete a stance whose toe-off was seen.

        A stance still in contact at the end is incomplete and is counted, not emitted.
        """
        out = self._drain_reorder()
        if self.status.warmed_up and math.isfinite(self._fall_t):
            pending, self._fall_t = self._fall_t, math.nan
            out.extend(self._complete(pending, self._last_t))
        elif self._in_contact:
            self.counters.stances_rejected_partial += 1
            self._in_contact = False
        return out

    # ------------------------------------------------------------------------- compiled path
    def _run_kernel(
        self, x: FloatArray, has_q: bool, has_w: bool, mirror: bool = False, code: int | None = None
    ) -> list[DetectedStance]:
        """Feed the rows of ``x`` (``kernels.IN_COLS`` columns) through the kernel; Python runs only at its events.

        Between calls the kernel's arrays hold the per-sample state: the attributes mirror it
        while Python code runs at an event (``_complete``, the warm-up, a reset) and, with
        ``mirror``, after the call (the flush reads and writes them next); ``counters`` and
        ``status`` are current after every call. Only the mirrored attributes may be changed
        between calls, and only by code that sets ``_attrs_newer`` (the flush's drain does).
        ``code``: the event of a first kernel call on ``x`` already made (``push``'s fast path).
        """
        ks = self._ks
        assert ks is not None
        if code is None:
            if ks.settings is not self.settings:
                self._kernel_settings()
            if self._attrs_newer:
                self._kernel_in()
            code = self._kernel_counts(kn.run(x, 0, has_q, has_w, ks.cs, ks.fs, ks.ist, ks.ring, ks.reorder, ks.warm))
        out: list[DetectedStance] = []
        while True:
            if code == kn.EV_END:
                if mirror:
                    self._kernel_out()
                    self._attrs_newer = True
                return out
            self._kernel_out()
            i0 = int(ks.ist[kn.I_CURSOR])
            if code == kn.EV_COMPLETE:
                out.extend(self._complete(float(ks.fs[kn.F_EV_PENDING]), float(ks.fs[kn.F_EV_TNOW])))
            elif code == kn.EV_JUDGE_NAN:
                self._judge_rhythm(math.nan)
            elif code == kn.EV_RESET:
                # looped replay, /clock reset: the open step is dropped, the stream starts again at row i0
                self.counters.time_resets += 1
                self._reset_stream()
                ks = self._ks
                assert ks is not None
                self._kernel_settings()
            elif code == kn.EV_WARM_DONE:
                out.extend(self._finish_warmup())
            else:
                ks.grow(code)
            self._kernel_in()
            code = self._kernel_counts(kn.run(x, i0, has_q, has_w, ks.cs, ks.fs, ks.ist, ks.ring, ks.reorder, ks.warm))

    def _kernel_settings(self) -> None:
        """The kernel's copy of the settings and of the detection filter (when they change)."""
        ks = self._ks
        assert ks is not None
        st = self.settings
        cs = ks.cs
        cs[kn.C_REORDER_S] = st.reorder_window_s
        cs[kn.C_TIME_JUMP_S] = st.time_jump_reset_s
        cs[kn.C_GRAVITY_TAU_S] = st.gravity_tau_s
        cs[kn.C_USE_ORIENTATION] = float(st.use_orientation)
        cs[kn.C_BUFFER_S] = st.buffer_s
        cs[kn.C_LEVEL_BLOCK_S] = st.level_block_s
        cs[kn.C_MIN_RANGE] = st.min_range_g * G
        cs[kn.C_ON_FRACTION] = st.on_fraction
        cs[kn.C_OFF_FRACTION] = st.off_fraction
        cs[kn.C_MIN_STEP_S] = st.min_step_s
        cs[kn.C_MIN_CONTACT_S] = st.min_contact_s
        cs[kn.C_DIP_MAX_S] = _DIP_MAX_S
        # the same expressions as _process evaluates per sample: the same doubles
        cs[kn.C_COMPLETE_AFTER_S] = st.to_search_s + _SETTLE_PERIODS / st.event_cutoff_hz - self._lowpass.lag_s
        cs[kn.C_LONG_CONTACT_S] = st.max_contact_s + st.td_search_s
        cs[kn.C_RUNNING_TIMEOUT_S] = st.running_timeout_s
        cs[kn.C_WARMUP_S] = st.warmup_s
        rows = self._lowpass.rows
        if len(rows) > 8:
            raise SettingsError(f"the detection filter has {len(rows)} sections, the kernel holds 8")
        cs[kn.C_N_SECTIONS] = len(rows)
        for k, row in enumerate(rows):
            cs[kn.C_SOS + 6 * k : kn.C_SOS + 6 * k + 6] = row
        for k, zi in enumerate(self._lowpass._init):
            cs[kn.C_SOS + 6 * len(rows) + 2 * k : kn.C_SOS + 6 * len(rows) + 2 * k + 2] = zi
        ks.settings = st

    def _kernel_in(self) -> None:
        """The attributes' scalars into the kernel's state (Python may have changed them)."""
        ks = self._ks
        assert ks is not None
        up = self._fixed_up or (0.0, 0.0, 0.0)
        ks.fs[: kn.F_GAP_END_T + 1] = (
            self._last_t, self._scale, *self._gvec, self._gap_s, self._saturation_mps2, *up,
            self._rise_t, self._fall_t, self._dip_t, self._prev_fv, self._prev_t, self._last_td,
            self._last_valid_t, self._gap_end_t,
        )  # fmt: skip
        status = self.status
        ks.ist[: kn.I_RUNNING + 1] = (
            self._in_contact, self._open_clipped, self._open_gap, self._seen_flight,
            self._open_started_after_flight, self._fixed_up is not None, status.warmed_up,
            status.units_refused, status.running,
        )  # fmt: skip
        self._attrs_newer = False

    def _kernel_out(self) -> None:
        """The kernel's scalars into the attributes, its counts into the counters."""
        ks = self._ks
        assert ks is not None
        f = ks.fs[: kn.F_GAP_END_T + 1].tolist()
        (self._last_t, self._scale, gx, gy, gz, self._gap_s, self._saturation_mps2, _, _, _,
         self._rise_t, self._fall_t, self._dip_t, self._prev_fv, self._prev_t, self._last_td,
         self._last_valid_t, self._gap_end_t) = f  # fmt: skip
        self._gvec = (gx, gy, gz)
        i = ks.ist[: kn.I_RUNNING + 1].tolist()
        self._in_contact, self._open_gap, self._seen_flight = bool(i[0]), bool(i[2]), bool(i[3])
        self._open_clipped = i[1]
        self._open_started_after_flight = bool(i[4])
        self.status.warmed_up, self.status.units_refused = bool(i[6]), bool(i[7])

    def _kernel_counts(self, r: int) -> int:
        """What the kernel changed that others read between calls (counters, ``status.running``, the feet); returns the event.

        ``r`` is :func:`kernels.run`'s packed return value.
        """
        c = self.counters
        c.samples_received += r >> kn.RET_RECEIVED_SHIFT
        c.samples_accepted += (r >> kn.RET_ACCEPTED_SHIFT) & (kn.RET_COUNT_MAX - 1)
        if r & kn.RET_SYNC:
            ks = self._ks
            assert ks is not None
            ist = ks.ist
            self.status.running = bool(ist[kn.I_RUNNING])
            if ist[kn.I_FEET_RESET]:
                ist[kn.I_FEET_RESET] = 0
                self._feet.reset()  # the feet cannot be counted across a gap
            for name, k in zip(kn.COUNTERS, ist[kn.I_COUNT :].tolist()):
                if k:
                    setattr(c, name, getattr(c, name) + k)
            ist[kn.I_COUNT :] = 0
        return r & kn.EV_MASK

    def _drain_reorder(self) -> list[DetectedStance]:
        """End of stream: every sample still in the reorder window, released and processed in time order."""
        out: list[DetectedStance] = []
        ks = self._ks
        if ks is None:
            for s in self._reorder.drain():
                out.extend(self._release(s))
            return out
        try:
            while ks is not None and ks.ist[kn.I_N_REORDER] > 0:
                if ks.settings is not self.settings:
                    self._kernel_settings()
                ks.cs[kn.C_REORDER_S] = -math.inf  # every waiting sample is ready (the warm-up's end rebuilds cs)
                out.extend(self._run_kernel(np.empty((0, kn.IN_COLS)), False, False, mirror=True))
                ks = self._ks
        finally:
            if self._ks is not None:
                self._ks.settings = None  # rebuilt, with the real window, at the next call
        return out

    def _window_since(self, lo_t: float) -> FloatArray:
        """The buffered rows (t, ax, ay, az, fv, wx, wy, wz) with ``t >= lo_t``, oldest first, as a new (n, 8) array."""
        if self._ks is not None:
            return self._ks.window_since(lo_t)
        # from the right: converting the whole buffer_s deque cost ~1 ms a stance
        return np.array(list(itertools.takewhile(lambda row: row[0] >= lo_t, reversed(self._buf)))[::-1])

    # -------------------------------------------------------------------------------- pipeline
    def _release(self, s: _Sample) -> list[DetectedStance]:
        """The sample is the next in time order: accept it."""
        self._last_t = s.t
        if self.status.units_refused:
            self.counters.dropped_units_refused += 1
            return []
        if not self.status.warmed_up:
            self._warm.append(s)
            self.counters.samples_accepted += 1
            if s.t - self._warm[0].t >= self.settings.warmup_s:
                return self._finish_warmup()
            return []
        self.counters.samples_accepted += 1
        return self._process(s)

    def _finish_warmup(self) -> list[DetectedStance]:
        st = self.settings
        ks = self._ks
        if ks is None:
            acc = np.array([w.a for w in self._warm])
            stamps = np.array([w.t for w in self._warm])
        else:
            n_warm = int(ks.ist[kn.I_N_WARM])
            acc = ks.warm[:n_warm, 1:4].copy()
            stamps = ks.warm[:n_warm, 0].copy()
        # over whole strides the mean specific force is g straight up: its norm is ~1 in g and
        # ~9.8 in m/s^2 whatever the gait (the median of |a| is not: flight reads ~0)
        looks_g = float(np.linalg.norm(np.mean(acc, axis=0))) < 3.5
        self.status.units = "g" if looks_g else "mps2"
        if st.accel_units == "g" or (st.accel_units == "auto" and looks_g):
            self._scale = G
            self.status.units_converted = True
        elif st.accel_units == "mps2" and looks_g:
            self.status.units_refused = True
            self.counters.dropped_units_refused += len(stamps)
            self.counters.samples_accepted -= len(stamps)
            self._warm = []
            if ks is not None:
                ks.ist[kn.I_N_WARM] = 0
            return []
        dts = np.diff(stamps)
        self.status.rate_hz = float(1.0 / np.median(dts)) if len(dts) else float("nan")
        self._gravity = np.mean(acc, axis=0) * self._scale
        self._lowpass.design(st.detect_cutoff_hz, self.status.rate_hz)
        self._gap_s = max(st.gap_factor / self.status.rate_hz, 0.02)
        self._saturation_mps2 = 0.99 * st.accel_range_g * G
        self.status.warmed_up = True
        # levels from the warm-up window: flight baseline and stance peak of the vertical signal
        up = self._up()
        fv = acc @ up * self._scale
        self._levels.seed(float(np.percentile(fv, 5)), float(np.percentile(fv, 95)))
        self._update_tilt(up)
        if ks is not None:
            # the kernel processes the warm-up samples next (its events come back through _run_kernel)
            self._kernel_settings()
            ks.ist[kn.I_REPLAY_POS] = 0
            ks.ist[kn.I_REPLAY_N] = ks.ist[kn.I_N_WARM]
            ks.ist[kn.I_N_WARM] = 0
            return []
        warm, self._warm = self._warm, []
        out: list[DetectedStance] = []
        for w in warm:
            out.extend(self._process(w))
        return out

    def _up(self) -> FloatArray:
        """The vertical used for projection: the fixed sensor axis, else the gravity estimate."""
        if self._fixed_up is not None:
            return np.array(self._fixed_up)
        return self._gravity / (np.linalg.norm(self._gravity) or 1.0)

    def _update_tilt(self, up: FloatArray) -> None:
        axis = int(np.argmax(np.abs(up)))
        self.status.gravity_direction = (float(up[0]), float(up[1]), float(up[2]))
        self.status.tilt_deg = float(np.degrees(np.arccos(min(1.0, abs(up[axis])))))
        self.status.upside_down = bool(up[axis] < 0)

    @property
    def _gravity(self) -> FloatArray:
        return np.array(self._gvec)

    @_gravity.setter
    def _gravity(self, value: npt.ArrayLike) -> None:
        gx, gy, gz = (float(v) for v in np.asarray(value, dtype=float).reshape(3))
        self._gvec = (gx, gy, gz)

    def _process(self, s: _Sample) -> list[DetectedStance]:
        """One accepted sample, in scalar Python (numpy's per-call overhead dominates at one sample)."""
        st = self.settings
        sc = self._scale
        ax, ay, az = s.a[0] * sc, s.a[1] * sc, s.a[2] * sc
        dt = s.t - self._prev_t if not math.isnan(self._prev_t) else math.nan
        out: list[DetectedStance] = []
        gx, gy, gz = self._gvec
        if not math.isnan(dt):
            if dt > self._gap_s:
                self.counters.gaps += 1
                if self._in_contact or not math.isnan(self._fall_t):
                    # the open stance, or one waiting for its toe-off search, lost samples
                    self.counters.stances_aborted_gap += 1
                self._in_contact = False
                self._fall_t = math.nan
                self._seen_flight = False  # the stream may resume inside a contact
                self._gap_end_t = s.t
                self._open_gap = True
                self._last_td = math.nan  # no step time across a gap
                self._lowpass.restart()
                self._buf.clear()
                self._feet.reset()  # the feet cannot be counted across a gap
            # running gravity estimate: exponential mean over whole strides
            alpha = min(1.0, dt / st.gravity_tau_s)
            gx += alpha * (ax - gx)
            gy += alpha * (ay - gy)
            gz += alpha * (az - gz)
            self._gvec = (gx, gy, gz)
        if self._fixed_up is not None:
            ux, uy, uz = self._fixed_up
        elif st.use_orientation and s.q is not None:
            ux, uy, uz = (float(v) for v in _up_from_quaternion(s.q))
        else:
            n = math.sqrt(gx * gx + gy * gy + gz * gz) or 1.0
            ux, uy, uz = gx / n, gy / n, gz / n
        fv = ax * ux + ay * uy + az * uz
        if max(abs(ax), abs(ay), abs(az)) >= self._saturation_mps2:
            self.counters.saturated_samples += 1
            if self._in_contact:
                self._open_clipped += 1
        buf = self._buf
        # angular velocity (NaN without a gyro), for the foot labels
        w = s.w if s.w is not None else (math.nan, math.nan, math.nan)
        buf.append((s.t, ax, ay, az, fv, w[0], w[1], w[2]))
        horizon = s.t - st.buffer_s
        while buf[0][0] < horizon:
            buf.popleft()
        self._prev_t = s.t
        f = self._lowpass(fv)  # causal low-pass with kept state, for the hysteresis
        levels = self._levels
        levels.update(s.t, f, st.level_block_s)
        base, peak = levels.levels()
        rng = max(peak - base, 1e-9)
        moving = rng >= st.min_range_g * G
        on_level = base + st.on_fraction * rng
        off_level = base + st.off_fraction * rng
        if not self._in_contact:
            if f < off_level:
                self._seen_flight = True  # a touch-down after this is a whole stance
            # the toe-off search ends to_search_s after the zero-phase OFF crossing, which lies one
            # group delay of the causal filter before this one's; the zero-phase event filter then
            # needs a little data beyond that (measured on the shared trials: the events are
            # unchanged, the stance is declared 12.5 ms sooner than at to_search_s)
            if not math.isnan(self._fall_t) and s.t - self._fall_t >= st.to_search_s + _SETTLE_PERIODS / st.event_cutoff_hz - self._lowpass.lag_s:
                pending = self._fall_t
                self._fall_t = math.nan
                out.extend(self._complete(pending, s.t))
            if moving and f > on_level and (math.isnan(self._last_td) or s.t - self._rise_t >= st.min_step_s):
                if not math.isnan(self._fall_t):
                    # the next contact began before the toe-off search ended (a short flight): the
                    # pending stance is complete with what has arrived (it used to be lost)
                    pending = self._fall_t
                    self._fall_t = math.nan
                    out.extend(self._complete(pending, s.t))
                self._in_contact = True
                self._dip_t = math.nan
                self._rise_t = self._crossing_time(on_level, t_now=s.t, f_now=f)
                self._open_clipped = 0
                self._open_started_after_flight = self._seen_flight
        else:
            if f < off_level:
                if math.isnan(self._dip_t):
                    self._dip_t = self._crossing_time(off_level, t_now=s.t, f_now=f)
                # no running contact is shorter than min_contact_s: an earlier fall is the dip after
                # an impact transient (a real sacral sensor dips to ~0 there), unless the signal stays
                # low for _DIP_MAX_S
                if self._dip_t - self._rise_t >= st.min_contact_s or s.t - self._dip_t >= _DIP_MAX_S:
                    self._in_contact = False
                    self._fall_t = self._dip_t
                    self._dip_t = math.nan
            elif not math.isnan(self._dip_t):
                self._dip_t = math.nan  # back up: the dip was inside the stance
            elif s.t - self._rise_t > st.max_contact_s + st.td_search_s:
                # too long for a running contact (walking, standing up): not a step
                self._in_contact = False
                self.counters.stances_rejected_contact += 1
                self._judge_rhythm(math.nan)
        self._prev_fv = f
        if self.status.running and s.t - self._last_valid_t > st.running_timeout_s:
            self.status.running = False
        return out

    def _crossing_time(self, level: float, t_now: float, f_now: float) -> float:
        """Interpolated crossing stamp between the previous and this filtered sample."""
        if not math.isfinite(self._prev_fv) or len(self._buf) < 2:
            return t_now
        return level_crossing(self._buf[-2][0], t_now, self._prev_fv, f_now, level)

    # ------------------------------------------------------------------------------ completion
    def _complete(self, fall_t: float, t_now: float) -> list[DetectedStance]:
        st = self.settings
        rise_t = self._rise_t
        if not self._open_started_after_flight:
            # the stream began inside this stance: its touch-down was not seen
            self.counters.stances_rejected_partial += 1
            return []
        if rise_t - st.td_search_s - st.pad_s < self._gap_end_t:
            # its touch-down search would reach into the gap: a touch-down there cannot be timed
            self.counters.stances_aborted_gap += 1
            return []
        base, peak = self._levels.levels()
        if peak - base < st.min_range_g * G:
            self.counters.stances_rejected_amplitude += 1
            self._judge_rhythm(math.nan)
            return []
        lo_t = rise_t - st.td_search_s - st.pad_s - 0.1
        buf = self._window_since(lo_t)  # the window only
        if len(buf) < 16:
            self.counters.stances_rejected_partial += 1
            return []
        t, acc, fv, gyro = buf[:, 0], buf[:, 1:4], buf[:, 4], buf[:, 5:8]
        rate = self.status.rate_hz
        nyq = 0.5 * rate
        sos = lowpass_sos(2, float(min(st.event_cutoff_hz, 0.9 * nyq)), float(rate))
        # the compiled path runs each helper as its kernel (segmentation/kernels.py: the same numbers)
        fast = self._compiled_completion
        zero_phase = sosfiltfilt_fast if fast else sosfiltfilt
        fv_f = zero_phase(sos, fv) if len(fv) > 15 else fv
        # timing anchors on the zero-phase copy: the causal filter's delay must not shift them
        anchor = base + st.off_fraction * (peak - base)
        crossing_before = kn.last_crossing_before if fast else _last_crossing_before
        rise_t = crossing_before(t, fv_f, anchor, rise_t, rise_t - 0.1, True, rise_t)
        fall_t = crossing_before(t, fv_f, anchor, fall_t, fall_t - 0.1, False, fall_t)
        td, to = math.nan, math.nan
        cue = ""  # what timed the toe-off (DetectedStance.toeoff_cue)
        rhythm = math.nan  # the rhythm that scaled the toe-off lags (free_fall_edges); the stance carries it for calibrate_athlete
        fv_stance = fv  # what the stance carries to the models: the sensor's, or the pelvis centre's
        h = None  # the horizontal specific force, computed once on the compiled path (the forward axis and the AP signal)
        if fast:
            up = self._up()
            h = acc - fv[:, None] * up
            self._forward_axis.update_horizontal(t, h, up, rise_t, fall_t, compiled_path=True)
        else:
            self._forward_axis.update(t, acc, fv, self._up(), rise_t, fall_t)  # for the AP events and the foot labels
        if st.event_method == "free_fall_edges":
            centre = self._at_pelvis_centre(t, fv, gyro, sos)
            fv_e = fv_f
            if centre is not None:
                fv_stance = centre
                fv_e = zero_phase(sos, centre) if len(centre) > 15 else centre
            if fast:
                to_fraction = st.td_edge_fraction if st.to_edge_fraction is None else st.to_edge_fraction
                td, to = kn.free_fall_edges(
                    t, fv_e, rise_t, fall_t, st.td_search_s, st.to_search_s, st.td_edge_fraction, to_fraction
                )
            else:
                td, to = _free_fall_edges(
                    t, fv_e, rise_t, fall_t, st.td_search_s, st.to_search_s, st.td_edge_fraction, st.to_edge_fraction
                )
            td_shift = st.td_offset_s + (st.upper_back_td_shift_s if st.sensor_site == "upper_back" else 0.0)
            if centre is not None:
                td_shift += st.pelvis_centre_td_shift_s
            # this stance's own step (the last touch-down to this one), known now: with it the lags follow a
            # change of pace from the third stance on (the median of the 8 steps before alone: from the sixth)
            own = td + td_shift - self._last_td if math.isfinite(td) and math.isfinite(self._last_td) else math.nan
            rhythm = self._rhythm_s(own if st.min_step_s <= own <= st.max_step_s else math.nan)
            # the lags' rhythm term: none before the first known step (the reference step's lags)
            d_rhythm = rhythm - EDGE_LAG_REF_STEP_S if math.isfinite(rhythm) else 0.0
            to += st.edge_toeoff_lag_s + st.edge_toeoff_lag_step_gain * d_rhythm
            cue = "edge"
            to_level = math.nan
            if centre is not None:  # the pelvis' centre's edge lags the force by its own amount
                to += st.pelvis_centre_edge_lag_shift_s + st.pelvis_centre_edge_gain_shift * d_rhythm
                if st.level_toeoff_g > 0 and st.toeoff_cue in ("auto", "free_fall_level"):
                    # the centre's fall towards free fall: a cue that a shoulder of the unloading edge does not move
                    level_at = kn.free_fall_level if fast else _free_fall_level
                    to_level = level_at(t, fv_e, rise_t, fall_t, st.to_search_s, st.level_toeoff_g * G)
                    to_level += st.level_toeoff_lag_s + st.level_toeoff_lag_step_gain * d_rhythm
            # at the upper back the unloading edge is the cue: it beat the AP minimum and the per-stream choice
            # on each of the 6 Hamner runners' C7 signals (the upper trunk's rotation blurs its AP minimum)
            edge_only = st.toeoff_cue == "edge" or (st.toeoff_cue == "auto" and st.sensor_site == "upper_back")
            if st.toeoff_cue == "free_fall_level":
                if math.isfinite(to_level) and math.isfinite(to):
                    to, cue = to_level, "free_fall_level"
            elif math.isfinite(td) and math.isfinite(to) and not edge_only:
                ap = self._ap_signal(acc, fv, h)
                if ap is not None or math.isfinite(to_level):
                    ap_f = None if ap is None else zero_phase(sos, ap) if len(ap) > 15 else ap
                    to, cue = self._pick_toeoff(td, to, t, ap_f, fall_t, to_level)
            td += td_shift
            # the athlete's toe-off offset, and its change with the rhythm (calibrate_athlete; 0 for the population)
            to += st.to_offset_s + st.to_offset_step_gain * d_rhythm
        elif st.event_method == "ap_extrema":
            ap = self._ap_signal(acc, fv, h)
            if ap is not None:
                ap_f = zero_phase(sos, ap) if len(ap) > 15 else ap
                # a touch-down cue at the window's edge is no cue (fall back to the vertical);
                # a toe-off cue there is kept: its error is bounded by the window
                extremum = kn.extremum if fast else _extremum
                td = extremum(t, ap_f, rise_t - st.td_search_s, rise_t + st.td_search_after_s, True, False)
                to = extremum(t, ap_f, fall_t - 0.02, fall_t + st.to_search_s, False, True)
        if not (math.isfinite(td) and math.isfinite(to)):
            rng = peak - base
            td = crossing_before(
                t, fv_f, base + st.td_level_fraction * rng, rise_t, rise_t - st.td_search_s, True, rise_t - st.td_search_s
            )
            crossing_after = kn.first_crossing_after if fast else _first_crossing_after
            to = crossing_after(t, fv_f, base + st.to_level_fraction * rng, fall_t, fall_t + st.to_search_s)
            cue = "level" if cue else ""  # the vertical levels timed it where free_fall_edges found no edge
        contact = to - td
        if not (math.isfinite(contact) and st.min_contact_s <= contact <= st.max_contact_s):
            self.counters.stances_rejected_contact += 1
            self._judge_rhythm(math.nan)
            return []
        step = td - self._last_td if math.isfinite(self._last_td) else math.nan
        if math.isfinite(step) and step < st.min_step_s:
            self.counters.stances_rejected_step += 1
            self._judge_rhythm(math.nan)
            return []
        step_time = step if math.isfinite(step) and step <= st.max_step_s else None
        impulse_period = self._impulse_period(td, to, step_time, trunk_impulse(t, fv_stance, td, to))
        # the trunk's vertical excursion over the step that ends here (touch-down to touch-down):
        # the whole step is in the buffer only now, and the estimator sees the stance window alone
        oscillation = math.nan
        if step_time is not None and self._last_td - 0.01 >= self._gap_end_t:
            prev_td = self._last_td
            step_rows = self._window_since(prev_td - 0.01)
            if len(step_rows) >= 8:
                if fast:
                    oscillation = kn.vertical_excursion(step_rows[:, 0], step_rows[:, 4], prev_td, td, G)
                else:
                    oscillation = vertical_excursion_m(step_rows[:, 0], step_rows[:, 4], prev_td, td)
        self._last_td = td
        flags = StanceFlag.NONE
        i1 = -1
        if fast:
            # the window is one run of rows (the buffer is in time order): slices, and the rate check in the same loop
            i0, i1, n_irregular = kn.stance_window(t, td - st.pad_s, t_now, rate)
        if i1 >= 0:
            win: slice | npt.NDArray[np.bool_] = slice(i0, i1)
            n_win = i1 - i0
            if n_win > 1 and n_irregular / (n_win - 1) > 0.1:
                flags |= StanceFlag.IRREGULAR_RATE
        else:
            win = (t >= td - st.pad_s) & (t <= t_now)
            n_win = int(win.sum())
            dts = np.diff(t[win])
            if len(dts) and np.mean(np.abs(dts * rate - 1.0) > 0.2) > 0.1:
                flags |= StanceFlag.IRREGULAR_RATE
        if self._open_clipped:
            flags |= StanceFlag.CLIPPED
        if self._open_gap:
            flags |= StanceFlag.GAP
            self._open_gap = False
        self._update_tilt(self._gravity / (np.linalg.norm(self._gravity) or 1.0))
        self._last_valid_t = t_now
        self.status.running = True
        self._judge_rhythm(step if math.isfinite(step) else 0.0)
        foot = self._foot_label(t, gyro, td, to)
        stance = Stance(
            t_s=t[win].copy(),
            f_vertical_mps2=fv_stance[win].copy(),
            touchdown_s=float(td),
            toeoff_s=float(to),
            step_time_s=step_time,
            impulse_period_s=impulse_period,
            flags=flags,
            extra={
                "saturated_fraction": self._open_clipped / max(n_win, 1),
                "declared_at_s": float(t_now),
                "foot_left": foot.foot_left,
                "foot_confidence": foot.confidence,
                "vertical_oscillation_m": oscillation,
                # NaN while too few steps tell the rhythm
                "rhythm_trusted": math.nan if math.isnan(self.status.rhythm_cv) else float(self.status.rhythm_trusted),
                "rhythm_s": rhythm,
            },
        )
        idx = self.counters.stances_emitted
        self.counters.stances_emitted += 1
        return [DetectedStance(stance, idx, t_now, self.status.tilt_deg, foot, cue)]

    #: touch-down, whether a step time reached it, and the trunk's impulse, of the last two emitted stances
    _recent: tuple[tuple[float, bool, float], ...] = ()

    def _impulse_period(self, td: float, to: float, step_time: float | None, impulse: float) -> float | None:
        """The period whose body-weight impulse this stance carries (``Stance.impulse_period_s``), or None.

        Half the stride that ends at this touch-down (touch-down to touch-down over the last two
        steps): over a stride of steady running the two stances carry body weight times the
        stride, exactly. The step ending here alone (``step_time_s``) holds the previous stance's
        contact and the flight after it, so it gives each foot the other foot's step. (Adding half
        the difference between this contact and the previous one would centre the period on this
        stance; with the detector's toe-offs it made the Hamner runners' left/right balance worse:
        impulse within 3 pp in 33 of 48 trials against 40 without it.)

        How the stride's impulse splits between its two stances is the trunk's to say: the period is
        scaled by this stance's share (``impulse``: the trunk's, touch-down to toe-off) of the trunk's impulse over it and the stance before,
        ``2 J / (J + J_prev)`` (``running_load.signal.stance.shared_impulse_period``). Half the stride alone is the
        same for both feet, and the fit's impulse term then drew every runner symmetric: a runner whose
        left stances carry 7 % less impulse than the right (the force's -6.6 and -7.4 %, Hamner
        subject10 at 4 and 5 m/s) came out at -0.4 to -0.9 %; with the split -2.9 to -5.6 %. Held out
        by runner, the default model's impulse balance within 3 pp of the force's in 42 of 47 trials
        (41 before; median difference 0.8 against 1.5 pp), pooled per runner 12 of 12 (10), active peak
        31 (29), loading rate 20 (16); the median stance RMSE lower for 10 of the 12 Hamner runner-sites,
        up to 0.003 BW higher for 2 and for the real sacral sensor (0.249 -> 0.252 BW) (``lab/results/validation.md``).

        With one previous stance only: that step. None without a step time (the first stance of a
        bout, after a gap) or when not longer than the contact.
        """
        recent = self._recent
        consecutive = step_time is not None and bool(recent) and recent[-1][0] == self._last_td
        self._recent = ((*recent[-1:], (td, consecutive, impulse)) if consecutive else ((td, False, impulse),))
        if not consecutive:
            return None
        td1, had_step, prev_impulse = recent[-1]
        period = 0.5 * (td - recent[0][0]) if had_step and len(recent) == 2 else td - td1
        period = shared_impulse_period(period, impulse, prev_impulse)
        return period if period > to - td else None

    def _rhythm_s(self, own_step_s: float = math.nan) -> float:
        """The stream's rhythm (s), which scales the toe-off lags; NaN before the first known step.

        The unloading edge's lag behind the force's toe-off is ``edge_toeoff_lag_s`` plus
        ``edge_toeoff_lag_step_gain`` times this rhythm's distance from the reference step (and
        the athlete's toe-off offset changes with it by ``to_offset_step_gain``). The force's
        last part, its push-off tail, lasts longer at a slow rhythm, and the trunk's unloading
        edge does not see it: held out by runner, a lag that grows with the step time took the
        toe-off bias at 2 m/s on the pelvis from -24.5 to -9.3 ms; each runner's slope is positive
        for 6 of the 7 runners (see ``lab/results/validation.md``). The rhythm is the median of the last
        ``rhythm_steps`` step times, the stance's own (``own_step_s``, NaN when unknown) and the
        known ones before it: robust to a missed or a rejected contact; beyond the range it was
        measured over, the range's end.
        """
        n_before = self.settings.rhythm_steps - 1
        recent = list(self._rhythm)[-n_before:] if n_before > 0 else []
        steps = [v for v in recent if math.isfinite(v) and v > 0]
        if math.isfinite(own_step_s):
            steps.append(own_step_s)
        if not steps:
            return math.nan
        lo, hi = EDGE_LAG_STEP_RANGE_S
        return min(max(statistics.median(steps), lo), hi)

    def _judge_rhythm(self, step_s: float) -> None:
        """Update :attr:`DetectorStatus.rhythm_trusted` with a stance's step time (NaN: rejected; 0: unknown)."""
        self._rhythm.append(step_s)
        if self._compiled_completion:
            # Python floats: numpy's calls on eight values cost more than the arithmetic (the
            # coefficient of variation: 21 -> 2.4 us); the same numbers (numpy's pairwise sums, _np_sum)
            steps_l = [v for v in self._rhythm if math.isfinite(v) and v > 0]
            if len(steps_l) < 4:
                self.status.rhythm_cv = math.nan
                self.status.rhythm_trusted = False
                return
            rejected_l = sum(1 for v in self._rhythm if not math.isfinite(v)) / len(self._rhythm)
            self.status.rhythm_cv = _np_std(steps_l) / _np_mean(steps_l)
            self.status.rhythm_trusted = self.status.rhythm_cv <= _RHYTHM_MAX_CV and rejected_l <= _RHYTHM_MAX_REJECTED
            return
        r = np.array(self._rhythm)
        steps = r[np.isfinite(r) & (r > 0)]
        rejected = float(np.mean(~np.isfinite(r)))
        if len(steps) < 4:
            self.status.rhythm_cv = math.nan
            self.status.rhythm_trusted = False
            return
        self.status.rhythm_cv = float(np.std(steps) / np.mean(steps))
        self.status.rhythm_trusted = self.status.rhythm_cv <= _RHYTHM_MAX_CV and rejected <= _RHYTHM_MAX_REJECTED

    def _pick_toeoff(
        self, td: float, to_edge: float, t: FloatArray, ap_f: FloatArray | None, fall_t: float, to_level: float = math.nan
    ) -> tuple[float, str]:
        """The toe-off cue of this stream and its name: the unloading edge's, the AP minimum at the end of propulsion, or the free-fall level.

        Per stream, not per file: the cue whose contact times varied less over the last
        ``_CUE_WINDOW`` stances is used (a cue other than the edge needs a value at this stance and
        at 4 of those). On a real sacral accelerometer the AP minimum is the sharper cue (the
        vertical carries a late-stance bump there); on marker-derived and upper-back signals the
        unloading edge is (the AP swings of a rotating trunk blur its minimum). ``to_level`` (NaN
        where it does not apply) is the pelvis' centre's fall through ``level_toeoff_g``: held
        out by runner on the Hamner pelvis it varied less than the edge in most trials, whose
        tangent a shoulder of the unloading moves (see ``lab/results/validation.md``).
        """
        lo, hi = fall_t - 0.02, fall_t + self.settings.to_search_s
        if ap_f is None:
            to_ap = math.nan
        elif self._compiled_completion:
            to_ap = kn.extremum(t, ap_f, lo, hi, False, False)
        else:
            to_ap = _extremum(t, ap_f, lo, hi, maximum=False, allow_edge=False)
        self._cue_ct.append((to_edge - td, to_ap - td, to_level - td))
        if self.settings.toeoff_cue == "ap_minimum":
            return (to_ap, "ap_minimum") if math.isfinite(to_ap) else (to_edge, "edge")
        # the first choice: the free-fall level where it applies (the better cue in most held-out pelvis
        # trials), else the edge; another cue replaces it once its contact times vary less
        if len(self._cue_ct) < 4:
            return (to_level, "free_fall_level") if math.isfinite(to_level) else (to_edge, "edge")
        std = _np_std if self._compiled_completion else _plain_std
        best, pick, name = math.inf, to_edge, "edge"
        # in order of preference: a later cue replaces an earlier one only with a smaller spread (the
        # edge always has its 4 values: it is finite wherever a stance gets here)
        for value, label, k in ((to_level, "free_fall_level", 2), (to_edge, "edge", 0), (to_ap, "ap_minimum", 1)):
            seen = [c[k] for c in self._cue_ct if math.isfinite(c[k])]
            if math.isfinite(value) and len(seen) >= 4:
                spread = std(seen)
                if spread < best:
                    best, pick, name = spread, value, label
        return pick, name

    def _foot_label(self, t: FloatArray, gyro: FloatArray, td: float, to: float) -> FootLabel:
        """Stance-mean yaw (about the vertical) and roll (about the forward axis) rates -> the foot."""
        if self._compiled_completion:
            n, nonzero, w0, w1, w2 = kn.stance_means(t, gyro, td, to)
            forward = self._forward()
            if not n or forward is None or not nonzero:
                return self._feet.label(td, math.nan, math.nan, self.settings.sensor_site)
            w = np.array([w0, w1, w2])
            return self._feet.label(td, float(w @ self._up()), float(w @ forward), self.settings.sensor_site)
        in_stance = (t >= td) & (t <= to)
        forward = self._forward()
        # a gyro field of exact zeros is a driver filling it, not a gyro: no cue (it would read as one foot)
        if not in_stance.any() or forward is None or not np.any(gyro[in_stance]):
            return self._feet.label(td, math.nan, math.nan, self.settings.sensor_site)
        w = np.mean(gyro[in_stance], axis=0)
        return self._feet.label(td, float(w @ self._up()), float(w @ forward), self.settings.sensor_site)

    def _at_pelvis_centre(self, t: FloatArray, fv: FloatArray, gyro: FloatArray, sos: FloatArray) -> FloatArray | None:
        """The vertical specific force of the pelvis' centre, ``pelvis_lever_arm_m`` forward of the sensor.

        It times the events and is what the stance carries to the models: the centre is nearer the
        body's centre of mass (held out by runner on the Hamner pelvis, the default model's median
        stance RMSE went from 0.146-0.193 to 0.126-0.173 BW).

        A rigid body's point P = S + r: f_P = f_S + alpha x r + omega x (omega x r), r fixed in the
        sensor frame, alpha the derivative of the gyro's reading (the body frame's components of
        the angular acceleration), differentiated after the events' zero-phase low-pass (``sos``:
        a derivative amplifies a real gyro's noise with frequency). None where it does not apply:
        another site, no gyro (or one that reads exactly zero throughout), or the forward axis not
        yet known.
        """
        lever = self.settings.pelvis_lever_arm_m
        if lever <= 0 or self.settings.sensor_site == "upper_back" or not np.all(np.isfinite(gyro)) or len(t) < 3:
            return None
        if not np.any(gyro):
            return None  # exact zeros over a stance: a driver that fills the field, not a gyro (it has noise)
        if float(np.max(np.abs(gyro))) > MAX_TRUNK_RATE_RADPS:
            # faster than a trunk turns: deg/s sent as rad/s, or a loose sensor; the omega^2 term would
            # swamp the reading, so the stance is timed at the sensor, and counted
            self.counters.stances_at_sensor_gyro_implausible += 1
            return None
        forward = self._forward()
        if forward is None:
            return None
        r = lever * forward
        zero_phase = sosfiltfilt_fast if self._compiled_completion else sosfiltfilt
        smooth = np.column_stack([zero_phase(sos, gyro[:, k]) for k in range(3)]) if len(t) > 15 else gyro
        alpha = np.gradient(smooth, t, axis=0)
        extra = np.cross(alpha, r) + np.cross(gyro, np.cross(gyro, r))
        return fv + extra @ self._up()

    def _forward(self) -> FloatArray | None:
        """Unit forward direction in the sensor frame (horizontal in auto mode), or None while unknown."""
        if self.settings.ap_axis != "auto":
            return np.array(_axis_unit(self.settings.ap_axis))
        return self._forward_axis.axis

    def _ap_signal(self, acc: FloatArray, fv: FloatArray, h: FloatArray | None = None) -> FloatArray | None:
        """Specific force along the AP axis: a fixed sensor axis, or the horizontal forward axis (``h``: the horizontal part, if known)."""
        if self.settings.ap_axis != "auto":
            name = self.settings.ap_axis
            return (-1.0 if name.startswith("-") else 1.0) * acc[:, "xyz".index(name[-1])]
        axis = self._forward_axis.axis
        if axis is None:
            return None  # no horizontal signal (vertical-only sensor or not moving)
        return (acc - fv[:, None] * self._up() if h is None else h) @ axis


def _np_sum(v: list[float], lo: int, n: int) -> float:
    """The pairwise sum numpy makes of ``v[lo:lo + n]`` in Python floats (``kernels.pairwise_sum``): the same double as ``np.sum``."""
    if n < 8:
        res = -0.0
        for x in v[lo : lo + n]:
            res += x
        return res
    if n <= 128:
        r = v[lo : lo + 8]
        i = 8
        while i < n - n % 8:
            for j in range(8):
                r[j] += v[lo + i + j]
            i += 8
        res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
        for x in v[lo + i : lo + n]:
            res += x
        return res
    n2 = n // 2
    n2 -= n2 % 8
    return _np_sum(v, lo, n2) + _np_sum(v, lo + n2, n - n2)


def _np_mean(v: list[float]) -> float:
    """``np.mean`` of a short list of floats, the same double."""
    return (0.0 + _np_sum(v, 0, len(v))) / len(v)


def _np_std(v: list[float]) -> float:
    """``np.std`` of a short list of floats, the same double (numpy's operations in its order)."""
    m = _np_mean(v)
    return math.sqrt(_np_mean([(x - m) * (x - m) for x in v]))


def _plain_std(v: list[float]) -> float:
    """``np.std`` of a list (the plain path's)."""
    return float(np.std(np.array(v)))


def _axis_unit(name: str) -> tuple[float, float, float]:
    """The unit vector of a sensor axis named ``x``, ``-x``, ``y``, ... (the settings' ``AP_AXES``)."""
    unit = [0.0, 0.0, 0.0]
    unit["xyz".index(name[-1])] = -1.0 if name.startswith("-") else 1.0
    return (unit[0], unit[1], unit[2])


def _free_fall_edges(
    t: FloatArray,
    f: FloatArray,
    rise_t: float,
    fall_t: float,
    before_s: float,
    after_s: float,
    fraction: float,
    to_fraction: float | None = None,
) -> tuple[float, float]:
    """Touch-down and toe-off from the stance's loading and unloading edges (NaN where absent).

    In flight the body falls freely, so the specific force of any trunk point is close to zero
    whatever the mounting; in stance it carries the ground reaction force. Each edge's tangent at
    its steepest point is extrapolated to that free-fall zero. A zero-phase low-pass keeps a
    linear edge linear, so the tangent's foot does not move with the filter's cut-off, and the
    steepest point of the main edge ignores the flight-phase bumps of a rotating pelvis, which
    the low crossings and the AP extrema of the other methods mistake for contact (those ran
    20-50 ms early at 4-5 m/s on the sacrum). The loading edge is the first rise through
    ``fraction`` of the stance's peak (an impact transient, where there is one), the unloading
    edge the last fall through it.
    """
    inside = (t >= rise_t) & (t <= fall_t)
    if not inside.any():
        return math.nan, math.nan
    peak = float(np.max(f[inside]))
    level = fraction * peak
    slope = np.gradient(f, t)
    n = len(f)
    td = to = math.nan
    up = np.flatnonzero((t[1:] >= rise_t - before_s) & (t[1:] <= fall_t) & (f[:-1] <= level) & (f[1:] > level)) + 1
    if len(up):
        i = j = int(up[0])
        while j + 1 < n and f[j + 1] >= f[j]:
            j += 1  # to the edge's top
        k = max(i - 2, 0) + int(np.argmax(slope[max(i - 2, 0) : j + 1]))
        if slope[k] > 0:
            td = float(t[k] - max(f[k], 0.0) / slope[k])
    level = (fraction if to_fraction is None else to_fraction) * peak
    down = np.flatnonzero((t[1:] >= rise_t) & (t[1:] <= fall_t + after_s) & (f[:-1] > level) & (f[1:] <= level)) + 1
    if len(down):
        i = j = int(down[-1])
        while j - 1 >= 0 and f[j - 1] >= f[j]:
            j -= 1  # back to the edge's top
        k = j + int(np.argmin(slope[j : min(i + 2, n)]))
        if slope[k] < 0:
            to = float(t[k] - max(f[k], 0.0) / slope[k])
    # a tangent's foot is within one edge's length of its steepest point (a flat edge is no edge)
    if math.isfinite(td) and not (t[0] <= td and td >= rise_t - 2 * before_s):
        td = math.nan
    if math.isfinite(to) and not (to <= fall_t + 2 * after_s):
        to = math.nan
    return td, to


def _extremum(t: FloatArray, x: FloatArray, lo: float, hi: float, maximum: bool, allow_edge: bool) -> float:
    """Stamp of the extremum of ``x`` in ``[lo, hi]``, refined by a parabola when interior.

    At the window's edge: the edge stamp when ``allow_edge`` (the cue lies at or beyond the search
    limit, which bounds the error), else NaN (the cue is absent). NaN for fewer than 3 samples.
    """
    idx = np.flatnonzero((t >= lo) & (t <= hi))
    if len(idx) < 3:
        return math.nan
    y = x[idx] if maximum else -x[idx]
    k = int(np.argmax(y))
    if k == 0 or k == len(idx) - 1:
        return float(t[idx[k]]) if allow_edge else math.nan
    j = idx[k]
    y0, y1, y2 = (x[j - 1], x[j], x[j + 1]) if maximum else (-x[j - 1], -x[j], -x[j + 1])
    den = y0 - 2 * y1 + y2
    off = 0.5 * (y0 - y2) / den if den != 0 else 0.0
    off = min(max(off, -1.0), 1.0)
    step = t[j + 1] - t[j] if off > 0 else t[j] - t[j - 1]
    return float(t[j] + off * step)


def _last_crossing_before(
    t: FloatArray, f: FloatArray, level: float, before: float, not_before: float, rising: bool, default: float
) -> float:
    """Last crossing of ``level`` (upward or downward) in ``[not_before, before]``; else ``default``."""
    idx = np.flatnonzero((t <= before) & (t >= not_before))
    for k in idx[::-1]:
        if k > 0 and ((f[k - 1] <= level < f[k]) if rising else (f[k - 1] > level >= f[k])):
            return level_crossing(t[k - 1], t[k], f[k - 1], f[k], level)
    return float(default)


def _free_fall_level(t: FloatArray, f: FloatArray, rise_t: float, fall_t: float, after_s: float, level: float) -> float:
    """The first fall of ``f`` through ``level`` after its peak in ``[rise_t, fall_t]``, before ``fall_t + after_s``; NaN if none."""
    idx = np.flatnonzero((t >= rise_t) & (t <= fall_t))
    if not len(idx):
        return math.nan
    ip = int(idx[np.argmax(f[idx])])
    if f[ip] != f[ip]:
        return math.nan
    for k in range(ip + 1, len(t)):
        if t[k] > fall_t + after_s:
            break
        if f[k - 1] > level >= f[k]:
            return level_crossing(t[k - 1], t[k], f[k - 1], f[k], level)
    return math.nan


def _first_crossing_after(t: FloatArray, f: FloatArray, level: float, after: float, not_after: float) -> float:
    idx = np.flatnonzero((t >= after) & (t <= not_after))
    for k in idx:
        if k > 0 and f[k - 1] > level >= f[k]:
            return level_crossing(t[k - 1], t[k], f[k - 1], f[k], level)
    return float(not_after) if len(idx) else math.nan
