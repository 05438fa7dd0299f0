"""What runners and coaches read, per step: duty factor, vertical oscillation, stiffness, confidence.

Computed from the stance the detector sent (its window of vertical specific force), the step's
loading features and the fit; no ROS import, so that the live estimator and the offline tools
give the same numbers (:func:`running_load.pipeline.steps.estimate_step` calls it).

Definitions:

* ``duty_factor``: contact time over stride time, the stride being two steps
  (``contact_time_s / (2 step_time_s)``; about 0.3 when running, above 0.5 when walking).
* ``vertical_oscillation_m``: the trunk's vertical excursion (max - min) over the step that ends
  at this touch-down (the step of ``step_time_s``), from the vertical acceleration integrated
  twice with the drift removed per step (:func:`running_load.segmentation.kernels.vertical_excursion`). The
  detector computes it, the only place that holds the whole step's samples (the stance message
  carries it in its metadata); NaN without a step time.
* ``vertical_stiffness_kn_per_m`` and ``leg_stiffness_kn_per_m``: the sine-wave method of Morin
  et al. (2005), J Appl Biomech 21:167-180, "A simple method for measuring stiffness during
  running": the centre of mass's downward displacement in stance is
  ``dy = F_max tc^2 / (m pi^2) - g tc^2 / 8``, ``k_vert = F_max / dy``; the leg's compression is
  ``dL = L - sqrt(L^2 - (v tc / 2)^2) + dy``, ``k_leg = F_max / dL``. ``F_max`` is the estimated
  active peak (Morin derives it from the contact and flight times; the fitted force is the
  better estimate here). The leg needs ``leg_length_m`` (great trochanter to the ground,
  standing) and the running speed; NaN without them, and both are NaN without a body mass.
* ``confidence`` in [0, 1]: the product of three factors, each 1 for a clean step:

  - the fit: ``1 / (1 + (trunk_rmse / 2 m/s^2)^2)`` -- a trunk residual of 2 m/s^2 (about a
    fifth of the stance's range) halves it;
  - the flags: 0 for an implausible step; halved by each of fit not converged (the estimate
    kept), clipped, gap, irregular rate; 0.8 without a step time (no impulse balance, no
    oscillation);
  - the events: the detector's foot and rhythm cues do not say how sure the touch-down is, the
    stance does: ``1 - saturated_fraction`` (clipped samples hide the loading edge), times 0.5
    when the contact time is outside 0.1-0.5 of the stride (a merged or split contact).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.features.loading import StepFeatures
from running_load.signal.stance import Stance, StanceFlag

#: trunk residual (m/s^2) that halves the fit factor of the confidence
CONFIDENCE_RMSE_SCALE_MPS2 = 2.0
#: duty factors outside this range make the events suspect (halves the confidence)
PLAUSIBLE_DUTY_FACTOR = (0.1, 0.5)


@dataclass(frozen=True)
class RunnerGeometry:
    """What the leg stiffness needs besides the step (0 or NaN: unknown).

    Attributes:
        leg_length_m: standing leg length, great trochanter to the ground (m).
        speed_mps: running speed (m/s), from a parameter or a speed topic.
    """

    leg_length_m: float = 0.0
    speed_mps: float = 0.0


@dataclass(frozen=True)
class StepMetrics:
    """The runner-facing figures of one step (NaN where unknown).

    Attributes:
        duty_factor: contact time over stride time (two steps).
        vertical_oscillation_m: trunk vertical excursion over the step (m).
        vertical_stiffness_kn_per_m: Morin's k_vert (kN/m).
        leg_stiffness_kn_per_m: Morin's k_leg (kN/m).
        com_displacement_m: the centre of mass's downward displacement in stance (m, Morin).
        speed_mps: the running speed used (m/s).
        confidence: in [0, 1] (module docstring).
    """

    duty_factor: float
    vertical_oscillation_m: float
    vertical_stiffness_kn_per_m: float
    leg_stiffness_kn_per_m: float
    com_displacement_m: float
    speed_mps: float
    confidence: float

    def as_dict(self) -> dict[str, float]:
        """Every figure by name."""
        return {k: float(v) for k, v in asdict(self).items()}


#: the step fields these add, in :class:`StepMetrics` order
METRIC_FIELDS: tuple[str, ...] = tuple(StepMetrics.__dataclass_fields__)


def morin_stiffness(
    peak_force_n: float, contact_time_s: float, body_mass_kg: float, leg_length_m: float, speed_mps: float
) -> tuple[float, float, float]:
    """``(dy_m, k_vert_kn_per_m, k_leg_kn_per_m)`` by Morin et al. (2005); NaN where unknown."""
    nan = math.nan
    if not (math.isfinite(peak_force_n) and peak_force_n > 0 and body_mass_kg > 0 and contact_time_s > 0):
        return nan, nan, nan
    tc = contact_time_s
    dy = peak_force_n * tc**2 / (body_mass_kg * math.pi**2) - G * tc**2 / 8.0
    if dy <= 0:
        return nan, nan, nan  # a peak below what supports the mass: no spring to speak of
    k_vert = peak_force_n / dy * 1e-3
    k_leg = nan
    if leg_length_m > 0 and speed_mps > 0:
        half = speed_mps * tc / 2.0
        if half < leg_length_m:
            dl = leg_length_m - math.sqrt(leg_length_m**2 - half**2) + dy
            k_leg = peak_force_n / dl * 1e-3
    return dy, k_vert, k_leg


def step_confidence(stance: Stance, flags: StanceFlag, trunk_rmse_mps2: float, duty_factor: float) -> float:
    """The step's confidence in [0, 1] (module docstring)."""
    if flags & StanceFlag.IMPLAUSIBLE:
        return 0.0
    rmse = trunk_rmse_mps2 if math.isfinite(trunk_rmse_mps2) else 10.0 * CONFIDENCE_RMSE_SCALE_MPS2
    fit = 1.0 / (1.0 + (rmse / CONFIDENCE_RMSE_SCALE_MPS2) ** 2)
    quality = 1.0
    for bad in (StanceFlag.FIT_FAILED, StanceFlag.CLIPPED, StanceFlag.GAP, StanceFlag.IRREGULAR_RATE):
        if flags & bad:
            quality *= 0.5
    if flags & StanceFlag.NO_STEP_TIME or not math.isfinite(duty_factor):
        quality *= 0.8
    events = 1.0 - min(max(float(stance.extra.get("saturated_fraction", 0.0)), 0.0), 1.0)
    lo, hi = PLAUSIBLE_DUTY_FACTOR
    if math.isfinite(duty_factor) and not lo <= duty_factor <= hi:
        events *= 0.5
    return float(min(max(fit * quality * events, 0.0), 1.0))


