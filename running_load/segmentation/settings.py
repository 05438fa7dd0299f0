"""The stance detector's settings (no ROS import): every value documented, every range checked."""

from __future__ import annotations

from dataclasses import dataclass

from running_load.errors import SettingsError
from running_load.parameters import CALIBRATION, USER, check_fields, param, specs_of
from running_load.segmentation.foot import SITES

ACCEL_UNITS = ("auto", "mps2", "g")
#: what the tools and nodes say of a stream in g that ``accel_units: auto`` converted
G_CONVERTED = (
    "the IMU stream is in g (its mean is about 1, not 9.8): converted to m/s^2; REP-145 wants m/s^2 "
    "(accel_units: mps2 refuses such a stream, g converts without this warning)"
)
AP_AXES = ("auto", "x", "-x", "y", "-y", "z", "-z")
EVENT_METHODS = ("free_fall_edges", "ap_extrema", "vertical_levels")
TOEOFF_CUES = ("auto", "edge", "ap_minimum", "free_fall_level")
#: the detector keeps the last 8 step times (its rhythm window, ``detector.RHYTHM_WINDOW``): with the
#: stance's own, 9 at most
RHYTHM_STEPS_MAX = 9
#: the step time at which the unloading edge's lag is ``edge_toeoff_lag_s`` (s): the median step of
#: the 7 validation runners at 2-5 m/s
EDGE_LAG_REF_STEP_S = 0.35
#: the rhythm that scales the lag is clamped to this range (s): about the step times the lag is
#: fitted over (the validation runners'); beyond it the lag is not extrapolated
EDGE_LAG_STEP_RANGE_S = (0.25, 0.45)


