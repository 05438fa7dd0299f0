"""A stance's touch-down and toe-off from its window of samples: stateless event timing.

:class:`~running_load.segmentation.detector.StanceDetector` keeps the stream's state (the window,
the levels, the rhythm, the cues' recent contact times) and hands one stance's window to
:func:`time_events`; everything here is a function of its arguments.

The methods (``DetectorSettings.event_method``):

* ``free_fall_edges`` (default): in flight any trunk point reads zero specific force, so each
  loading edge's tangent at its steepest point is extrapolated to that free-fall zero, which a
  zero-phase low-pass does not move. The trunk lags the force, by population offsets that
  ``calibrate_athlete`` replaces with the athlete's; the toe-off lag grows with the rhythm. The
  toe-off may come from one of three cues (:func:`pick_toeoff`).
* ``ap_extrema``: the anterior-posterior (AP) maximum before the braking dip and its minimum at
  the end of propulsion (Auvinet et al. 2002; Lee et al. 2010).
* ``vertical_levels``: crossings of the vertical signal near its flight baseline; also the
  fallback where another method finds no event.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
import running_load.segmentation.kernels as kn
from running_load.segmentation.settings import EDGE_LAG_REF_STEP_S, EDGE_LAG_STEP_RANGE_S, DetectorSettings
from running_load.signal.filters import FloatArray, sosfiltfilt_fast
from running_load.signal.stance import shared_impulse_period

#: a trunk turns at a few rad/s in running (pelvis and upper trunk peaks 3-6 rad/s, Hamner et al.'s markers);
#: a gyro reading above this (1150 deg/s) is not a trunk's: deg/s sent as rad/s, or a sensor shaking loose
MAX_TRUNK_RATE_RADPS = 20.0
#: a cue other than the unloading edge needs this many recent contact times before it can replace it
MIN_CUE_HISTORY = 4
#: the stances over which the toe-off cues' contact times are compared
CUE_WINDOW = 10


@dataclass(frozen=True)
class StanceWindow:
    """One stance's samples and what the detector knows of the stream when it completes.

    Attributes:
        t: sample stamps (s), oldest first.
        acc: the specific force (n, 3), sensor frame, m/s^2.
        fv: its vertical part (m/s^2).
        fv_f: ``fv`` through the events' zero-phase low-pass.
        gyro: the angular velocity (n, 3), rad/s (NaN without a gyro).
        horizontal: ``acc`` less its vertical part.
        up: the vertical, unit, sensor frame.
        forward: the forward axis, unit, sensor frame: the declared ``ap_axis``, else the one the
            stances showed (None while unknown).
        sos: the events' zero-phase low-pass.
        rise_t / fall_t: the contact's crossings of the OFF level on ``fv_f`` (s).
        base / peak: the stream's flight baseline and stance peak (m/s^2).
    """

    t: FloatArray
    acc: FloatArray
    fv: FloatArray
    fv_f: FloatArray
    gyro: FloatArray
    horizontal: FloatArray
    up: FloatArray
    forward: FloatArray | None
    sos: FloatArray
    rise_t: float
    fall_t: float
    base: float
    peak: float


@dataclass(frozen=True)
class StanceEvents:
    """What :func:`time_events` found.

    Attributes:
        touchdown_s / toeoff_s: the events (NaN where no cue was found).
        cue: what timed the toe-off (``edge``, ``ap_minimum``, ``free_fall_level``; ``level`` where
            ``free_fall_edges`` fell back to the vertical levels; empty for the other methods).
        rhythm_s: the rhythm that scaled the toe-off lags (NaN: not known yet, or another method).
        f_vertical: the vertical signal the stance carries to the models (the sensor's, or the
            pelvis' centre's).
        cue_times: the contact times by edge, AP minimum and free-fall level, for the detector's
            history of the cues (None: the cues were not compared at this stance).
        gyro_implausible: the gyro read faster than a trunk turns: the events were timed at the sensor.
    """

    touchdown_s: float
    toeoff_s: float
    cue: str
    rhythm_s: float
    f_vertical: FloatArray
    cue_times: tuple[float, float, float] | None = None
    gyro_implausible: bool = False


def axis_unit(name: str) -> tuple[float, float, float]:
    """The unit vector of a sensor axis named ``x``, ``-x``, ``y``, ... (the settings' ``AP_AXES``)."""
    unit = [0.0, 0.0, 0.0]
    unit["xyz".index(name[-1])] = -1.0 if name.startswith("-") else 1.0
    return (unit[0], unit[1], unit[2])


def up_from_quaternion(q: tuple[float, float, float, float]) -> FloatArray:
    """World +z expressed in the sensor frame, for a sensor-to-world quaternion (x, y, z, w)."""
    x, y, z, w = q
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    # third row of R(q): R^T e_z
    return np.array([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)])


