"""Loading features of one step, in N, N/kg and body weights (BW).

Definitions (times from touch-down; ``Tc`` the contact time):

* impact peak: maximum force in ``[0, 0.25 Tc]``; when that maximum lies on the window's end there
  is no impact transient (typical of fore-foot strikes) and ``has_impact_transient`` is False;
* active peak: maximum force in ``(0.25 Tc, 0.75 Tc]``;
* impulse: trapezoidal integral of the force over the contact;
* average loading rate: slope between 20 % and 80 % of the impact peak on the rising edge
  (BW/s); without an impact transient the active peak is used instead (as is common);
* peak loading rate: largest force slope between touch-down and that peak (BW/s).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import numpy.typing as npt

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.errors import StanceInputError
from running_load.signal import FloatArray, level_crossing

IMPACT_WINDOW = (0.0, 0.25)
ACTIVE_WINDOW = (0.25, 0.75)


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
        impact_peak_time_s: its time from touch-down (s).
        has_impact_transient: False when the impact window's maximum is at its end.
        active_peak_bw / active_peak_per_kg / active_peak_n: active peak.
        active_peak_time_s: its time from touch-down (s).
        impulse_bws / impulse_nskg / impulse_ns: stance impulse (BW s, N s/kg, N s).
        loading_rate_avg_bwps: average loading rate (BW/s).
        loading_rate_peak_bwps: peak loading rate (BW/s).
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

    def as_dict(self) -> dict[str, float]:
        """Every feature by name (booleans as 0/1)."""
        return {k: float(v) for k, v in asdict(self).items()}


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
    k_imp, at_edge = _window_max(t, bw, IMPACT_WINDOW[0] * tc, IMPACT_WINDOW[1] * tc, True)
    k_act, _ = _window_max(t, bw, ACTIVE_WINDOW[0] * tc, ACTIVE_WINDOW[1] * tc, False)
    inside = (t >= 0) & (t <= tc)
    impulse_nskg = float(np.trapezoid(f[inside], t[inside]))
    has_transient = not at_edge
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
    return StepFeatures(
        touchdown_s=float(touchdown_s),
        toeoff_s=float(touchdown_s + tc),
        contact_time_s=float(tc),
        step_time_s=step,
        flight_time_s=step - tc,
        step_frequency_hz=1.0 / step if step > 0 else float("nan"),
        impact_peak_bw=float(bw[k_imp]),
        impact_peak_per_kg=float(f[k_imp]),
        impact_peak_n=float(f[k_imp] * mass),
        impact_peak_time_s=float(t[k_imp]),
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
    )


def _first_crossing(t: FloatArray, f: FloatArray, level: float) -> float:
    above = np.flatnonzero(f >= level)
    if len(above) == 0:
        return float("nan")
    k = int(above[0])
    if k == 0:
        return float(t[0])
    return level_crossing(t[k - 1], t[k], f[k - 1], f[k], level)
