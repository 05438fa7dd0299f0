"""Loading features of one step, in N, N/kg and body weights (BW).

Definitions (times from touch-down; ``Tc`` the contact time):

* impact peak: the highest transient in ``[0, 0.25 Tc]``: a peak of prominence at least
  :data:`IMPACT_DIP_BW` (the force falls by that much after it).
  Otherwise (a fore-foot strike, or a model that draws one smooth hump) there is no impact transient,
  ``has_impact_transient`` is False and the impact peak and its time are NaN: the maximum of a
  smooth rise is not an impact peak, and publishing it would claim what the curve does not show;
* active peak: maximum force in ``(0.25 Tc, 0.75 Tc]``;
* impulse: trapezoidal integral of the force over the contact;
* average loading rate: slope between 20 % and 80 % of the impact peak on the rising edge
  (BW/s); without an impact transient the active peak is used instead (as is common), and
  ``loading_rate_over_impact`` says which (1: the impact peak, 0: the active peak), since the two
  differ severalfold on the same step;
* peak loading rate: largest force slope between touch-down and that peak (BW/s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
import numpy.typing as npt
import scipy.signal

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.errors import StanceInputError
from running_load.signal.filters import FloatArray, level_crossing

IMPACT_WINDOW = (0.0, 0.25)
ACTIVE_WINDOW = (0.25, 0.75)
#: how far (BW) the force must fall after a local maximum in the impact window for it to count as a
#: transient: a sampled smooth hump has no such dip; 0.02 BW is well above a force plate's noise
#: and below the smallest clear transients of the shared recordings
IMPACT_DIP_BW = 0.02


@dataclass(frozen=True)
class StepFeatures:
    """Loading features of one step. Quantities in N are NaN when the body mass is unknown.

    Attributes:
        touchdown_s: touch-down stamp (s, sensor time).
        toeoff_s: toe-off stamp (s, sensor time).
        contact_time_s: touch-down to toe-off (s).
        step_time_s: touch-down to touch-down (s), NaN when unknown.
        flight_time_s: ``step_time_s - contact_time_s`` (s), NaN when unknown.
        step_frequency_hz: ``1 / step_time_s`` (Hz), NaN when unknown.
        impact_peak_bw / impact_peak_per_kg / impact_peak_n: impact peak.
        impact_peak_time_s: its time from touch-down (s); the impact fields are NaN without a transient.
        has_impact_transient: whether the curve has an impact transient (module docstring).
        active_peak_bw / active_peak_per_kg / active_peak_n: active peak.
        active_peak_time_s: its time from touch-down (s).
        impulse_bws / impulse_nskg / impulse_ns: stance impulse (BW s, N s/kg, N s).
        loading_rate_avg_bwps: average loading rate (BW/s).
        loading_rate_peak_bwps: peak loading rate (BW/s).
        loading_rate_over_impact: True when both loading rates are taken up to the impact peak,
            False when up to the active peak (no transient).
        body_mass_kg: the mass used for newtons, NaN when unknown.
    """

    touchdown_s: float
    toeoff_s: float
    contact_time_s: float
    step_time_s: float
    flight_time_s: float
    step_frequency_hz: float
    impact_peak_bw: float
    impact_peak_per_kg: float
    impact_peak_n: float
    impact_peak_time_s: float
    has_impact_transient: bool
    active_peak_bw: float
    active_peak_per_kg: float
    active_peak_n: float
    active_peak_time_s: float
    impulse_bws: float
    impulse_nskg: float
    impulse_ns: float
    loading_rate_avg_bwps: float
    loading_rate_peak_bwps: float
    body_mass_kg: float
    loading_rate_over_impact: bool = False

    def as_dict(self) -> dict[str, float]:
        """Every feature by name (booleans as 0/1)."""
        # the fields are scalars: dataclasses.asdict's recursive deep copy is slow and not needed
        return {k: float(getattr(self, k)) for k in _FEATURE_NAMES}


#: the feature names in field order (:meth:`StepFeatures.as_dict`)
_FEATURE_NAMES: tuple[str, ...] = tuple(f.name for f in fields(StepFeatures))


def _window_max(t: FloatArray, f: FloatArray, lo: float, hi: float, closed_lo: bool) -> tuple[int, bool]:
    inside = (t >= lo if closed_lo else t > lo) & (t <= hi)
    idx = np.flatnonzero(inside)
    if len(idx) == 0:
        idx = np.array([int(np.argmin(np.abs(t - hi)))])
    k = int(idx[np.argmax(f[idx])])
    return k, k == idx[-1]


def compute_features(
    t_from_touchdown_s: npt.ArrayLike,
    grf_per_kg: npt.ArrayLike,
    contact_time_s: float,
    step_time_s: float | None = None,
    body_mass_kg: float | None = None,
    touchdown_s: float = 0.0,
) -> StepFeatures:
    """Compute the loading features of one step from its force curve.

    Args:
        t_from_touchdown_s: sample times from touch-down (s), increasing, covering the contact.
        grf_per_kg: vertical GRF per body mass at those times (N/kg).
        contact_time_s: touch-down to toe-off (s).
        step_time_s: touch-down to next (or from previous) touch-down (s), or None.
        body_mass_kg: for newtons, or None.
        touchdown_s: touch-down stamp, for the record (s).

    Raises:
        StanceInputError: fewer than 4 samples, non-finite values or a non-positive contact time.
    """
    t = np.asarray(t_from_touchdown_s, dtype=float)
    f = np.asarray(grf_per_kg, dtype=float)
    if t.shape != f.shape or t.ndim != 1 or len(t) < 4:
        raise StanceInputError(f"features need >= 4 samples of equal shape, got {t.shape} and {f.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(f))):
        raise StanceInputError("features need finite times and forces")
    if not (math.isfinite(contact_time_s) and contact_time_s > 0):
        raise StanceInputError(f"contact_time_s must be finite and > 0, got {contact_time_s!r}")
    tc = contact_time_s
    bw = f / G
    k_act, _ = _window_max(t, bw, ACTIVE_WINDOW[0] * tc, ACTIVE_WINDOW[1] * tc, False)
    k_imp = _impact_transient(t, bw, IMPACT_WINDOW[1] * tc)
    has_transient = k_imp >= 0
    inside = (t >= 0) & (t <= tc)
    impulse_nskg = float(np.trapezoid(f[inside], t[inside]))
    k_ref = k_imp if has_transient else k_act
    peak = bw[k_ref]
    rise_t, rise_f = t[: k_ref + 1], bw[: k_ref + 1]
    lr_avg = float("nan")
    lr_peak = float("nan")
    if k_ref >= 2 and peak > 0:
        # first crossings of 20 % and 80 % of the peak on the rising edge
        t20 = _first_crossing(rise_t, rise_f, 0.2 * peak)
        t80 = _first_crossing(rise_t, rise_f, 0.8 * peak)
        if t80 > t20:
            lr_avg = 0.6 * peak / (t80 - t20)
        lr_peak = float(np.max(np.diff(rise_f) / np.diff(rise_t)))
    mass = float(body_mass_kg) if body_mass_kg is not None else float("nan")
    step = float(step_time_s) if step_time_s is not None else float("nan")
    nan = float("nan")
    impact_bw = float(bw[k_imp]) if has_transient else nan
    impact_per_kg = float(f[k_imp]) if has_transient else nan
    return StepFeatures(
        touchdown_s=float(touchdown_s),
        toeoff_s=float(touchdown_s + tc),
        contact_time_s=float(tc),
        step_time_s=step,
        flight_time_s=step - tc,
        step_frequency_hz=1.0 / step if step > 0 else float("nan"),
        impact_peak_bw=impact_bw,
        impact_peak_per_kg=impact_per_kg,
        impact_peak_n=impact_per_kg * mass,
        impact_peak_time_s=float(t[k_imp]) if has_transient else nan,
        has_impact_transient=has_transient,
        active_peak_bw=float(bw[k_act]),
        active_peak_per_kg=float(f[k_act]),
        active_peak_n=float(f[k_act] * mass),
        active_peak_time_s=float(t[k_act]),
        impulse_bws=impulse_nskg / G,
        impulse_nskg=impulse_nskg,
        impulse_ns=impulse_nskg * mass,
        loading_rate_avg_bwps=float(lr_avg),
        loading_rate_peak_bwps=float(lr_peak),
        body_mass_kg=mass,
        loading_rate_over_impact=has_transient,
    )


def _impact_transient(t: FloatArray, bw: FloatArray, t_end_s: float) -> int:
    """Index of the impact peak (-1: none), the highest peak in ``[0, t_end_s]`` of enough prominence.

    The prominence must reach :data:`IMPACT_DIP_BW`. A transient's left base is the force at
    touch-down, its right base the dip before the active rise, so its prominence is how far the
    force falls after it (``scipy.signal.find_peaks``). A peak's height alone would not do: the
    active rise often passes the transient's height before the window ends, so the window's maximum
    lies on its edge even where a clear transient exists. An impact peak higher than the active one
    (fast downhill running) counts as well: its right base is where the force falls below its
    height for good.
    """
    peaks, _ = scipy.signal.find_peaks(bw, prominence=IMPACT_DIP_BW)
    early = peaks[(t[peaks] >= 0.0) & (t[peaks] <= t_end_s)]
    return int(early[np.argmax(bw[early])]) if len(early) else -1


def _first_crossing(t: FloatArray, f: FloatArray, level: float) -> float:
    above = np.flatnonzero(f >= level)
    if len(above) == 0:
        return float("nan")
    k = int(above[0])
    if k == 0:
        return float(t[0])
    return level_crossing(t[k - 1], t[k], f[k - 1], f[k], level)