def rhythm_s(steps_before: Sequence[float], own_step_s: float, n_steps: int) -> float:
    """The stream's rhythm (s), which scales the toe-off lags; NaN before the first known step.

    The median of the last ``n_steps`` step times, the stance's own (``own_step_s``, NaN when
    unknown) and the known ones before it (``steps_before``, NaN or 0 for a rejected or an unknown
    one): robust to a missed or a rejected contact. Clamped to the range of step times the lags
    were fitted over (``EDGE_LAG_STEP_RANGE_S``).
    """
    recent = list(steps_before)[-(n_steps - 1) :] if n_steps > 1 else []
    steps = [v for v in recent if math.isfinite(v) and v > 0]
    if math.isfinite(own_step_s):
        steps.append(own_step_s)
    if not steps:
        return math.nan
    lo, hi = EDGE_LAG_STEP_RANGE_S
    return min(max(statistics.median(steps), lo), hi)


def impulse_period(
    recent: tuple[tuple[float, bool, float], ...],
    last_td: float,
    td: float,
    to: float,
    step_time: float | None,
    impulse: float,
) -> tuple[float | None, tuple[tuple[float, bool, float], ...]]:
    """The period whose body-weight impulse a stance carries (``Stance.impulse_period_s``), and the new history.

    Half the stride that ends at this touch-down: over a stride of steady running the two stances
    carry body weight times the stride. The step ending here alone holds the previous stance's
    contact and the flight after it, so it would give each foot the other foot's step. The
    stride's impulse is split between its two stances as the trunk's own impulses split it
    (:func:`~running_load.signal.stance.shared_impulse_period`); half the stride alone would draw
    every runner symmetric.

    Args:
        recent: touch-down, whether a step time reached it, and the trunk's impulse, of the last
            two emitted stances (the history this returns).
        last_td: the previous stance's touch-down (s).
        td / to: this stance's events (s).
        step_time: its step time (s), None when unknown.
        impulse: the trunk's impulse over its contact.

    Returns:
        The period (None without a step time, or when not longer than the contact; with one
        previous stance only: that step) and the history to keep.
    """
    consecutive = step_time is not None and bool(recent) and recent[-1][0] == last_td
    history = (*recent[-1:], (td, consecutive, impulse)) if consecutive else ((td, False, impulse),)
    if not consecutive:
        return None, history
    td1, had_step, prev_impulse = recent[-1]
    period = 0.5 * (td - recent[0][0]) if had_step and len(recent) == 2 else td - td1
    period = shared_impulse_period(period, impulse, prev_impulse)
    return (period if period > to - td else None), history


def ap_signal(w: StanceWindow, ap_axis: str) -> FloatArray | None:
    """Specific force along the AP axis: a declared sensor axis, or the horizontal forward axis (None while unknown)."""
    if ap_axis != "auto":
        return (-1.0 if ap_axis.startswith("-") else 1.0) * w.acc[:, "xyz".index(ap_axis[-1])]
    if w.forward is None:
        return None  # no horizontal signal (vertical-only sensor or not moving)
    return w.horizontal @ w.forward


def pelvis_centre_vertical(w: StanceWindow, settings: DetectorSettings) -> tuple[FloatArray | None, bool]:
    """The vertical specific force of the pelvis' centre, ``pelvis_lever_arm_m`` forward of the sensor.

    The centre is nearer the body's centre of mass than a sacral sensor: it times the events and
    is what the stance carries to the models. A rigid body's point P = S + r reads
    ``f_P = f_S + alpha x r + omega x (omega x r)``, r fixed in the sensor frame, alpha the
    derivative of the gyro's reading, differentiated after the events' zero-phase low-pass (a
    derivative amplifies a real gyro's noise with frequency).

    Returns:
        The signal, or None where it does not apply (another site, no gyro or one that reads
        exactly zero, the forward axis not yet known), and whether the gyro read faster than a
        trunk turns (:data:`MAX_TRUNK_RATE_RADPS`: deg/s sent as rad/s, or a loose sensor; the
        stance is then timed at the sensor).
    """
    lever = settings.pelvis_lever_arm_m
    gyro, t = w.gyro, w.t
    if lever <= 0 or settings.sensor_site == "upper_back" or not np.all(np.isfinite(gyro)) or len(t) < 3:
        return None, False
    if not np.any(gyro):
        return None, False  # exact zeros over a stance: a driver that fills the field, not a gyro (it has noise)
    if float(np.max(np.abs(gyro))) > MAX_TRUNK_RATE_RADPS:
        return None, True
    if w.forward is None:
        return None, False
    r = lever * w.forward
    smooth = np.column_stack([sosfiltfilt_fast(w.sos, gyro[:, k]) for k in range(3)]) if len(t) > 15 else gyro
    alpha = np.gradient(smooth, t, axis=0)
    extra = np.cross(alpha, r) + np.cross(gyro, np.cross(gyro, r))
    return w.fv + extra @ w.up, False