@dataclass(frozen=True)
class DetectorSettings:
    """Settings of the stance detector.

    Each field is a parameter declared by :func:`~running_load.parameters.param`: its default,
    range, unit, text and tier are beside it, and every value is checked against them
    (``docs/parameters.md`` lists them; ``stance_detector --help`` prints them).
    """

    # ---- the input: what a user sets
    accel_units: str = param(
        "auto",
        "auto: detect g in the warm-up and convert it (a warning says so); mps2: REP-145, a stream in g is "
        "refused; g: always converted",
        choices=ACCEL_UNITS,
        tier=USER,
    )
    accel_range_g: float = param(
        16.0, "the sensor's range: samples within 1 % of it mark the stance CLIPPED", 1.0, 200.0, unit="g", tier=USER
    )
    use_orientation: bool = param(
        False,
        "take the vertical from the Imu orientation (where its covariance is reported) instead of the signal",
        tier=USER,
    )
    vertical_axis: str = param(
        "auto",
        "auto: the vertical is gravity as estimated from the signal; or the sensor axis "
        "along the trunk, used as recorded (no tilt correction)",
        choices=AP_AXES,
        tier=USER,
    )
    ap_axis: str = param(
        "auto",
        "auto: forward is the horizontal direction of propulsion minus braking; or the sensor "
        "axis that points forward, used as recorded",
        choices=AP_AXES,
        tier=USER,
    )
    sensor_site: str = param(
        "auto",
        "where the IMU is worn: pelvis (sacrum, lower back), upper_back, or auto (the feet "
        "labelled only where both sites' rules agree)",
        choices=SITES,
        tier=USER,
    )
    # ---- detection
    warmup_s: float = param(
        1.0, "samples used to learn units, rate, gravity and levels, then processed", 0.2, 10.0, unit="s"
    )
    gravity_tau_s: float = param(4.0, "time constant of the running gravity estimate", 0.5, 60.0, unit="s")
    detect_cutoff_hz: float = param(15.0, "causal low-pass of the vertical signal for detection", 2.0, 100.0, unit="Hz")
    event_cutoff_hz: float = param(
        20.0, "zero-phase low-pass of the window that times the events", 2.0, 100.0, unit="Hz"
    )
    on_fraction: float = param(0.35, "hysteresis ON level, fraction of the flight-to-peak range", 0.01, 0.99)
    off_fraction: float = param(0.25, "hysteresis OFF level, fraction of the range (below on_fraction)", 0.01, 0.99)
    min_contact_s: float = param(0.08, "shortest plausible contact", 0.02, 1.0, unit="s")
    max_contact_s: float = param(0.45, "longest plausible contact", 0.05, 2.0, unit="s")
    min_step_s: float = param(
        0.2, "shortest step (touch-down to touch-down), also the refractory time", 0.05, 2.0, unit="s"
    )
    max_step_s: float = param(1.0, "longest step that still gives a step time", 0.1, 5.0, unit="s")
    min_range_g: float = param(
        0.8, "smallest flight-to-peak range of the vertical signal that counts as running", 0.05, 10.0, unit="g"
    )
    level_block_s: float = param(
        0.5,
        "block over which the flight minimum and stance maximum are taken (it must hold a whole step)",
        0.1,
        5.0,
        unit="s",
    )
    reorder_window_s: float = param(
        0.004, "samples this late are still put in order; every sample waits this long", 0.0, 0.5, unit="s"
    )
    gap_factor: float = param(
        5.0, "a gap longer than this many sample periods (and 20 ms) aborts the open stance", 1.5, 100.0
    )
    time_jump_reset_s: float = param(
        0.5, "a stamp this much older than the newest resets the detector", 0.01, 60.0, unit="s"
    )
    buffer_s: float = param(
        3.0, "samples kept in memory: memory is bounded by time, not by the session", 1.0, 60.0, unit="s"
    )
    running_timeout_s: float = param(
        2.0, "the running flag drops after this long without a valid stance", 0.1, 600.0, unit="s"
    )
    # ---- the events
    event_method: str = param(
        "free_fall_edges",
        "free_fall_edges: the loading edges' tangents to free fall; ap_extrema: the AP extrema; "
        "vertical_levels: crossings of the vertical near its flight level",
        choices=EVENT_METHODS,
    )
    td_edge_fraction: float = param(
        0.3,
        "free_fall_edges: the loading edge is the first rise through this fraction of the stance's peak",
        0.05,
        0.95,
    )
    to_edge_fraction: float = param(
        0.4,
        "free_fall_edges: the unloading edge is the last fall through this fraction of the stance's peak",
        0.05,
        0.95,
    )
    toeoff_cue: str = param(
        "auto",
        "free_fall_edges toe-off: auto (per stream, the cue whose contact times vary least; the unloading edge at "
        "the upper back), edge, ap_minimum, or free_fall_level (the pelvis' centre falling through level_toeoff_g)",
        choices=TOEOFF_CUES,
    )
    level_toeoff_g: float = param(
        0.3,
        "free_fall_edges at the pelvis' centre: a toe-off cue where its vertical specific "
        "force falls through this level after the stance's peak; 0: none",
        0.0,
        1.0,
        unit="g",
    )
    rhythm_steps: int = param(
        4,
        "the toe-off lags' rhythm is the median of this many step times, the stance's own and those before it",
        1,
        RHYTHM_STEPS_MAX,
    )
    pelvis_lever_arm_m: float = param(
        0.08,
        "free_fall_edges at the pelvis, with a gyro: time the events at the point this far forward of the sensor, "
        "the pelvis' centre (half the PSIS-ASIS distance); 0: at the sensor",
        0.0,
        0.3,
        unit="m",
    )
    td_level_fraction: float = param(0.05, "vertical_levels: the touch-down level, fraction of the range", 0.01, 0.99)
    to_level_fraction: float = param(0.08, "vertical_levels: the toe-off level, fraction of the range", 0.01, 0.99)
    pad_s: float = param(
        0.04, "samples kept before the touch-down in the stance window (the models' filter)", 0.005, 0.5, unit="s"
    )
    td_search_s: float = param(0.05, "how far before the rising anchor a touch-down may lie", 0.005, 0.3, unit="s")
    td_search_after_s: float = param(0.01, "how far after it", 0.0, 0.1, unit="s")
    to_search_s: float = param(
        0.04,
        "how far after the falling anchor a toe-off may lie; a stance is declared this (and "
        "0.05 / event_cutoff_hz) after it",
        0.005,
        0.3,
        unit="s",
    )
    # ---- the lags behind the force: population values that calibrate_athlete replaces
    td_offset_s: float = param(
        -0.012,
        "added to the free_fall_edges touch-down: the pelvis' lag behind the force's 20 N "
        "contact (population: Hamner 2013, 7 runners)",
        -0.15,
        0.15,
        unit="s",
        tier=CALIBRATION,
    )
    upper_back_td_shift_s: float = param(
        -0.006,
        "added to td_offset_s when sensor_site is upper_back: the force reaches the upper trunk later (population)",
        -0.15,
        0.15,
        unit="s",
        tier=CALIBRATION,
    )
    to_offset_s: float = param(
        0.0,
        "added to the free_fall_edges toe-off: 0 for the population, the athlete's from calibrate_athlete",
        -0.15,
        0.15,
        unit="s",
        tier=CALIBRATION,
    )
    to_offset_step_gain: float = param(
        0.0,
        "added to the toe-off per second of the stream's rhythm away from 0.35 s: 0 for "
        "the population, the athlete's from calibrate_athlete",
        -1.0,
        1.0,
        unit="s/s",
        tier=CALIBRATION,
    )
    edge_toeoff_lag_s: float = param(
        0.031,
        "free_fall_edges: the unloading edge's foot lies this much before the force's "
        "toe-off at a 0.35 s step (population)",
        -0.15,
        0.15,
        unit="s",
        tier=CALIBRATION,
    )
    edge_toeoff_lag_step_gain: float = param(
        0.30,
        "the unloading edge's lag grows this much per second of step time "
        "(population; the rhythm clamped to 0.25-0.45 s)",
        -1.0,
        1.0,
        unit="s/s",
        tier=CALIBRATION,
    )
    level_toeoff_lag_s: float = param(
        0.033,
        "the free-fall level crossing lies this much before the force's toe-off at a 0.35 s step (population)",
        -0.15,
        0.15,
        unit="s",
        tier=CALIBRATION,
    )
    level_toeoff_lag_step_gain: float = param(
        0.51,
        "the level crossing's lag grows this much per second of step time (population)",
        -1.0,
        1.0,
        unit="s/s",
        tier=CALIBRATION,
    )
    pelvis_centre_td_shift_s: float = param(
        -0.003,
        "added to td_offset_s when the events are timed at the pelvis' centre (population)",
        -0.15,
        0.15,
        unit="s",
        tier=CALIBRATION,
    )
    pelvis_centre_edge_lag_shift_s: float = param(
        -0.004, "added to edge_toeoff_lag_s at the pelvis' centre (population)", -0.15, 0.15, unit="s", tier=CALIBRATION
    )
    pelvis_centre_edge_gain_shift: float = param(
        0.24,
        "added to edge_toeoff_lag_step_gain at the pelvis' centre (population)",
        -1.0,
        1.0,
        unit="s/s",
        tier=CALIBRATION,
    )

    def __post_init__(self) -> None:
        check_fields(self)
        for lo, hi in (
            ("off_fraction", "on_fraction"),
            ("min_contact_s", "max_contact_s"),
            ("min_step_s", "max_step_s"),
        ):
            if getattr(self, lo) >= getattr(self, hi):
                raise SettingsError(f"{lo}={getattr(self, lo)} must be < {hi}={getattr(self, hi)}")
        if self.buffer_s < self.max_contact_s + self.pad_s + self.td_search_s + 0.5:
            raise SettingsError(f"buffer_s={self.buffer_s} is too short to hold the longest stance window")


#: every parameter of the detector, in declaration order
DETECTOR_PARAMS = specs_of(DetectorSettings)


__all__ = ["ACCEL_UNITS", "AP_AXES", "DETECTOR_PARAMS", "EVENT_METHODS", "TOEOFF_CUES", "DetectorSettings"]
