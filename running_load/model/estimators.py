"""Load models behind one interface: a stance in, a force estimate out.

Models (``MODEL_NAMES``):

* ``msd``: the two-mass model fitted per step (:mod:`running_load.model.fitting`), objective
  ``constrained`` (default) or ``seed``.
* ``direct``: body mass times the low-pass filtered vertical trunk specific force (the trunk taken
  as the centre of mass).
* ``direct_balanced``: ``direct`` scaled per step so that its impulse balances body weight over the
  step (``int GRF dt = M g T_step``): the baseline the MSD must beat.
* ``spring_mass``: the spring-mass / half-sine estimate of Morin et al. (2005) from contact and
  flight time only, ``F_max = M g (pi/2)(t_flight/t_contact + 1)``.
* ``linear_transfer``: a per-athlete ridge FIR from the trunk signal to the GRF
  (:mod:`running_load.model.linear_transfer`); needs a calibration's coefficients.

All models work per unit body mass (N/kg); :class:`StepEstimate` converts to newtons and body weights.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import numpy as np

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.errors import SettingsError, StanceInputError
from running_load.model.fitting import ConstraintWeights, MsdBounds, MsdFitter
from running_load.model.linear_transfer import LinearTransferModel
from running_load.stance import PreparedStance, Stance, StanceFlag, check_saturation, check_stance_samples, prepare_stance
from running_load.signal import FloatArray

MODEL_NAMES: tuple[str, ...] = ("msd", "direct", "direct_balanced", "spring_mass", "linear_transfer")


@dataclass(frozen=True)
class StepEstimate:
    """A model's force estimate for one stance.

    Attributes:
        model: model name (``msd:constrained``, ``direct``, ...).
        touchdown_s: touch-down stamp (s, sensor time).
        toeoff_s: toe-off stamp (s, sensor time).
        step_time_s: step period used (s), or None.
        t_s: stamps of the estimate's samples (s, sensor time), touch-down to toe-off.
        grf_per_kg: estimated vertical GRF per body mass at ``t_s`` (N/kg).
        trunk_measured_mps2: the filtered trunk specific force on the same grid (m/s^2).
        trunk_model_mps2: the model's trunk specific force, for models that have one.
        params: fitted parameters by name (empty for parameter-free models).
        flags: quality flags (the stance's plus the model's).
        fit_time_s: wall time of the estimate (s).
        evaluate: force per kg at stamps (s, sensor time), for comparisons at other rates.
    """

    model: str
    touchdown_s: float
    toeoff_s: float
    step_time_s: float | None
    t_s: FloatArray
    grf_per_kg: FloatArray
    trunk_measured_mps2: FloatArray
    trunk_model_mps2: FloatArray | None
    params: dict[str, float]
    flags: StanceFlag
    fit_time_s: float
    evaluate: Callable[[FloatArray], FloatArray] = field(repr=False, compare=False)

    @property
    def trunk_rmse_mps2(self) -> float:
        """RMS trunk residual (m/s^2); NaN for models without a trunk prediction."""
        if self.trunk_model_mps2 is None:
            return float("nan")
        return float(np.sqrt(np.mean((self.trunk_model_mps2 - self.trunk_measured_mps2) ** 2)))

    @property
    def trunk_mse_mps2sq(self) -> float:
        """Mean squared trunk residual ((m/s^2)^2), the paper's figure; NaN without a trunk model."""
        return self.trunk_rmse_mps2**2

    def grf_n(self, body_mass_kg: float) -> FloatArray:
        """Force in newtons."""
        return self.grf_per_kg * body_mass_kg

    @property
    def grf_bw(self) -> FloatArray:
        """Force in body weights."""
        return self.grf_per_kg / G


class LoadModel(Protocol):
    """What every load model offers."""

    name: str

    def estimate(self, stance: Stance) -> StepEstimate:
        """Estimate the force of one stance (raises :class:`StanceInputError` on unusable input)."""