def pick_toeoff(
    history: Sequence[tuple[float, float, float]],
    cue_times: tuple[float, float, float],
    toeoff_cue: str,
    to_edge: float,
    to_ap: float,
    to_level: float,
) -> tuple[float, str]:
    """The toe-off of this stream's steadiest cue, and the cue's name.

    Per stream, not per file: the cue whose contact times varied least over the recent stances
    (``history`` with this stance's ``cue_times`` appended: edge, AP minimum, free-fall level)
    is used; a cue other than the edge needs a value at this stance and at
    :data:`MIN_CUE_HISTORY` of those. On a real sacral accelerometer the AP minimum is the sharper
    cue (the vertical carries a late-stance bump there); on marker-derived and upper-back signals
    the unloading edge is (a rotating trunk's AP swings blur its minimum). ``to_level`` (NaN where
    it does not apply) is the pelvis' centre's fall through ``level_toeoff_g``, which a shoulder
    of the unloading edge does not move.
    """
    if toeoff_cue == "ap_minimum":
        return (to_ap, "ap_minimum") if math.isfinite(to_ap) else (to_edge, "edge")
    seen_all = [*history, cue_times][-CUE_WINDOW:]
    # the first choice: the free-fall level where it applies, else the edge; another cue replaces
    # it once its contact times vary less
    if len(seen_all) < MIN_CUE_HISTORY:
        return (to_level, "free_fall_level") if math.isfinite(to_level) else (to_edge, "edge")
    best, pick, name = math.inf, to_edge, "edge"
    # in order of preference: a later cue replaces an earlier one only with a smaller spread (the
    # edge always has its values: it is finite wherever a stance gets here)
    for value, label, k in ((to_level, "free_fall_level", 2), (to_edge, "edge", 0), (to_ap, "ap_minimum", 1)):
        seen = [c[k] for c in seen_all if math.isfinite(c[k])]
        if math.isfinite(value) and len(seen) >= MIN_CUE_HISTORY:
            spread = float(np.std(np.array(seen)))
            if spread < best:
                best, pick, name = spread, value, label
    return pick, name


def _free_fall_edge_events(
    w: StanceWindow,
    st: DetectorSettings,
    last_td: float,
    steps_before: Sequence[float],
    cue_history: Sequence[tuple[float, float, float]],
) -> StanceEvents:
    """``free_fall_edges``: the loading edges' tangents to free fall, the lags, the toe-off cue."""
    centre, implausible = pelvis_centre_vertical(w, st)
    t = w.t
    fv_e, fv_stance = w.fv_f, w.fv
    if centre is not None:
        fv_stance = centre
        fv_e = sosfiltfilt_fast(w.sos, centre) if len(centre) > 15 else centre
    to_fraction = st.td_edge_fraction if st.to_edge_fraction is None else st.to_edge_fraction
    td, to = kn.free_fall_edges(
        t, fv_e, w.rise_t, w.fall_t, st.td_search_s, st.to_search_s, st.td_edge_fraction, to_fraction
    )
    td_shift = st.td_offset_s + (st.upper_back_td_shift_s if st.sensor_site == "upper_back" else 0.0)
    if centre is not None:
        td_shift += st.pelvis_centre_td_shift_s
    # this stance's own step (the last touch-down to this one): with it the lags follow a change of pace
    own = td + td_shift - last_td if math.isfinite(td) and math.isfinite(last_td) else math.nan
    rhythm = rhythm_s(steps_before, own if st.min_step_s <= own <= st.max_step_s else math.nan, st.rhythm_steps)
    # the lags' rhythm term: none before the first known step (the reference step's lags)
    d_rhythm = rhythm - EDGE_LAG_REF_STEP_S if math.isfinite(rhythm) else 0.0
    to += st.edge_toeoff_lag_s + st.edge_toeoff_lag_step_gain * d_rhythm
    cue = "edge"
    to_level = math.nan
    cue_times = None
    if centre is not None:  # the pelvis' centre's edge lags the force by its own amount
        to += st.pelvis_centre_edge_lag_shift_s + st.pelvis_centre_edge_gain_shift * d_rhythm
        if st.level_toeoff_g > 0 and st.toeoff_cue in ("auto", "free_fall_level"):
            # the centre's fall towards free fall: a cue that a shoulder of the unloading edge does not move
            to_level = kn.free_fall_level(t, fv_e, w.rise_t, w.fall_t, st.to_search_s, st.level_toeoff_g * G)
            to_level += st.level_toeoff_lag_s + st.level_toeoff_lag_step_gain * d_rhythm
    # at the upper back the unloading edge is the cue (the upper trunk's rotation blurs its AP minimum)
    edge_only = st.toeoff_cue == "edge" or (st.toeoff_cue == "auto" and st.sensor_site == "upper_back")
    if st.toeoff_cue == "free_fall_level":
        if math.isfinite(to_level) and math.isfinite(to):
            to, cue = to_level, "free_fall_level"
    elif math.isfinite(td) and math.isfinite(to) and not edge_only:
        ap = ap_signal(w, st.ap_axis)
        if ap is not None or math.isfinite(to_level):
            ap_f = None if ap is None else sosfiltfilt_fast(w.sos, ap) if len(ap) > 15 else ap
            lo, hi = w.fall_t - 0.02, w.fall_t + st.to_search_s
            to_ap = math.nan if ap_f is None else kn.extremum(t, ap_f, lo, hi, False, False)
            cue_times = (to - td, to_ap - td, to_level - td)
            to, cue = pick_toeoff(cue_history, cue_times, st.toeoff_cue, to, to_ap, to_level)
    td += td_shift
    # the athlete's toe-off offset, and its change with the rhythm (calibrate_athlete; 0 for the population)
    to += st.to_offset_s + st.to_offset_step_gain * d_rhythm
    return StanceEvents(td, to, cue, rhythm, fv_stance, cue_times, implausible)


