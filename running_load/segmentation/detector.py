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
import heapq
import itertools
import math
from dataclasses import dataclass, field
from typing import Deque, NamedTuple

import numpy as np
import numpy.typing as npt
import scipy.signal

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.errors import SettingsError
from running_load.segmentation.foot import SITES, FootLabel, FootLabeller
from running_load.signal import FloatArray, lowpass_sos as _lowpass_sos
from running_load.stance import Stance, StanceFlag

ACCEL_UNITS = ("auto", "mps2", "g")
AP_AXES = ("auto", "x", "-x", "y", "-y", "z", "-z")
EVENT_METHODS = ("free_fall_edges", "ap_extrema", "vertical_levels")
TOEOFF_CUES = ("auto", "edge", "ap_minimum")
#: data kept past the toe-off search window for the zero-phase event filter, in its periods
#: (0.05 / 20 Hz = 2.5 ms; on the 21 shared trials 0.05 and 0.1 give the same events, 0.03 moves toe-off)
_SETTLE_PERIODS = 0.05
#: a fall below the OFF level this early in a contact ends it only if the signal stays low this long (s)
_DIP_MAX_S = 0.03
#: stances over which the toe-off cues' consistency is compared
_CUE_WINDOW = 10
#: stances over which the rhythm is judged, and its limits
_RHYTHM_WINDOW = 8
_RHYTHM_MAX_CV = 0.25
_RHYTHM_MAX_REJECTED = 0.25