@dataclass
class Preprocessing:
    """Shared signal preparation of every model.

    Attributes:
        cutoff_hz: zero-phase Butterworth low-pass on the trunk signal (Hz).
        grid_rate_hz: rate of the uniform grid the models work on (Hz).
        min_contact_s: shortest contact accepted (s).
        min_samples: fewest raw samples inside the contact.
        saturation_fraction_max: largest fraction of samples at the sensor range a stance may have
            (the detector's ``extra["saturated_fraction"]``); more is refused.
    """

    cutoff_hz: float = 10.0
    grid_rate_hz: float = 250.0
    min_contact_s: float = 0.06
    min_samples: int = 8
    saturation_fraction_max: float = 0.2

    def __post_init__(self) -> None:
        if not (np.isfinite(self.cutoff_hz) and self.cutoff_hz > 0):
            raise SettingsError(f"cutoff_hz must be finite and > 0, got {self.cutoff_hz!r}")
        if not (np.isfinite(self.grid_rate_hz) and 20.0 <= self.grid_rate_hz <= 5000.0):
            raise SettingsError(f"grid_rate_hz must be within [20, 5000], got {self.grid_rate_hz!r}")
        if not (np.isfinite(self.min_contact_s) and self.min_contact_s > 0):
            raise SettingsError(f"min_contact_s must be finite and > 0, got {self.min_contact_s!r}")
        if int(self.min_samples) < 4:
            raise SettingsError(f"min_samples must be >= 4, got {self.min_samples!r}")

    def prepare(self, stance: Stance) -> PreparedStance:
        """Check and prepare a stance (raises a specific :class:`StanceInputError`)."""
        check_stance_samples(stance, self.min_contact_s, int(self.min_samples))
        check_saturation(stance, self.saturation_fraction_max)
        return prepare_stance(stance, self.cutoff_hz, self.grid_rate_hz)


def _interp_evaluator(td: float, t_rel: FloatArray, values: FloatArray) -> Callable[[FloatArray], FloatArray]:
    def evaluate(t_abs: FloatArray) -> FloatArray:
        return np.interp(np.asarray(t_abs, dtype=float) - td, t_rel, values, left=0.0, right=0.0)

    return evaluate


def _flags_for(stance: Stance, uses_step_time: bool, step_time_s: float | None) -> StanceFlag:
    """The stance's flags, plus NO_STEP_TIME where the model needed a step time and had none."""
    flags = stance.flags
    if uses_step_time and step_time_s is None:
        flags |= StanceFlag.NO_STEP_TIME
    return flags


@dataclass
class DirectModel:
    """``direct`` and ``direct_balanced``: the trunk taken as the whole body's centre of mass.

    Attributes:
        balance_impulse: scale each step so that its impulse is ``M g T_step``.
        preprocessing: signal preparation.
    """

    balance_impulse: bool = False
    preprocessing: Preprocessing = field(default_factory=Preprocessing)

    @property
    def name(self) -> str:
        return "direct_balanced" if self.balance_impulse else "direct"

    def estimate(self, stance: Stance) -> StepEstimate:
        start = time.perf_counter()
        prep = self.preprocessing.prepare(stance)
        force = np.maximum(prep.f_vertical_mps2, 0.0)
        step = stance.step_time_s
        if self.balance_impulse and step is not None:
            impulse = float(np.trapezoid(force, prep.t_s))
            if impulse <= 0:
                raise StanceInputError("trunk signal has no positive impulse over the stance; cannot balance it")
            force = force * (G * step / impulse)
        return StepEstimate(
            model=self.name,
            touchdown_s=stance.touchdown_s,
            toeoff_s=stance.toeoff_s,
            step_time_s=step,
            t_s=stance.touchdown_s + prep.t_s,
            grf_per_kg=force,
            trunk_measured_mps2=prep.f_vertical_mps2,
            trunk_model_mps2=None,
            params={},
            flags=_flags_for(stance, self.balance_impulse, step),
            fit_time_s=time.perf_counter() - start,
            evaluate=_interp_evaluator(stance.touchdown_s, prep.t_s, force),
        )


@dataclass
class SpringMassModel:
    """``spring_mass``: a half-sine whose peak follows Morin et al. (2005).

    ``F(t) = F_max sin(pi t / t_c)`` with ``F_max = M g (pi/2)(t_f/t_c + 1)``, ``t_f = T_step - t_c``;
    its impulse is ``M g T_step`` by construction. Without a step time the flight time is unknown
    and a ``StanceInputError`` is raised.
    """

    preprocessing: Preprocessing = field(default_factory=Preprocessing)
    name: str = "spring_mass"

    def estimate(self, stance: Stance) -> StepEstimate:
        start = time.perf_counter()
        prep = self.preprocessing.prepare(stance)
        step = stance.step_time_s
        if step is None:
            raise StanceInputError("spring_mass needs the step time (flight time) of the stance; none is known")
        tc = prep.contact_time_s
        tf = step - tc
        fmax = G * 0.5 * np.pi * (tf / tc + 1.0)

        def per_kg(t_rel: FloatArray) -> FloatArray:
            t_rel = np.asarray(t_rel, dtype=float)
            inside = (t_rel >= 0) & (t_rel <= tc)
            return np.where(inside, fmax * np.sin(np.pi * np.clip(t_rel, 0, tc) / tc), 0.0)

        return StepEstimate(
            model=self.name,
            touchdown_s=stance.touchdown_s,
            toeoff_s=stance.toeoff_s,
            step_time_s=step,
            t_s=stance.touchdown_s + prep.t_s,
            grf_per_kg=per_kg(prep.t_s),
            trunk_measured_mps2=prep.f_vertical_mps2,
            trunk_model_mps2=None,
            params={"peak_per_kg": float(fmax), "flight_time_s": float(tf)},
            flags=_flags_for(stance, True, step),
            fit_time_s=time.perf_counter() - start,
            evaluate=lambda t_abs: per_kg(np.asarray(t_abs, dtype=float) - stance.touchdown_s),
        )


