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
* ``<feature>_ci95_lo`` / ``_hi`` for the contact time, active peak, impulse and loading rate: the
  step's 95 % interval (:mod:`running_load.features.intervals`), NaN for an implausible step.
* ``confidence`` in [0, 1]: from the same intervals, 0.5 where the widest of the contact time's,
  active peak's and impulse's is +-10 % (:func:`running_load.features.intervals.interval_confidence`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.features.intervals import interval_confidence, step_intervals
from running_load.features.loading import StepFeatures
from running_load.signal.stance import Stance, StanceFlag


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
        contact_time_s_ci95_lo ... loading_rate_avg_bwps_ci95_hi: the step's 95 % intervals (module docstring).
        confidence: in [0, 1] (module docstring).
    """

    duty_factor: float
    vertical_oscillation_m: float
    vertical_stiffness_kn_per_m: float
    leg_stiffness_kn_per_m: float
    com_displacement_m: float
    speed_mps: float
    contact_time_s_ci95_lo: float
    contact_time_s_ci95_hi: float
    active_peak_bw_ci95_lo: float
    active_peak_bw_ci95_hi: float
    impulse_bws_ci95_lo: float
    impulse_bws_ci95_hi: float
    loading_rate_avg_bwps_ci95_lo: float
    loading_rate_avg_bwps_ci95_hi: float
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
    intervals = step_intervals(stance, flags, trunk_rmse_mps2, features)
    return StepMetrics(
        duty_factor=duty,
        vertical_oscillation_m=osc,
        vertical_stiffness_kn_per_m=k_vert,
        leg_stiffness_kn_per_m=k_leg,
        com_displacement_m=dy,
        speed_mps=speed,
        **intervals,
        confidence=interval_confidence(intervals, features, flags),
    )
