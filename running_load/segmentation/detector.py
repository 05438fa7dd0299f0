"""Streaming stance detection from a trunk-worn IMU (no ROS import).

Samples (stamp, 3-axis specific force, optional orientation and angular velocity) go in one by
one or in chunks, in sensor time; completed stances come out soon after their toe-off. The result
for a stream does not depend on how it is chunked.

Per accepted sample (one compiled kernel over a chunk, :mod:`.kernels`):

1. Checks: non-finite samples, duplicated or out-of-order stamps (a small reorder window is kept),
   gaps (the open stance is aborted), backwards time jumps (full reset), saturation at
   ``accel_range_g`` (the stance is flagged CLIPPED). Every drop is counted in :class:`DetectorCounters`.
2. Warm-up (``warmup_s``): units (m/s^2 or g, ``accel_units``), nominal rate, gravity direction
   and signal levels are estimated from the first samples, which are then processed, so no early
   step is lost.
3. Gravity: over whole strides the mean specific force is ``+g`` straight up, whatever the
   mounting (tilted, upside down). A slow exponential mean of the specific force (``gravity_tau_s``)
   gives the vertical; or the message's orientation when ``use_orientation`` is set.
4. Detection: hysteresis on the causally low-passed vertical specific force, with levels that
   adapt to the runner's flight baseline and stance peak.

Per candidate contact (:meth:`StanceDetector._complete`): plausibility (contact, flight and step
durations within bounds, a refractory time, a minimum stance amplitude: walking, standing or a
sensor on a table yield no steps), the events (:func:`.events.time_events`), the foot
(:mod:`.foot`), the step's vertical oscillation and the stance handed to the models.

Where numba is missing the same kernels run as plain Python: the same stances, more slowly.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, field
from typing import Deque

import numpy as np
import numpy.typing as npt

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.errors import SettingsError
import running_load.segmentation.kernels as kn
from running_load.segmentation.events import CUE_WINDOW, StanceWindow, axis_unit, impulse_period, time_events
from running_load.segmentation.foot import FootLabel, FootLabeller
from running_load.segmentation.settings import DetectorSettings
from running_load.segmentation.state import ForwardAxis, detection_filter
from running_load.signal.filters import FloatArray, lowpass_sos, sosfiltfilt_fast
from running_load.signal.stance import STANCE_CUES, STANCE_SITES, Stance, StanceFlag, stance_code, trunk_impulse

#: data kept past the toe-off search window for the zero-phase event filter, in its periods
SETTLE_PERIODS = 0.05
#: a fall below the OFF level this early in a contact ends it only if the signal stays low this long (s)
DIP_MAX_S = 0.03
#: stances over which the rhythm is judged, and its limits
RHYTHM_WINDOW = 8
RHYTHM_MAX_CV = 0.25
RHYTHM_MAX_REJECTED = 0.25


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
            median (coefficient of variation below :data:`RHYTHM_MAX_CV`) and at most one in four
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


@dataclass
class StanceDetector:
    """Streaming stance detector. Feed with :meth:`push` or :meth:`push_many`, end with :meth:`flush`.

    Attributes:
        settings: the settings (replace with :meth:`update_settings` between steps).
        counters: drops and rejections so far.
        status: current units, rate, gravity and running state.
    """

    settings: DetectorSettings = field(default_factory=DetectorSettings)
    counters: DetectorCounters = field(default_factory=DetectorCounters)
    status: DetectorStatus = field(default_factory=DetectorStatus)

    def __post_init__(self) -> None:
        self._reset_stream()

    # ----------------------------------------------------------------------------------- state
    def _reset_stream(self) -> None:
        """Forget the stream (start, backwards time jump): counters are kept.

        The kernel holds the per-sample state in arrays; these attributes mirror its scalars
        while Python runs at one of its events (:meth:`_kernel_out`, :meth:`_kernel_in`).
        """
        self._ks = kn.KernelState()
        self._attrs_newer = True  # the kernel's scalars are to be loaded from the attributes
        self._one = np.zeros((1, kn.IN_COLS))  # push's one-sample chunk
        self._one_row = self._one[0]
        self._last_t = -math.inf
        self._scale = 1.0
        self._gvec: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._lag_s = 0.0  # the detection filter's group delay, designed at the end of the warm-up
        self._filter_rows: list[tuple[float, ...]] = []
        self._filter_zi: list[tuple[float, float]] = []
        self._gap_s = math.inf
        self._saturation_mps2 = math.inf
        self._fixed_up: tuple[float, float, float] | None = None
        if self.settings.vertical_axis != "auto":
            self._fixed_up = axis_unit(self.settings.vertical_axis)
        self._forward_axis = ForwardAxis()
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
        self._rhythm: Deque[float] = collections.deque(maxlen=RHYTHM_WINDOW)  # step time, or NaN: a rejected contact
        self._cue_ct: Deque[tuple[float, float, float]] = collections.deque(maxlen=CUE_WINDOW)  # contact time by cue
        self._recent: tuple[tuple[float, bool, float], ...] = ()  # the impulse period's history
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
        if not self._attrs_newer:
            return not math.isnan(float(self._ks.fs[kn.F_FALL_T]))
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
        code = self._kernel_counts(
            kn.run(self._one, 0, has_q, has_w, ks.cs, ks.fs, ks.ist, ks.ring, ks.reorder, ks.warm)
        )
        return [] if code == kn.EV_END else self._run_kernel(self._one, has_q, has_w, code=code)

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
        x = np.empty((len(t), kn.IN_COLS))
        x[:, 0] = t
        x[:, 1:4] = a
        x[:, 4:8] = math.nan if q is None else q
        x[:, 8:11] = math.nan if g is None else g
        return self._run_kernel(x, q is not None, g is not None)

    def flush(self) -> list[DetectedStance]:
        """End of stream: release the reorder window and complete a stance whose toe-off was seen.

        A stance still in contact at the end is incomplete and is counted, not emitted.
        """
        out = self._drain_reorder()
        if not self._attrs_newer:  # the kernel's scalars are the current ones
            self._kernel_out()
            self._attrs_newer = True
        if self.status.warmed_up and math.isfinite(self._fall_t):
            pending, self._fall_t = self._fall_t, math.nan
            out.extend(self._complete(pending, self._last_t))
        elif self._in_contact:
            self.counters.stances_rejected_partial += 1
            self._in_contact = False
        return out

    # ------------------------------------------------------------------------------ the kernel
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
        cs[kn.C_DIP_MAX_S] = DIP_MAX_S
        cs[kn.C_COMPLETE_AFTER_S] = st.to_search_s + SETTLE_PERIODS / st.event_cutoff_hz - self._lag_s
        cs[kn.C_LONG_CONTACT_S] = st.max_contact_s + st.td_search_s
        cs[kn.C_RUNNING_TIMEOUT_S] = st.running_timeout_s
        cs[kn.C_WARMUP_S] = st.warmup_s
        rows = self._filter_rows
        if len(rows) > 8:
            raise SettingsError(f"the detection filter has {len(rows)} sections, the kernel holds 8")
        cs[kn.C_N_SECTIONS] = len(rows)
        for k, row in enumerate(rows):
            cs[kn.C_SOS + 6 * k : kn.C_SOS + 6 * k + 6] = row
        for k, zi in enumerate(self._filter_zi):
            cs[kn.C_SOS + 6 * len(rows) + 2 * k : kn.C_SOS + 6 * len(rows) + 2 * k + 2] = zi
        ks.settings = st

    def _kernel_in(self) -> None:
        """The attributes' scalars into the kernel's state (Python may have changed them)."""
        ks = self._ks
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
        """What the kernel changed that others read between calls; returns the event.

        That is the counters, ``status.running`` and the feet; ``r`` is :func:`kernels.run`'s packed
        return value.
        """
        c = self.counters
        c.samples_received += r >> kn.RET_RECEIVED_SHIFT
        c.samples_accepted += (r >> kn.RET_ACCEPTED_SHIFT) & (kn.RET_COUNT_MAX - 1)
        if r & kn.RET_SYNC:
            ist = self._ks.ist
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
        try:
            while ks.ist[kn.I_N_REORDER] > 0:
                if ks.settings is not self.settings:
                    self._kernel_settings()
                ks.cs[kn.C_REORDER_S] = -math.inf  # every waiting sample is ready (the warm-up's end rebuilds cs)
                out.extend(self._run_kernel(np.empty((0, kn.IN_COLS)), False, False, mirror=True))
                ks = self._ks
        finally:
            self._ks.settings = None  # rebuilt, with the real window, at the next call
        return out

    def _window_since(self, lo_t: float) -> FloatArray:
        """The buffered rows (t, ax, ay, az, fv, wx, wy, wz) with ``t >= lo_t``, oldest first, as a new (n, 8) array."""
        return self._ks.window_since(lo_t)

    # --------------------------------------------------------------------------------- warm-up
    def _finish_warmup(self) -> list[DetectedStance]:
        """Units, rate, gravity and levels from the warm-up's samples; the kernel then processes them."""
        st = self.settings
        ks = self._ks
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
            ks.ist[kn.I_N_WARM] = 0
            return []
        dts = np.diff(stamps)
        self.status.rate_hz = float(1.0 / np.median(dts)) if len(dts) else float("nan")
        gx, gy, gz = (float(v) for v in np.mean(acc, axis=0) * self._scale)
        self._gvec = (gx, gy, gz)
        self._filter_rows, self._filter_zi, self._lag_s = detection_filter(st.detect_cutoff_hz, self.status.rate_hz)
        self._gap_s = max(st.gap_factor / self.status.rate_hz, 0.02)
        self._saturation_mps2 = 0.99 * st.accel_range_g * G
        self.status.warmed_up = True
        # levels from the warm-up window: flight baseline and stance peak of the vertical signal
        up = self._up()
        fv = acc @ up * self._scale
        ks.seed(float(np.percentile(fv, 5)), float(np.percentile(fv, 95)))
        self._update_tilt(up)
        # the kernel processes the warm-up samples next (its events come back through _run_kernel)
        self._kernel_settings()
        ks.ist[kn.I_REPLAY_POS] = 0
        ks.ist[kn.I_REPLAY_N] = ks.ist[kn.I_N_WARM]
        ks.ist[kn.I_N_WARM] = 0
        return []

    def _up(self) -> FloatArray:
        """The vertical used for projection: the fixed sensor axis, else the gravity estimate."""
        if self._fixed_up is not None:
            return np.array(self._fixed_up)
        g = np.array(self._gvec)
        return g / (np.linalg.norm(g) or 1.0)

    def _update_tilt(self, up: FloatArray) -> None:
        axis = int(np.argmax(np.abs(up)))
        self.status.gravity_direction = (float(up[0]), float(up[1]), float(up[2]))
        self.status.tilt_deg = float(np.degrees(np.arccos(min(1.0, abs(up[axis])))))
        self.status.upside_down = bool(up[axis] < 0)

    def _forward(self) -> FloatArray | None:
        """Unit forward direction in the sensor frame (horizontal in auto mode), or None while unknown."""
        if self.settings.ap_axis != "auto":
            return np.array(axis_unit(self.settings.ap_axis))
        return self._forward_axis.axis

    # ------------------------------------------------------------------------------ completion
    def _complete(self, fall_t: float, t_now: float) -> list[DetectedStance]:
        """A candidate contact ended (its toe-off search is over): check it, time it, emit it or count why not."""
        st = self.settings
        rise_t = self._rise_t
        if not self._open_started_after_flight:
            # the stream began inside this stance: its touch-down was not seen
            self.counters.stances_rejected_partial += 1
            return []
        if rise_t - st.td_search_s < self._gap_end_t:
            # its touch-down search would reach into the gap: a touch-down there cannot be timed (the
            # window's padding may: it starts at the gap's end, the buffer holds nothing before it)
            self.counters.stances_aborted_gap += 1
            return []
        base, peak = self._ks.levels()
        if peak - base < st.min_range_g * G:
            self.counters.stances_rejected_amplitude += 1
            self._judge_rhythm(math.nan)
            return []
        buf = self._window_since(rise_t - st.td_search_s - st.pad_s - 0.1)
        if len(buf) < 16:
            self.counters.stances_rejected_partial += 1
            return []
        t, acc, fv, gyro = buf[:, 0], buf[:, 1:4], buf[:, 4], buf[:, 5:8]
        rate = self.status.rate_hz
        sos = lowpass_sos(2, float(min(st.event_cutoff_hz, 0.9 * 0.5 * rate)), float(rate))
        fv_f = sosfiltfilt_fast(sos, fv) if len(fv) > 15 else fv
        # timing anchors on the zero-phase copy: the causal filter's delay must not shift them
        anchor = base + st.off_fraction * (peak - base)
        rise_t = kn.last_crossing_before(t, fv_f, anchor, rise_t, rise_t - 0.1, True, rise_t)
        fall_t = kn.last_crossing_before(t, fv_f, anchor, fall_t, fall_t - 0.1, False, fall_t)
        up = self._up()
        h = acc - fv[:, None] * up
        self._forward_axis.update_horizontal(t, h, up, rise_t, fall_t)  # for the AP events and the foot labels
        window = StanceWindow(t, acc, fv, fv_f, gyro, h, up, self._forward(), sos, rise_t, fall_t, base, peak)
        ev = time_events(window, st, self._last_td, self._rhythm, self._cue_ct)
        if ev.gyro_implausible:
            self.counters.stances_at_sensor_gyro_implausible += 1
        if ev.cue_times is not None:
            self._cue_ct.append(ev.cue_times)
        td, to = ev.touchdown_s, ev.toeoff_s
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
        period, self._recent = impulse_period(
            self._recent, self._last_td, td, to, step_time, trunk_impulse(t, ev.f_vertical, td, to)
        )
        # the trunk's vertical excursion over the step that ends here (touch-down to touch-down):
        # the whole step is in the buffer only now, and the estimator sees the stance window alone
        oscillation = math.nan
        if step_time is not None and self._last_td - 0.01 >= self._gap_end_t:
            step_rows = self._window_since(self._last_td - 0.01)
            if len(step_rows) >= 8:
                oscillation = kn.vertical_excursion(step_rows[:, 0], step_rows[:, 4], self._last_td, td, G)
        self._last_td = td
        flags = StanceFlag.NONE
        # the window is one run of rows (the buffer is in time order): slices, and the rate check in the same loop
        i0, i1, n_irregular = kn.stance_window(t, td - st.pad_s, t_now, rate)
        n_win = i1 - i0
        if n_win > 1 and n_irregular / (n_win - 1) > 0.1:
            flags |= StanceFlag.IRREGULAR_RATE
        if self._open_clipped:
            flags |= StanceFlag.CLIPPED
        if self._open_gap:
            flags |= StanceFlag.GAP
            self._open_gap = False
        self._update_tilt(self._up_from_gravity())
        self._last_valid_t = t_now
        self.status.running = True
        self._judge_rhythm(step if math.isfinite(step) else 0.0)
        foot = self._foot_label(t, gyro, td, to)
        stance = Stance(
            t_s=t[i0:i1].copy(),
            f_vertical_mps2=ev.f_vertical[i0:i1].copy(),
            touchdown_s=float(td),
            toeoff_s=float(to),
            step_time_s=step_time,
            impulse_period_s=period,
            flags=flags,
            extra={
                "saturated_fraction": self._open_clipped / max(n_win, 1),
                "declared_at_s": float(t_now),
                "foot_left": foot.foot_left,
                "foot_confidence": foot.confidence,
                "vertical_oscillation_m": oscillation,
                # NaN while too few steps tell the rhythm
                "rhythm_trusted": math.nan if math.isnan(self.status.rhythm_cv) else float(self.status.rhythm_trusted),
                "rhythm_s": ev.rhythm_s,
                "sensor_site_code": stance_code(STANCE_SITES, st.sensor_site),
                "toeoff_cue_code": stance_code(STANCE_CUES, ev.cue),
                # how far the toe-off cues disagree on this contact (s; NaN: fewer than two compared)
                "cue_spread_s": _spread(ev.cue_times),
            },
        )
        idx = self.counters.stances_emitted
        self.counters.stances_emitted += 1
        return [DetectedStance(stance, idx, t_now, self.status.tilt_deg, foot, ev.cue)]

    def stream_hint(self) -> str:
        """What to check when a stream gives no step: the mounting, the range, the rate (empty: nothing stands out).

        A declared ``vertical_axis`` more than 45 degrees off the gravity the stream shows (its mean
        specific force points up) is named with the axis gravity lies along; a running trunk's
        vertical signal spans more than ``min_range_g`` from flight to stance peak; the detector's
        filters need tens of samples a stance.
        """
        if not self._attrs_newer:  # the kernel's scalars are the current ones
            self._kernel_out()
            self._attrs_newer = True
        st, status = self.settings, self.status
        if not status.warmed_up:
            return ""
        g = np.array(self._gvec)
        norm = float(np.linalg.norm(g))
        hints = []
        if norm > 0 and self._fixed_up is not None:
            up = g / norm
            along = float(up @ np.array(self._fixed_up))
            if along < math.cos(math.radians(45.0)):
                k = int(np.argmax(np.abs(up)))
                name = ("-" if up[k] < 0 else "") + "xyz"[k]
                # the signal's range and all else follow from the axis: this is the one thing to say
                return (
                    f"vertical_axis is {st.vertical_axis}, which reads {norm * along / G:+.2f} g on average, while "
                    f"gravity lies along {name} ({norm * abs(up[k]) / G:+.2f} g): set vertical_axis to {name} or auto"
                )
        base, peak = self._ks.levels()
        if math.isfinite(peak - base) and peak - base < st.min_range_g * G:
            hints.append(
                f"the vertical signal's flight-to-peak range is {(peak - base) / G:.2f} g, below min_range_g "
                f"({st.min_range_g:g} g): not running, or not the vertical axis (vertical_axis, accel_units)"
            )
        if math.isfinite(status.rate_hz) and status.rate_hz < 50.0:
            hints.append(f"the stream's rate is {status.rate_hz:.0f} Hz: a stance needs 50 Hz or more to be timed")
        return "; ".join(hints)

    def _up_from_gravity(self) -> FloatArray:
        """The gravity estimate's direction (the tilt is the sensor's, even with a declared vertical axis)."""
        g = np.array(self._gvec)
        return g / (np.linalg.norm(g) or 1.0)

    def _judge_rhythm(self, step_s: float) -> None:
        """Update :attr:`DetectorStatus.rhythm_trusted` with a stance's step time (NaN: rejected; 0: unknown)."""
        self._rhythm.append(step_s)
        r = np.array(self._rhythm)
        steps = r[np.isfinite(r) & (r > 0)]
        if len(steps) < 4:
            self.status.rhythm_cv = math.nan
            self.status.rhythm_trusted = False
            return
        rejected = float(np.mean(~np.isfinite(r)))
        self.status.rhythm_cv = float(np.std(steps) / np.mean(steps))
        self.status.rhythm_trusted = self.status.rhythm_cv <= RHYTHM_MAX_CV and rejected <= RHYTHM_MAX_REJECTED

    def _foot_label(self, t: FloatArray, gyro: FloatArray, td: float, to: float) -> FootLabel:
        """Stance-mean yaw (about the vertical) and roll (about the forward axis) rates -> the foot."""
        n, nonzero, w0, w1, w2 = kn.stance_means(t, gyro, td, to)
        forward = self._forward()
        # a gyro field of exact zeros is a driver filling it, not a gyro: no cue (it would read as one foot)
        if not n or forward is None or not nonzero:
            return self._feet.label(td, math.nan, math.nan, self.settings.sensor_site)
        w = np.array([w0, w1, w2])
        return self._feet.label(td, float(w @ self._up()), float(w @ forward), self.settings.sensor_site)


__all__ = ["DetectedStance", "DetectorCounters", "DetectorSettings", "DetectorStatus", "StanceDetector"]


def _spread(cue_times: tuple[float, float, float] | None) -> float:
    """The range of the finite contact times of the toe-off cues (s), NaN with fewer than two."""
    finite = [v for v in cue_times or () if math.isfinite(v)]
    return max(finite) - min(finite) if len(finite) >= 2 else math.nan