@dataclass
class MsdModel:
    """``msd``: the two-mass model fitted to each stance.

    Attributes:
        fitter: the fitter and its settings (objective, bounds, weights, grid, starts).
        preprocessing: signal preparation.
    """

    fitter: MsdFitter = field(default_factory=MsdFitter)
    preprocessing: Preprocessing = field(default_factory=Preprocessing)

    @property
    def name(self) -> str:
        return f"msd:{self.fitter.objective}"

    def estimate(self, stance: Stance) -> StepEstimate:
        prep = self.preprocessing.prepare(stance)
        step = stance.step_time_s
        if step is not None and step <= prep.contact_time_s:
            step = None  # a step shorter than its own contact is not a step period; fit without it
        fit = self.fitter.fit(prep, step)
        flags = _flags_for(stance, self.fitter.objective == "constrained", step)
        if not fit.success:
            flags |= StanceFlag.FIT_FAILED
        params = fit.as_dict()
        params.update(trunk_rmse_mps2=fit.trunk_rmse_mps2, cost=fit.cost, n_evaluations=float(fit.n_evaluations))
        td = stance.touchdown_s
        return StepEstimate(
            model=self.name,
            touchdown_s=td,
            toeoff_s=stance.toeoff_s,
            step_time_s=step,
            t_s=td + fit.t_s,
            grf_per_kg=fit.grf_per_kg,
            trunk_measured_mps2=fit.trunk_measured_mps2,
            trunk_model_mps2=fit.trunk_model_mps2,
            params=params,
            flags=flags,
            fit_time_s=fit.fit_time_s,
            evaluate=lambda t_abs: np.where(
                (np.asarray(t_abs) >= td) & (np.asarray(t_abs) <= stance.toeoff_s),
                fit.grf_per_kg_at(np.asarray(t_abs, dtype=float) - td),
                0.0,
            ),
        )


def make_model(name: str, **settings: Any) -> LoadModel:
    """Build a model by name.

    Args:
        name: one of ``MODEL_NAMES``.
        **settings: ``objective``, ``bounds`` (:class:`MsdBounds`), ``weights``
            (:class:`ConstraintWeights`), ``prior``, ``n_starts``, ``grid_counts``, ``max_nfev``,
            ``fixed_dynamics`` for ``msd``; ``coefficients``, ``half_taps``, ``harmonics``,
            ``step_ratio_nominal``, ``balance_impulse`` for ``linear_transfer``;
            ``cutoff_hz``, ``grid_rate_hz``, ``min_contact_s``, ``min_samples`` for all.

    Raises:
        SettingsError: unknown name or setting, or an invalid value.
    """
    pre_keys = {"cutoff_hz", "grid_rate_hz", "min_contact_s", "min_samples", "saturation_fraction_max"}
    fit_keys = {"objective", "bounds", "weights", "prior", "n_starts", "grid_counts", "max_nfev", "fixed_dynamics"}
    lt_keys = {"coefficients", "half_taps", "harmonics", "step_ratio_nominal", "balance_impulse"}
    own = {"msd": fit_keys, "linear_transfer": lt_keys}.get(name, set())
    unknown = set(settings) - pre_keys - own
    if name not in MODEL_NAMES:
        raise SettingsError(f"unknown model {name!r}; choose one of {MODEL_NAMES}")
    if unknown:
        raise SettingsError(f"model {name!r} has no setting(s) {sorted(unknown)}")
    pre = Preprocessing(**{k: v for k, v in settings.items() if k in pre_keys})
    if name == "linear_transfer":
        if "coefficients" not in settings:
            raise SettingsError("linear_transfer needs the coefficients of a calibration (calibrate_athlete)")
        lt = {k: v for k, v in settings.items() if k in lt_keys | pre_keys}
        return LinearTransferModel(**lt)
    if name == "msd":
        # MsdFitter checks every fit setting (objective included) and names the bad one
        fit_settings = {k: v for k, v in settings.items() if k in fit_keys}
        return MsdModel(fitter=MsdFitter(**fit_settings), preprocessing=pre)
    if name == "spring_mass":
        return SpringMassModel(preprocessing=pre)
    return DirectModel(balance_impulse=name == "direct_balanced", preprocessing=pre)


__all__ = [
    "MODEL_NAMES",
    "ConstraintWeights",
    "DirectModel",
    "LoadModel",
    "MsdBounds",
    "MsdModel",
    "Preprocessing",
    "SpringMassModel",
    "StepEstimate",
    "make_model",
]