def compute_step_metrics(
    stance: Stance,
    features: StepFeatures,
    flags: StanceFlag,
    trunk_rmse_mps2: float,
    geometry: RunnerGeometry | None = None,
) -> StepMetrics:
    """The runner-facing figures of one estimated step."""
    geo = geometry or RunnerGeometry()
    step = features.step_time_s
    duty = features.contact_time_s / (2.0 * step) if math.isfinite(step) and step > 0 else math.nan
    osc = float(stance.extra.get("vertical_oscillation_m", math.nan))
    speed = float(geo.speed_mps) if math.isfinite(geo.speed_mps) and geo.speed_mps > 0 else math.nan
    mass = features.body_mass_kg if math.isfinite(features.body_mass_kg) else 0.0
    dy, k_vert, k_leg = morin_stiffness(
        features.active_peak_n, features.contact_time_s, mass, geo.leg_length_m, speed if math.isfinite(speed) else 0.0
    )
    return StepMetrics(
        duty_factor=duty,
        vertical_oscillation_m=osc,
        vertical_stiffness_kn_per_m=k_vert,
        leg_stiffness_kn_per_m=k_leg,
        com_displacement_m=dy,
        speed_mps=speed,
        confidence=step_confidence(stance, flags, trunk_rmse_mps2, duty),
    )