@dataclass(frozen=True)
class DetectorSettings:
    """Settings of the stance detector (SI units; documented ranges are checked).

    Attributes:
        accel_units: ``auto`` (detect g at start and convert, with a warning), ``mps2`` (REP-145;
            a stream that looks like g is refused) or ``g`` (always converted).
        accel_range_g: the sensor's range; samples within 1 % of it count as saturated.
        use_orientation: take the vertical from the samples' orientation instead of the signal.
        warmup_s: samples used to estimate units, rate, gravity and levels before detecting.
        gravity_tau_s: time constant of the running gravity estimate (s).
        detect_cutoff_hz: causal low-pass of the vertical signal used for detection (Hz).
        event_cutoff_hz: zero-phase low-pass used to time the events (Hz).
        on_fraction: hysteresis ON level, as a fraction of the flight-to-peak range.
        off_fraction: hysteresis OFF level (below ``on_fraction``).
        td_level_fraction: ``vertical_levels`` touch-down level (fraction of the range).
        to_level_fraction: ``vertical_levels`` toe-off level (fraction of the range).
        event_method: ``free_fall_edges`` (default), ``ap_extrema`` or ``vertical_levels``.
        td_edge_fraction / to_edge_fraction: ``free_fall_edges``: the loading edge is the first
            rise through ``td_edge_fraction`` of the stance's peak, the unloading edge the last fall
            through ``to_edge_fraction`` of it (above the late-stance bump of a sacral sensor).
        td_offset_s: added to the ``free_fall_edges`` touch-down (s): the lag between the trunk's
            loading edge and the force's 20 N contact (default: the median over 7 runners, 2-5 m/s,
            sacrum and upper back; ``calibrate_athlete`` fits the athlete's).
        to_offset_s: added to the ``free_fall_edges`` toe-off, whichever cue gave it (s): 0 for
            the population, the athlete's from ``calibrate_athlete``.
        edge_toeoff_lag_s: the unloading edge's tangent foot lies this much before the force's
            20 N toe-off (population median over the same 7 runners; the AP cue needs none).
        toeoff_cue: ``free_fall_edges`` toe-off from ``auto`` (per stream, the cue whose contact
            times vary less), ``edge`` (the unloading edge) or ``ap_minimum`` (the AP minimum).
        ap_axis: ``auto`` (the principal horizontal axis, signed by braking: any mounting) or the
            sensor axis that points forward when the mounting is known (``x``, ``-x``, ``y``, ...),
            used as recorded.
        vertical_axis: ``auto`` (the gravity direction estimated from the signal, or the
            orientation) or the sensor axis along the trunk when the mounting is known (``z``,
            ``-x``, ...), used as recorded: no tilt correction.
        min_contact_s / max_contact_s: plausible contact times (s).
        min_step_s / max_step_s: plausible touch-down to touch-down times (s); ``min_step_s`` is
            also the refractory time after a touch-down.
        min_range_g: smallest flight-to-peak range of the vertical signal that counts as running (g).
        level_block_s: block over which the flight minimum and stance maximum are taken (s); a
            block must hold a whole step, so running cadence must exceed 60/level_block_s steps/min.
        pad_s: samples kept before touch-down in the stance window (for the models' filter).
        td_search_s: how far before the rising anchor touch-down may lie (s).
        td_search_after_s: how far after it (s): the vertical impact follows within ~10 ms.
        to_search_s: how far after the OFF crossing toe-off may lie (s). A stance is declared
            ``to_search_s + 0.05 / event_cutoff_hz`` after the OFF crossing of the zero-phase
            signal: this sets the detection latency (about 13 ms after toe-off by default).
        reorder_window_s: samples may arrive this much out of order and are still used (s); each
            sample waits this long before it is processed, so it adds as much to the latency
            (4 ms: two samples at 500 Hz, four at 1 kHz).
        gap_factor: a gap longer than this many nominal sample periods (and 20 ms) is a gap.
        time_jump_reset_s: a stamp this much older than the newest one resets the detector (s).
        buffer_s: samples kept in memory (s): memory is bounded by time, not by session length.
        running_timeout_s: no valid stance for this long and the ``running`` flag drops (s).
        sensor_site: where the IMU is worn, for the foot labels: ``pelvis`` (sacrum, lower back),
            ``upper_back``, or ``auto`` (label only where the two sites' rules agree).
    """

    accel_units: str = "auto"
    accel_range_g: float = 16.0
    use_orientation: bool = False
    warmup_s: float = 1.0
    gravity_tau_s: float = 4.0
    detect_cutoff_hz: float = 15.0
    event_cutoff_hz: float = 20.0
    on_fraction: float = 0.35
    off_fraction: float = 0.25
    td_level_fraction: float = 0.05
    to_level_fraction: float = 0.08
    event_method: str = "free_fall_edges"
    td_edge_fraction: float = 0.3
    to_edge_fraction: float = 0.4
    td_offset_s: float = -0.013
    to_offset_s: float = 0.0
    edge_toeoff_lag_s: float = 0.025
    toeoff_cue: str = "auto"
    ap_axis: str = "auto"
    vertical_axis: str = "auto"
    min_contact_s: float = 0.08
    max_contact_s: float = 0.45
    min_step_s: float = 0.2
    max_step_s: float = 1.0
    min_range_g: float = 0.8
    level_block_s: float = 0.5
    pad_s: float = 0.04
    td_search_s: float = 0.05
    td_search_after_s: float = 0.01
    to_search_s: float = 0.04
    reorder_window_s: float = 0.004
    gap_factor: float = 5.0
    time_jump_reset_s: float = 0.5
    buffer_s: float = 3.0
    running_timeout_s: float = 2.0
    sensor_site: str = "auto"

    def __post_init__(self) -> None:
        if self.accel_units not in ACCEL_UNITS:
            raise SettingsError(f"accel_units must be one of {ACCEL_UNITS}, got {self.accel_units!r}")
        if self.vertical_axis not in AP_AXES:
            raise SettingsError(f"vertical_axis must be one of {AP_AXES}, got {self.vertical_axis!r}")
        if self.ap_axis not in AP_AXES:
            raise SettingsError(f"ap_axis must be one of {AP_AXES}, got {self.ap_axis!r}")
        if self.sensor_site not in SITES:
            raise SettingsError(f"sensor_site must be one of {SITES}, got {self.sensor_site!r}")
        if self.toeoff_cue not in TOEOFF_CUES:
            raise SettingsError(f"toeoff_cue must be one of {TOEOFF_CUES}, got {self.toeoff_cue!r}")
        if self.event_method not in EVENT_METHODS:
            raise SettingsError(f"event_method must be one of {EVENT_METHODS}, got {self.event_method!r}")
        positive = (
            "accel_range_g warmup_s gravity_tau_s detect_cutoff_hz event_cutoff_hz min_contact_s "
            "max_contact_s min_step_s max_step_s min_range_g level_block_s pad_s td_search_s to_search_s "
            "gap_factor time_jump_reset_s buffer_s running_timeout_s"
        ).split()
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise SettingsError(f"{name} must be finite and > 0, got {value!r}")
        if not (math.isfinite(self.reorder_window_s) and self.reorder_window_s >= 0):
            raise SettingsError(f"reorder_window_s must be finite and >= 0, got {self.reorder_window_s!r}")
        for name in ("td_offset_s", "to_offset_s", "edge_toeoff_lag_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and abs(value) <= 0.15):
                raise SettingsError(f"{name} must be finite and within [-0.15, 0.15] s, got {value!r}")
        for name in ("on_fraction", "off_fraction", "td_level_fraction", "to_level_fraction", "td_edge_fraction", "to_edge_fraction"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0 < value < 1):
                raise SettingsError(f"{name} must be within (0, 1), got {value!r}")
        pairs = [
            ("off_fraction", "on_fraction"),
            ("min_contact_s", "max_contact_s"),
            ("min_step_s", "max_step_s"),
        ]
        for lo, hi in pairs:
            if getattr(self, lo) >= getattr(self, hi):
                raise SettingsError(f"{lo}={getattr(self, lo)} must be < {hi}={getattr(self, hi)}")
        if self.buffer_s < self.max_contact_s + self.pad_s + self.td_search_s + 0.5:
            raise SettingsError(f"buffer_s={self.buffer_s} is too short to hold the longest stance window")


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
    """

    stance: Stance
    index: int
    declared_at_s: float
    tilt_deg: float
    foot: FootLabel = FootLabel(None, 0.0, math.nan)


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
    """

    settings: DetectorSettings = field(default_factory=DetectorSettings)
    counters: DetectorCounters = field(default_factory=DetectorCounters)
    status: DetectorStatus = field(default_factory=DetectorStatus)

    def __post_init__(self) -> None:
        self._reset_stream()

    # ----------------------------------------------------------------------------------- state
    def _reset_stream(self) -> None:
        """Forget the stream (start, backwards time jump): counters are kept."""
        self._reorder: list[tuple[float, int, _Sample]] = []
        self._seq = 0
        self._newest_t = -math.inf
        self._last_t = -math.inf
        self._warm: list[_Sample] = []
        self._buf: Deque[tuple[float, float, float, float, float]] = collections.deque()  # t, ax, ay, az, fv
        self._scale = 1.0
        self._gvec: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._levels_cache: tuple[float, float] | None = None
        self._sos_rows: list[tuple[float, ...]] | None = None
        self._sos_init: list[tuple[float, float]] = []
        self._lag_s = 0.0
        self._gap_s = math.inf
        self._saturation_mps2 = math.inf
        self._fixed_up: tuple[float, float, float] | None = None
        if self.settings.vertical_axis != "auto":
            name = self.settings.vertical_axis
            unit = [0.0, 0.0, 0.0]
            unit["xyz".index(name[-1])] = -1.0 if name.startswith("-") else 1.0
            self._fixed_up = (unit[0], unit[1], unit[2])
        self._ap_sign = 0.0
        self._ap_drift: FloatArray | None = None  # propulsion minus braking, mean over stances
        self._zi: list[list[float]] | None = []
        self._in_contact = False
        self._rise_t = math.nan
        self._fall_t = math.nan
        self._dip_t = math.nan  # OFF crossing of a stance still too short to have ended
        self._open_clipped = 0
        self._open_gap = False
        self._prev_fv = math.nan
        self._prev_t = math.nan
        # flight baseline and stance peak: min and max of the filtered vertical per block of
        # level_block_s, median over the last three blocks (independent of the detection itself)
        self._mins: Deque[float] = collections.deque(maxlen=3)
        self._maxs: Deque[float] = collections.deque(maxlen=3)
        self._block_start = math.nan
        self._block_min = math.inf
        self._block_max = -math.inf
        self._last_td = math.nan
        self._last_valid_t = -math.inf
        self._seen_flight = False
        self._open_started_after_flight = False
        self._gap_end_t = -math.inf  # first sample after the last gap: no stance window may reach before it
        self._ap_axis: FloatArray | None = None
        self._feet = FootLabeller()
        self._rhythm: Deque[float] = collections.deque(maxlen=_RHYTHM_WINDOW)  # step time, or NaN: a rejected contact
        self._cue_ct: Deque[tuple[float, float]] = collections.deque(maxlen=_CUE_WINDOW)  # contact time by each toe-off cue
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
        if t < self._newest_t - self.settings.time_jump_reset_s:
            # looped replay, /clock reset: the open step is dropped, the stream starts again
            self.counters.time_resets += 1
            self._reset_stream()
        if t <= self._last_t:
            if t == self._last_t:
                self.counters.dropped_duplicate += 1
            else:
                self.counters.dropped_out_of_order += 1
            return out
        if any(t == s[0] for s in self._reorder):
            self.counters.dropped_duplicate += 1
            return out
        self._newest_t = max(self._newest_t, t)
        heapq.heappush(self._reorder, (t, self._seq, _Sample(t, (ax, ay, az), orientation, gyro)))
        self._seq += 1
        while self._reorder and self._reorder[0][0] <= self._newest_t - self.settings.reorder_window_s:
            _, _, s = heapq.heappop(self._reorder)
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
        out: list[DetectedStance] = []
        qs = [None] * len(t) if q is None else [tuple(row) for row in q.tolist()]
        ws = [None] * len(t) if gyro is None else [tuple(row) for row in np.asarray(gyro, dtype=float).reshape(-1, 3).tolist()]
        if len(ws) != len(t):
            raise SettingsError(f"push_many needs as many gyro rows as samples, got {len(ws)} and {len(t)}")
        for tk, ak, qk, wk in zip(t.tolist(), a.tolist(), qs, ws):
            out.extend(self.push(tk, ak, qk, wk))
        return out

    def flush(self) -> list[DetectedStance]:
        """End of stream: release the reorder window and complete a stance whose toe-off was seen.

        A stance still in contact at the end is incomplete and is counted, not emitted.
        """
        out: list[DetectedStance] = []
        while self._reorder:
            _, _, s = heapq.heappop(self._reorder)
            out.extend(self._release(s))
        if self.status.warmed_up and math.isfinite(self._fall_t):
            pending, self._fall_t = self._fall_t, math.nan
            out.extend(self._complete(pending, self._last_t))
        elif self._in_contact:
            self.counters.stances_rejected_partial += 1
            self._in_contact = False
        return out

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
        acc = np.array([w.a for w in self._warm])
        stamps = np.array([w.t for w in self._warm])
        # over whole strides the mean specific force is g straight up: its norm is ~1 in g and
        # ~9.8 in m/s^2 whatever the gait (the median of |a| is not: flight reads ~0)
        looks_g = float(np.linalg.norm(np.mean(acc, axis=0))) < 3.5
        self.status.units = "g" if looks_g else "mps2"
        if st.accel_units == "g" or (st.accel_units == "auto" and looks_g):
            self._scale = G
            self.status.units_converted = True
        elif st.accel_units == "mps2" and looks_g:
            self.status.units_refused = True
            self.counters.dropped_units_refused += len(self._warm)
            self.counters.samples_accepted -= len(self._warm)
            self._warm = []
            return []
        dts = np.diff(stamps)
        self.status.rate_hz = float(1.0 / np.median(dts)) if len(dts) else float("nan")
        self._gravity = np.mean(acc, axis=0) * self._scale
        nyq = 0.5 * self.status.rate_hz
        sos = scipy.signal.butter(2, min(st.detect_cutoff_hz, 0.9 * nyq) / nyq, output="sos")
        self._sos_rows = [tuple(float(v) for v in row) for row in sos]
        # group delay at low frequency of the 2nd-order Butterworth: sqrt(2) / (2 pi fc)
        self._lag_s = math.sqrt(2.0) / (2.0 * math.pi * min(st.detect_cutoff_hz, 0.9 * nyq))
        self._sos_init = [(float(r[0]), float(r[1])) for r in scipy.signal.sosfilt_zi(sos)]
        self._zi = []
        self._gap_s = max(st.gap_factor / self.status.rate_hz, 0.02)
        self._saturation_mps2 = 0.99 * st.accel_range_g * G
        self.status.warmed_up = True
        # levels from the warm-up window: flight baseline and stance peak of the vertical signal
        up = self._up()
        fv = acc @ up * self._scale
        self._mins.append(float(np.percentile(fv, 5)))
        self._maxs.append(float(np.percentile(fv, 95)))
        self._levels_cache = None
        self._update_tilt(up)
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

    def _levels(self) -> tuple[float, float]:
        """Flight baseline and stance peak of the filtered vertical signal.

        The baseline is not taken below free fall (0): the dips a rotating pelvis or upper trunk
        adds in flight would lower the hysteresis levels until the flight's bumps cross them.
        """
        if self._levels_cache is None:
            self._levels_cache = (max(float(np.median(self._mins)), 0.0), float(np.median(self._maxs)))
        return self._levels_cache

    @property
    def _gravity(self) -> FloatArray:
        return np.array(self._gvec)

    @_gravity.setter
    def _gravity(self, value: npt.ArrayLike) -> None:
        gx, gy, gz = (float(v) for v in np.asarray(value, dtype=float).reshape(3))
        self._gvec = (gx, gy, gz)

    def _lowpass(self, x: float) -> float:
        """The detection low-pass, one sample: ``sosfilt``'s transposed direct form II, written out.

        ``scipy.signal.sosfilt`` costs about 220 us per call for one sample (measured here, most
        of it argument handling); this loop over the same scipy-designed sections costs about 2 us
        and gives the same numbers (test_detector.py checks it against ``sosfilt``).
        """
        zi = self._zi
        assert zi is not None and self._sos_rows is not None
        if not zi:
            for row in self._sos_init:
                zi.append([row[0] * x, row[1] * x])
        y = x
        for (b0, b1, b2, _a0, a1, a2), z in zip(self._sos_rows, zi):
            out = b0 * y + z[0]
            z[0] = b1 * y - a1 * out + z[1]
            z[1] = b2 * y - a2 * out
            y = out
        return y

    def _process(self, s: _Sample) -> list[DetectedStance]:
        """One accepted sample, in scalar Python (numpy's per-call overhead dominates at one sample)."""
        st = self.settings
        sc = self._scale
        ax, ay, az = s.a[0] * sc, s.a[1] * sc, s.a[2] * sc
        dt = s.t - self._prev_t if self._prev_t == self._prev_t else math.nan
        out: list[DetectedStance] = []
        gx, gy, gz = self._gvec
        if dt == dt:
            if dt > self._gap_s:
                self.counters.gaps += 1
                if self._in_contact or self._fall_t == self._fall_t:
                    # the open stance, or one waiting for its toe-off search, lost samples
                    self.counters.stances_aborted_gap += 1
                self._in_contact = False
                self._fall_t = math.nan
                self._seen_flight = False  # the stream may resume inside a contact
                self._gap_end_t = s.t
                self._open_gap = True
                self._last_td = math.nan  # no step time across a gap
                self._zi = []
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
        if self._block_start != self._block_start:
            self._block_start = s.t
        if f < self._block_min:
            self._block_min = f
        if f > self._block_max:
            self._block_max = f
        if s.t - self._block_start >= st.level_block_s:
            self._mins.append(self._block_min)
            self._maxs.append(self._block_max)
            self._levels_cache = None
            self._block_start, self._block_min, self._block_max = s.t, math.inf, -math.inf
        base, peak = self._levels()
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
            if self._fall_t == self._fall_t and s.t - self._fall_t >= st.to_search_s + _SETTLE_PERIODS / st.event_cutoff_hz - self._lag_s:
                pending = self._fall_t
                self._fall_t = math.nan
                out.extend(self._complete(pending, s.t))
            if moving and f > on_level and (self._last_td != self._last_td or s.t - self._rise_t >= st.min_step_s):
                if self._fall_t == self._fall_t:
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
                if self._dip_t != self._dip_t:
                    self._dip_t = self._crossing_time(off_level, t_now=s.t, f_now=f)
                # no running contact is shorter than min_contact_s: an earlier fall is the dip after
                # an impact transient (a real sacral sensor dips to ~0 there), unless the signal stays
                # low for _DIP_MAX_S
                if self._dip_t - self._rise_t >= st.min_contact_s or s.t - self._dip_t >= _DIP_MAX_S:
                    self._in_contact = False
                    self._fall_t = self._dip_t
                    self._dip_t = math.nan
            elif self._dip_t == self._dip_t:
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
        t_prev = self._buf[-2][0]
        f_prev = self._prev_fv
        if f_now == f_prev:
            return t_now
        w = (level - f_prev) / (f_now - f_prev)
        return t_prev + min(max(w, 0.0), 1.0) * (t_now - t_prev)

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
        base, peak = self._levels()
        if peak - base < st.min_range_g * G:
            self.counters.stances_rejected_amplitude += 1
            self._judge_rhythm(math.nan)
            return []
        lo_t = rise_t - st.td_search_s - st.pad_s - 0.1
        # the window only, from the right: converting the whole buffer_s deque cost ~1 ms a stance
        rows = list(itertools.takewhile(lambda row: row[0] >= lo_t, reversed(self._buf)))
        if len(rows) < 16:
            self.counters.stances_rejected_partial += 1
            return []
        buf = np.array(rows[::-1])
        t, acc, fv, gyro = buf[:, 0], buf[:, 1:4], buf[:, 4], buf[:, 5:8]
        rate = self.status.rate_hz
        nyq = 0.5 * rate
        sos = _lowpass_sos(2, float(min(st.event_cutoff_hz, 0.9 * nyq)), float(rate))
        fv_f = scipy.signal.sosfiltfilt(sos, fv) if len(fv) > 15 else fv
        # timing anchors on the zero-phase copy: the causal filter's delay must not shift them
        anchor = base + st.off_fraction * (peak - base)
        rise_t = _last_crossing_before(t, fv_f, anchor, rise_t, rise_t - 0.1, rising=True, default=rise_t)
        fall_t = _last_crossing_before(t, fv_f, anchor, fall_t, fall_t - 0.1, rising=False, default=fall_t)
        td, to = math.nan, math.nan
        self._update_ap_sign(t, acc, fv, rise_t, fall_t)  # the forward axis: AP events and foot labels
        if st.event_method == "free_fall_edges":
            td, to = _free_fall_edges(
                t, fv_f, rise_t, fall_t, st.td_search_s, st.to_search_s, st.td_edge_fraction, st.to_edge_fraction
            )
            to += st.edge_toeoff_lag_s
            ap = self._ap_signal(acc, fv)
            if ap is not None and math.isfinite(td) and math.isfinite(to) and st.toeoff_cue != "edge":
                to = self._pick_toeoff(td, to, t, scipy.signal.sosfiltfilt(sos, ap) if len(ap) > 15 else ap, fall_t)
            td += st.td_offset_s
            to += st.to_offset_s
        elif st.event_method == "ap_extrema":
            ap = self._ap_signal(acc, fv)
            if ap is not None:
                ap_f = scipy.signal.sosfiltfilt(sos, ap) if len(ap) > 15 else ap
                # a touch-down cue at the window's edge is no cue (fall back to the vertical);
                # a toe-off cue there is kept: its error is bounded by the window
                td = _extremum(
                    t, ap_f, rise_t - st.td_search_s, rise_t + st.td_search_after_s, maximum=True, allow_edge=False
                )
                to = _extremum(t, ap_f, fall_t - 0.02, fall_t + st.to_search_s, maximum=False, allow_edge=True)
        if not (math.isfinite(td) and math.isfinite(to)):
            rng = peak - base
            td = _last_crossing_before(
                t, fv_f, base + st.td_level_fraction * rng, rise_t, rise_t - st.td_search_s, rising=True,
                default=rise_t - st.td_search_s,
            )
            to = _first_crossing_after(t, fv_f, base + st.to_level_fraction * rng, fall_t, fall_t + st.to_search_s)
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
        self._last_td = td
        step_time = step if math.isfinite(step) and step <= st.max_step_s else None
        win = (t >= td - st.pad_s) & (t <= t_now)
        flags = StanceFlag.NONE
        n_win = int(win.sum())
        if self._open_clipped:
            flags |= StanceFlag.CLIPPED
        if self._open_gap:
            flags |= StanceFlag.GAP
            self._open_gap = False
        dts = np.diff(t[win])
        if len(dts) and np.mean(np.abs(dts * rate - 1.0) > 0.2) > 0.1:
            flags |= StanceFlag.IRREGULAR_RATE
        self._update_tilt(self._gravity / (np.linalg.norm(self._gravity) or 1.0))
        self._last_valid_t = t_now
        self.status.running = True
        self._judge_rhythm(step if math.isfinite(step) else 0.0)
        foot = self._foot_label(t, gyro, td, to)
        stance = Stance(
            t_s=t[win].copy(),
            f_vertical_mps2=fv[win].copy(),
            touchdown_s=float(td),
            toeoff_s=float(to),
            step_time_s=step_time,
            flags=flags,
            extra={
                "saturated_fraction": self._open_clipped / max(n_win, 1),
                "declared_at_s": float(t_now),
                "foot_left": foot.foot_left,
                "foot_confidence": foot.confidence,
                "rhythm_trusted": float(self.status.rhythm_trusted),
            },
        )
        idx = self.counters.stances_emitted
        self.counters.stances_emitted += 1
        return [DetectedStance(stance, idx, t_now, self.status.tilt_deg, foot)]

    def _judge_rhythm(self, step_s: float) -> None:
        """Update :attr:`DetectorStatus.rhythm_trusted` with a stance's step time (NaN: rejected; 0: unknown)."""
        self._rhythm.append(step_s)
        r = np.array(self._rhythm)
        steps = r[np.isfinite(r) & (r > 0)]
        rejected = float(np.mean(~np.isfinite(r)))
        if len(steps) < 4:
            self.status.rhythm_cv = math.nan
            self.status.rhythm_trusted = False
            return
        self.status.rhythm_cv = float(np.std(steps) / np.mean(steps))
        self.status.rhythm_trusted = self.status.rhythm_cv <= _RHYTHM_MAX_CV and rejected <= _RHYTHM_MAX_REJECTED

    def _pick_toeoff(self, td: float, to_edge: float, t: FloatArray, ap_f: FloatArray, fall_t: float) -> float:
        """The toe-off cue of this stream: the unloading edge's, or the AP minimum at the end of propulsion.

        Per stream, not per file: the cue whose contact times varied less over the last
        ``_CUE_WINDOW`` stances is used. On a real sacral accelerometer the AP minimum is the
        sharper cue (the vertical carries a late-stance bump there); on marker-derived and
        upper-back signals the unloading edge is (the AP swings of a rotating trunk blur its
        minimum).
        """
        to_ap = _extremum(t, ap_f, fall_t - 0.02, fall_t + self.settings.to_search_s, maximum=False, allow_edge=False)
        self._cue_ct.append((to_edge - td, to_ap - td))
        ct = np.array(self._cue_ct)
        ok = np.isfinite(ct[:, 1])
        if self.settings.toeoff_cue == "ap_minimum":
            return to_ap if math.isfinite(to_ap) else to_edge
        if not math.isfinite(to_ap) or ok.sum() < 4 or len(ct) < 4:
            return to_edge
        return to_ap if float(np.std(ct[ok, 1])) < float(np.std(ct[:, 0])) else to_edge

    def _foot_label(self, t: FloatArray, gyro: FloatArray, td: float, to: float) -> FootLabel:
        """Stance-mean yaw (about the vertical) and roll (about the forward axis) rates -> the foot."""
        in_stance = (t >= td) & (t <= to)
        forward = self._forward()
        if not in_stance.any() or forward is None:
            return self._feet.label(td, math.nan, math.nan, self.settings.sensor_site)
        w = np.mean(gyro[in_stance], axis=0)
        return self._feet.label(td, float(w @ self._up()), float(w @ forward), self.settings.sensor_site)

    def _forward(self) -> FloatArray | None:
        """Unit forward direction in the sensor frame (horizontal in auto mode), or None while unknown."""
        if self.settings.ap_axis != "auto":
            unit = np.zeros(3)
            unit["xyz".index(self.settings.ap_axis[-1])] = -1.0 if self.settings.ap_axis.startswith("-") else 1.0
            return unit
        if self._ap_axis is None or self._ap_sign == 0:
            return None
        return self._ap_sign * self._ap_axis

    def _ap_signal(self, acc: FloatArray, fv: FloatArray) -> FloatArray | None:
        """Specific force along the AP axis: a fixed sensor axis, or the principal horizontal axis
        signed so that braking comes first."""
        if self.settings.ap_axis != "auto":
            name = self.settings.ap_axis
            return (-1.0 if name.startswith("-") else 1.0) * acc[:, "xyz".index(name[-1])]
        if self._ap_axis is None or self._ap_sign == 0:
            return None  # no horizontal signal (vertical-only sensor or not moving)
        return self._ap_sign * ((acc - fv[:, None] * self._up()) @ self._ap_axis)

    def _update_ap_sign(self, t: FloatArray, acc: FloatArray, fv: FloatArray, td: float, to: float) -> None:
        """The forward axis, signed: the horizontal force of a stance brakes first and propels second.

        The mean horizontal specific force of a stance's second half minus its first half points
        forward in every stance, while its sideways part changes sign with the foot; averaged
        over stances it is the forward direction. (The principal axis of the horizontal signal,
        used before, is the sideways sway at the upper back and at slow speeds.)
        """
        up = self._up()
        h = acc - fv[:, None] * up
        mid = 0.5 * (td + to)
        first = h[(t >= td) & (t < mid)]
        second = h[(t >= mid) & (t <= to)]
        if not (len(first) and len(second)):
            return
        d = np.mean(second, axis=0) - np.mean(first, axis=0)
        d -= (d @ up) * up
        self._ap_drift = d if self._ap_drift is None else 0.8 * self._ap_drift + 0.2 * d
        n = float(np.linalg.norm(self._ap_drift))
        if n > 0.05 * G:
            self._ap_axis = self._ap_drift / n
            self._ap_sign = 1.0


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
            return float(t[k - 1] + (level - f[k - 1]) / (f[k] - f[k - 1]) * (t[k] - t[k - 1]))
    return float(default)


def _first_crossing_after(t: FloatArray, f: FloatArray, level: float, after: float, not_after: float) -> float:
    idx = np.flatnonzero((t >= after) & (t <= not_after))
    for k in idx:
        if k > 0 and f[k - 1] > level >= f[k]:
            return float(t[k - 1] + (level - f[k - 1]) / (f[k] - f[k - 1]) * (t[k] - t[k - 1]))
    return float(not_after) if len(idx) else math.nan