def time_events(
    w: StanceWindow,
    settings: DetectorSettings,
    last_td: float,
    steps_before: Sequence[float],
    cue_history: Sequence[tuple[float, float, float]],
) -> StanceEvents:
    """Touch-down and toe-off of one stance by ``settings.event_method``; the vertical levels where it finds none.

    Args:
        w: the stance's window.
        settings: the detector's settings.
        last_td: the previous stance's touch-down (s, NaN: none known).
        steps_before: the recent step times, oldest first (NaN: a rejected contact; 0: unknown).
        cue_history: the recent stances' contact times by cue (:attr:`StanceEvents.cue_times`).
    """
    st = settings
    t = w.t
    td, to = math.nan, math.nan
    out = StanceEvents(td, to, "", math.nan, w.fv)
    if st.event_method == "free_fall_edges":
        out = _free_fall_edge_events(w, st, last_td, steps_before, cue_history)
        td, to = out.touchdown_s, out.toeoff_s
    elif st.event_method == "ap_extrema":
        ap = ap_signal(w, st.ap_axis)
        if ap is not None:
            ap_f = sosfiltfilt_fast(w.sos, ap) if len(ap) > 15 else ap
            # a touch-down cue at the window's edge is no cue (fall back to the vertical);
            # a toe-off cue there is kept: its error is bounded by the window
            td = kn.extremum(t, ap_f, w.rise_t - st.td_search_s, w.rise_t + st.td_search_after_s, True, False)
            to = kn.extremum(t, ap_f, w.fall_t - 0.02, w.fall_t + st.to_search_s, False, True)
    if math.isfinite(td) and math.isfinite(to):
        return StanceEvents(td, to, out.cue, out.rhythm_s, out.f_vertical, out.cue_times, out.gyro_implausible)
    rng = w.peak - w.base
    td = kn.last_crossing_before(
        t,
        w.fv_f,
        w.base + st.td_level_fraction * rng,
        w.rise_t,
        w.rise_t - st.td_search_s,
        True,
        w.rise_t - st.td_search_s,
    )
    to = kn.first_crossing_after(t, w.fv_f, w.base + st.to_level_fraction * rng, w.fall_t, w.fall_t + st.to_search_s)
    cue = "level" if out.cue else ""  # the vertical levels timed it where free_fall_edges found no edge
    return StanceEvents(td, to, cue, out.rhythm_s, out.f_vertical, out.cue_times, out.gyro_implausible)


__all__ = [
    "CUE_WINDOW",
    "MAX_TRUNK_RATE_RADPS",
    "StanceEvents",
    "StanceWindow",
    "ap_signal",
    "axis_unit",
    "impulse_period",
    "pelvis_centre_vertical",
    "pick_toeoff",
    "rhythm_s",
    "time_events",
    "up_from_quaternion",
]
