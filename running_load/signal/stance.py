"""The stance: what segmentation hands to the load models, live and offline alike."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from running_load.errors import (
    ConstantSignalError,
    NonFiniteInputError,
    SaturatedSignalError,
    SettingsError,
    StanceTooShortError,
    TooFewSamplesError,
)
from running_load import compiled
from running_load.signal.filters import FloatArray, lowpass_sos, sosfiltfilt_fast


class StanceFlag(enum.IntFlag):
    """Quality flags of a stance (bitmask, published as an integer)."""

    NONE = 0
    #: a sample of the stance reached the sensor's configured range (``accel_range_g``)
    CLIPPED = 1
    #: a gap in the samples fell inside the stance window
    GAP = 2
    #: the sample rate inside the window deviated from the nominal rate
    IRREGULAR_RATE = 4
    #: no step time was known (first step): the impulse balance could not be applied
    NO_STEP_TIME = 8
    #: the force fit did not converge or fell back to a baseline
    FIT_FAILED = 16
    #: the maximum in 0-25 % of stance lies on the window's edge: no impact transient
    NO_IMPACT_TRANSIENT = 32
    #: a feature lies outside what running produces (``pipeline.PLAUSIBLE``): kept out of summaries
    IMPLAUSIBLE = 64


@dataclass(frozen=True)
class Stance:
    """One foot contact, with the trunk's vertical specific force around it.

    The sample window may extend before ``touchdown_s`` and after ``toeoff_s`` (padding that
    lets a zero-phase filter settle); the models evaluate the force only within the contact.

    Attributes:
        t_s: sample stamps (s, sensor time), strictly increasing, shape (N,).
        f_vertical_mps2: gravity-aligned upward specific force at ``t_s`` (m/s^2; ``+g`` at rest): the
            sensor's, or the pelvis centre's when the detector transfers a pelvis-worn sensor's
            reading there (``pelvis_lever_arm_m``).
        touchdown_s: touch-down stamp (s, sensor time).
        toeoff_s: toe-off stamp (s, sensor time).
        step_time_s: touch-down to touch-down (s): the step ending at this touch-down, or None
            when unknown.
        flags: quality flags.
        extra: the detector's context (foot, declaration stamp, oscillation, ...).
        impulse_period_s: the period whose body-weight impulse this stance carries (s), or None
            (see :attr:`balance_period_s`): the detector's half stride.
    """

    t_s: FloatArray
    f_vertical_mps2: FloatArray
    touchdown_s: float
    toeoff_s: float
    step_time_s: float | None = None
    flags: StanceFlag = StanceFlag.NONE
    extra: dict[str, float] = field(default_factory=dict)
    impulse_period_s: float | None = None

    @property
    def contact_time_s(self) -> float:
        """Touch-down to toe-off (s)."""
        return self.toeoff_s - self.touchdown_s

    @property
    def balance_period_s(self) -> float | None:
        """The period the models' impulse balance uses (s): :attr:`impulse_period_s`, else :attr:`step_time_s`.

        Over a stance of steady running the vertical impulse is body weight times the time from
        the middle of the flight before it to the middle of the flight after it. Touch-down to
        touch-down holds the previous stance's contact instead, so a runner whose feet differ
        gets each foot's impulse from the other foot's step; the detector gives half the last
        stride (:class:`running_load.segmentation.StanceDetector`), shared between the stride's
        two stances as the trunk's own impulses share it
        (:func:`running_load.segmentation.events.impulse_period`).
        """
        return self.impulse_period_s if self.impulse_period_s is not None else self.step_time_s


#: ``extra["sensor_site_code"]`` of a stance: the detector's ``sensor_site``, by index (0: not declared)
STANCE_SITES = ("auto", "pelvis", "upper_back")
#: ``extra["toeoff_cue_code"]``: what timed the toe-off, by index (0: not told; ``level``: the vertical levels)
STANCE_CUES = ("", "edge", "ap_minimum", "free_fall_level", "level")


def stance_code(names: tuple[str, ...], value: str) -> float:
    """``value``'s index in ``names`` as a float (for a stance's ``extra``), 0 where it is not one of them."""
    return float(names.index(value)) if value in names else 0.0


def stance_name(names: tuple[str, ...], code: float) -> str:
    """The name of a code that :func:`stance_code` gave (``names[0]`` where it is none)."""
    return names[int(code)] if math.isfinite(code) and 0 <= int(code) < len(names) else names[0]


#: the largest share of a stride's impulse one stance is given over the other (a ratio): above the
#: force's largest asymmetry in the Hamner data (subject10 at 5 m/s); beyond it a stance's events are
#: suspect
MAX_IMPULSE_SPLIT = 1.15


def trunk_impulse(t_s: FloatArray, f_vertical_mps2: FloatArray, touchdown_s: float, toeoff_s: float) -> float:
    """The vertical specific force's integral from touch-down to toe-off (m/s: the impulse per kg), NaN if too short.

    ``t_s`` in time order.
    """
    i0, i1 = np.searchsorted(t_s, touchdown_s), np.searchsorted(t_s, toeoff_s, side="right")
    return float(np.trapezoid(f_vertical_mps2[i0:i1], t_s[i0:i1])) if i1 - i0 >= 2 else math.nan


def shared_impulse_period(period_s: float, impulse: float, previous_impulse: float) -> float:
    """``period_s`` (half a stride) scaled by this stance's share of its own and the previous stance's impulse.

    Over a stride the two stances carry body weight times the stride; how it splits between them is
    ``2 J / (J + J_prev)`` of the trunk's impulses (bounded by :data:`MAX_IMPULSE_SPLIT`). Without
    two positive impulses, ``period_s`` unchanged.
    """
    if not (impulse > 0 and previous_impulse > 0):
        return period_s
    split = 2.0 * impulse / (impulse + previous_impulse)
    return period_s * min(max(split, 1.0 / MAX_IMPULSE_SPLIT), MAX_IMPULSE_SPLIT)


@dataclass(frozen=True)
class PreparedStance:
    """A stance resampled on a uniform grid anchored at touch-down and low-pass filtered.

    Attributes:
        t_s: times from touch-down (s): ``0, dt, 2 dt, ...`` then exactly the contact time.
        f_vertical_mps2: filtered upward specific force at ``t_s`` (m/s^2).
        dt_s: grid step (s).
        contact_time_s: touch-down to toe-off (s).
    """

    t_s: FloatArray
    f_vertical_mps2: FloatArray
    dt_s: float
    contact_time_s: float


def check_stance_samples(stance: Stance, min_contact_s: float, min_samples: int) -> None:
    """Raise a specific :class:`~running_load.errors.StanceInputError` for unusable stances."""
    t = np.asarray(stance.t_s, dtype=float)
    f = np.asarray(stance.f_vertical_mps2, dtype=float)
    if t.ndim != 1 or t.shape != f.shape:
        raise TooFewSamplesError(
            f"stance needs 1-D t_s and f_vertical_mps2 of equal length, got shapes {t.shape} and {f.shape}"
        )
    if not (np.isfinite(stance.touchdown_s) and np.isfinite(stance.toeoff_s)):
        raise NonFiniteInputError(
            f"stance touch-down {stance.touchdown_s!r} or toe-off {stance.toeoff_s!r} is not finite"
        )
    if (
        compiled.ENABLED
        and stance.contact_time_s >= min_contact_s
        and _samples_usable(
            np.ascontiguousarray(t),
            np.ascontiguousarray(f),
            float(stance.touchdown_s),
            float(stance.toeoff_s),
            int(min_samples),
        )
    ):
        return  # the checks below would pass; they run (and name the fault) otherwise
    bad = ~np.isfinite(f) | ~np.isfinite(t)
    if np.any(bad):
        first = int(np.flatnonzero(bad)[0])
        raise NonFiniteInputError(
            f"stance holds {int(bad.sum())} non-finite samples (first at index {first}: t={t[first]!r}, f={f[first]!r})"
        )
    if stance.contact_time_s < min_contact_s:
        raise StanceTooShortError(
            f"contact time {stance.contact_time_s * 1e3:.1f} ms is shorter than the model's minimum "
            f"{min_contact_s * 1e3:.1f} ms"
        )
    inside = (t >= stance.touchdown_s) & (t <= stance.toeoff_s)
    n_inside = int(inside.sum())
    if n_inside < min_samples:
        raise TooFewSamplesError(
            f"stance has {n_inside} samples between touch-down and toe-off; at least {min_samples} needed"
        )
    if np.any(np.diff(t) <= 0):
        k = int(np.flatnonzero(np.diff(t) <= 0)[0])
        raise TooFewSamplesError(f"stance stamps are not strictly increasing at index {k + 1}: {t[k]} -> {t[k + 1]}")
    if np.ptp(f[inside]) < 1e-6:
        raise ConstantSignalError(
            f"trunk signal is constant ({f[inside][0]:.6g} m/s^2) over the stance: sensor stuck or disconnected"
        )


@compiled.njit
def _samples_usable(t: FloatArray, f: FloatArray, touchdown_s: float, toeoff_s: float, min_samples: int) -> bool:
    """Whether :func:`check_stance_samples`' checks on the samples all pass, in one pass each.

    Why compiled: the plain checks are ten numpy calls, whose per-call overhead dominates on a
    stance's samples; these are the same tests (finite, enough samples inside, increasing stamps, a
    signal that moves), their messages left to the plain code.
    """
    n = t.shape[0]
    n_inside = 0
    lo = np.inf
    hi = -np.inf
    for i in range(n):
        if not (math.isfinite(t[i]) and math.isfinite(f[i])):
            return False
        if i > 0 and not t[i] - t[i - 1] > 0:
            return False
        if t[i] >= touchdown_s and t[i] <= toeoff_s:
            n_inside += 1
            lo = min(lo, f[i])
            hi = max(hi, f[i])
    return n_inside >= min_samples and not hi - lo < 1e-6


def check_saturation(stance: Stance, max_fraction: float) -> None:
    """Raise :class:`~running_load.errors.SaturatedSignalError` for a stance at the sensor range.

    That is, when more than ``max_fraction`` of the stance's samples sit at the sensor range (the
    detector's ``extra["saturated_fraction"]``).
    """
    sat = stance.extra.get("saturated_fraction", 0.0)
    if sat > max_fraction:
        raise SaturatedSignalError(
            f"{sat * 100:.0f} % of the stance's samples sit at the sensor range; at most "
            f"{max_fraction * 100:.0f} % can be used"
        )


def prepare_stance(stance: Stance, cutoff_hz: float, grid_rate_hz: float, filter_order: int = 4) -> PreparedStance:
    """Resample a stance's window on a uniform grid anchored at touch-down, then low-pass it.

    The grid is anchored at the (interpolated) touch-down so that model bases computed once per
    grid step serve every step (see :mod:`running_load.model.fitting`). The filter is a zero-phase
    Butterworth (``scipy.signal.sosfiltfilt``, :func:`running_load.signal.filters.sosfiltfilt`) over
    the whole window, padding included; a cut-off at or above the grid's Nyquist frequency disables
    it.

    Args:
        stance: the stance (validated by the caller).
        cutoff_hz: low-pass cut-off (Hz).
        grid_rate_hz: rate of the uniform grid (Hz).
        filter_order: Butterworth order (the zero-phase filter doubles it).

    Returns:
        The prepared stance; its last sample lies exactly at toe-off.
    """
    if not (np.isfinite(grid_rate_hz) and grid_rate_hz > 0):
        raise SettingsError(f"grid_rate_hz must be finite and > 0, got {grid_rate_hz!r}")
    t = np.asarray(stance.t_s, dtype=float)
    f = np.asarray(stance.f_vertical_mps2, dtype=float)
    dt = 1.0 / grid_rate_hz
    td = stance.touchdown_s
    k0 = int(np.ceil((t[0] - td) / dt - 1e-9))
    k1 = int(np.floor((t[-1] - td) / dt + 1e-9))
    grid = td + dt * np.arange(k0, k1 + 1)
    fg = np.interp(grid, t, f)
    nyq = 0.5 * grid_rate_hz
    if cutoff_hz < nyq and len(grid) > 3 * (2 * filter_order + 1):
        # the design's checks done once (signal.sosfiltfilt_fast): the same numbers
        fg = sosfiltfilt_fast(lowpass_sos(int(filter_order), float(cutoff_hz), float(grid_rate_hz)), fg)
    rel = grid - td
    tc = stance.contact_time_s
    # the grid points from touch-down to just before toe-off (rel >= -1e-12 and < tc - 1e-9: one run
    # of an increasing grid), then toe-off itself: two searches, cheaper than masks and appends
    i0, i1 = np.searchsorted(rel, (-1e-12, tc - 1e-9))
    t_fit = np.empty(i1 - i0 + 1)
    f_fit = np.empty(i1 - i0 + 1)
    t_fit[:-1] = rel[i0:i1]
    t_fit[-1] = tc
    f_fit[:-1] = fg[i0:i1]
    f_fit[-1] = np.interp(tc, rel, fg)
    return PreparedStance(t_s=np.maximum(t_fit, 0.0), f_vertical_mps2=f_fit, dt_s=dt, contact_time_s=tc)
