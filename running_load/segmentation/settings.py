"""The stance detector's settings (no ROS import): every value documented, every range checked."""

from __future__ import annotations

import math
from dataclasses import dataclass

from running_load.errors import SettingsError
from running_load.segmentation.foot import SITES

ACCEL_UNITS = ("auto", "mps2", "g")
AP_AXES = ("auto", "x", "-x", "y", "-y", "z", "-z")
EVENT_METHODS = ("free_fall_edges", "ap_extrema", "vertical_levels")
TOEOFF_CUES = ("auto", "edge", "ap_minimum", "free_fall_level")
#: the detector keeps the last 8 step times (its rhythm window, ``detector.RHYTHM_WINDOW``): with the stance's own, 9 at most
RHYTHM_STEPS_MAX = 9
#: the step time at which the unloading edge's lag is ``edge_toeoff_lag_s`` (s): the median step of
#: the 7 validation runners at 2-5 m/s
EDGE_LAG_REF_STEP_S = 0.35
#: the rhythm that scales the lag is clamped to this range (s): the step times it was measured over
#: (1st-99th percentile 0.25-0.41 s); beyond it the lag is not extrapolated
EDGE_LAG_STEP_RANGE_S = (0.25, 0.45)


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
            loading edge and the force's 20 N contact at the pelvis (default: the median over 7
            runners, 2-5 m/s, sacrum; ``calibrate_athlete`` fits the athlete's).
        upper_back_td_shift_s: added to ``td_offset_s`` when ``sensor_site`` is ``upper_back``: the
            force's onset reaches the upper trunk later, through the spine's compliance (the
            loading edge's lag at C7 minus the sacrum's, median over 6 runners).
        to_offset_s: added to the ``free_fall_edges`` toe-off, whichever cue gave it (s): 0 for
            the population, the athlete's from ``calibrate_athlete``.
        to_offset_step_gain: added to the ``free_fall_edges`` toe-off per second of the stream's
            rhythm away from :data:`EDGE_LAG_REF_STEP_S` (s/s; the rhythm as for
            ``edge_toeoff_lag_step_gain``), whichever cue gave it: 0 for the population, the
            athlete's from ``calibrate_athlete`` when its recordings span rhythms (several
            speeds). Runners' toe-off lags change with the rhythm by different amounts (one
            runner's slope was -0.06 where the population's is +0.30), which one offset cannot follow.
        edge_toeoff_lag_s: the unloading edge's tangent foot lies this much before the force's
            20 N toe-off at a step time of :data:`EDGE_LAG_REF_STEP_S` (population median over the
            same 7 runners; the AP cue needs none).
        edge_toeoff_lag_step_gain: how much the unloading edge's lag grows per second of step time
            (s/s), the stream's rhythm (median of the recent step times) clamped to
            :data:`EDGE_LAG_STEP_RANGE_S`. A slower rhythm ends its stance with a longer, flatter
            force tail, which the trunk's edge does not see (population median over 7 runners of
            each runner's slope of lag against step time; 0: one lag for every rhythm).
        toeoff_cue: ``free_fall_edges`` toe-off from ``auto`` (per stream, the cue whose contact
            times vary less; with ``sensor_site`` ``upper_back`` the unloading edge, which beat both
            on every validation runner there), ``edge`` (the unloading edge), ``ap_minimum`` (the
            AP minimum) or ``free_fall_level`` (where the events are timed at the pelvis' centre:
            its vertical specific force falling through ``level_toeoff_g``; the edge elsewhere and
            where the stance has no such crossing).
        level_toeoff_g: the free-fall level cue (g): at toe-off the force, and with it the specific
            force of a point near the centre of mass, falls to zero (free fall); the first
            downward crossing of this level after the stance's peak, on the pelvis' centre's
            zero-phase signal, is a toe-off cue that a shoulder of the unloading edge does not
            move (the edge's tangent does). Low enough to lie on the last part of the unloading,
            high enough that slow runners' signals, which do not reach free fall in their short
            flights, still cross it. 0: no level cue.
        level_toeoff_lag_s / level_toeoff_lag_step_gain: the level crossing lies this much before
            the force's 20 N toe-off at a step time of :data:`EDGE_LAG_REF_STEP_S`, and the lag's
            growth per second of the stream's step time (s/s), as for the unloading edge
            (population medians over the 6 runners timed at the pelvis' centre).
        rhythm_steps: the toe-off lags' rhythm is the median of this many step times: the
            stance's own (its touch-down minus the last) and those before it (at most 9). Four,
            two strides: both feet count alike (an asymmetric runner's steps alternate), one odd
            step does not move it, and after a change of pace the rhythm is the new pace's from the
            third stance on (the median of the 8 steps before the stance: from the sixth).
        ap_axis: ``auto`` (the horizontal direction of propulsion minus braking, averaged over
            stances: any mounting) or the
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
        pelvis_lever_arm_m: ``free_fall_edges`` at the pelvis (``sensor_site`` ``pelvis`` or
            ``auto``), with the angular velocity: the events are timed on the specific force of the
            point this far forward of the sensor (m), the pelvis' centre (half the PSIS-ASIS
            distance), not on the sensor's own, and the stance carries that point's vertical
            specific force to the models. A sensor on the sacrum sits behind the hips, and
            the pelvis' tilt and roll add their tangential and centripetal accelerations to it;
            the centre is nearer the body's centre of mass, whose specific force is the force.
            0 times them on the sensor. Not used at the upper back.
        pelvis_centre_td_shift_s: added to ``td_offset_s`` when the events are timed at the pelvis'
            centre (``pelvis_lever_arm_m``): its loading edge's lag behind the force minus the
            sensor's (median over 6 runners).
        pelvis_centre_edge_lag_shift_s / pelvis_centre_edge_gain_shift: added to
            ``edge_toeoff_lag_s`` and ``edge_toeoff_lag_step_gain`` when the events are timed at the
            pelvis' centre: its unloading edge's lag at the reference step, and the lag's growth with
            the rhythm, minus the population's (the medians over the 6 runners timed there: 27 ms and
            0.54 s/s against 31 ms and 0.30 s/s over every runner and site; the pelvis' centre ends
            a slower stance with a longer, flatter tail than the upper back).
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
    td_offset_s: float = -0.012
    upper_back_td_shift_s: float = -0.006
    to_offset_s: float = 0.0
    to_offset_step_gain: float = 0.0
    edge_toeoff_lag_s: float = 0.031
    edge_toeoff_lag_step_gain: float = 0.30
    toeoff_cue: str = "auto"
    level_toeoff_g: float = 0.3
    level_toeoff_lag_s: float = 0.033
    level_toeoff_lag_step_gain: float = 0.51
    rhythm_steps: int = 4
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
    pelvis_lever_arm_m: float = 0.08
    pelvis_centre_td_shift_s: float = -0.003
    pelvis_centre_edge_lag_shift_s: float = -0.004
    pelvis_centre_edge_gain_shift: float = 0.24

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
        for name in ("td_offset_s", "to_offset_s", "edge_toeoff_lag_s", "upper_back_td_shift_s", "pelvis_centre_td_shift_s",
                     "pelvis_centre_edge_lag_shift_s", "level_toeoff_lag_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and abs(value) <= 0.15):
                raise SettingsError(f"{name} must be finite and within [-0.15, 0.15] s, got {value!r}")
        for name in ("edge_toeoff_lag_step_gain", "to_offset_step_gain", "pelvis_centre_edge_gain_shift", "level_toeoff_lag_step_gain"):
            value = getattr(self, name)
            if not (math.isfinite(value) and abs(value) <= 1.0):
                raise SettingsError(f"{name} must be finite and within [-1, 1], got {value!r}")
        if not (isinstance(self.rhythm_steps, int) and not isinstance(self.rhythm_steps, bool) and 1 <= self.rhythm_steps <= RHYTHM_STEPS_MAX):
            raise SettingsError(f"rhythm_steps must be an integer within [1, {RHYTHM_STEPS_MAX}], got {self.rhythm_steps!r}")
        if not (math.isfinite(self.level_toeoff_g) and 0 <= self.level_toeoff_g <= 1):
            raise SettingsError(f"level_toeoff_g must be finite and within [0, 1] g, got {self.level_toeoff_g!r}")
        if not (math.isfinite(self.pelvis_lever_arm_m) and 0 <= self.pelvis_lever_arm_m <= 0.3):
            raise SettingsError(f"pelvis_lever_arm_m must be finite and within [0, 0.3] m, got {self.pelvis_lever_arm_m!r}")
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


__all__ = ["ACCEL_UNITS", "AP_AXES", "EVENT_METHODS", "TOEOFF_CUES", "DetectorSettings"]
