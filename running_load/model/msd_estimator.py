"""``msd``: the two-mass model fitted to each stance (:mod:`running_load.model.fitting`).

Objective ``constrained`` (default: the impulse balance, zero force at the contact's edges and no
negative force added) or ``seed`` (the paper's trunk fit alone); its parameters here are the
fitter's settings as the nodes and parameter files name them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from running_load.errors import SettingsError
from running_load.model.base import (
    PREPROCESSING_KEYS,
    PREPROCESSING_PARAMS,
    ModelEntry,
    Preprocessing,
    StepEstimate,
    Variant,
)
from running_load.model.base import ContactEvaluator, flags_for, preprocessing_settings
from running_load.model.fitting import OBJECTIVES, ConstraintWeights, MsdBounds, MsdFitter, ParameterPrior
from running_load.parameters import CALIBRATION, ParamSpec
from running_load.signal.stance import Stance, StanceFlag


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
        step = stance.balance_period_s
        if step is not None and step <= prep.contact_time_s:
            step = None  # a step shorter than its own contact is not a step period; fit without it
        fit = self.fitter.fit(prep, step)
        flags = flags_for(stance, self.fitter.objective == "constrained", step)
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
            evaluate=ContactEvaluator(td, stance.toeoff_s, fit),
        )


#: the fitter's settings that ``make_model("msd", ...)`` accepts
FIT_KEYS: frozenset[str] = frozenset(
    {"objective", "bounds", "weights", "prior", "n_starts", "grid_counts", "max_nfev", "fixed_dynamics"}
)


def _build(**settings: Any) -> MsdModel:
    # MsdFitter checks every fit setting (objective included) and names the bad one
    fit_settings = {k: v for k, v in settings.items() if k in FIT_KEYS}
    return MsdModel(fitter=MsdFitter(**fit_settings), preprocessing=Preprocessing.from_settings(settings))


_W, _P, _B = ConstraintWeights(), ParameterPrior(), MsdBounds()
_BOUNDED = ("lam", "w1_sq", "w2_sq", "zeta")
PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec(
        "objective",
        "constrained",
        "msd objective: constrained (physics added) or seed (the paper's)",
        choices=OBJECTIVES,
    ),
    ParamSpec("n_starts", 1, "grid points refined by the local fit", 1, 20),
    ParamSpec("max_nfev", 12, "evaluation budget of each local fit: bounds a step's worst-case fit time", 4, 200),
    ParamSpec("impulse_weight", _W.impulse, "weight of the impulse balance (constrained)", 0.0, 1000.0),
    ParamSpec("edges_weight", _W.edges, "weight of zero force at touch-down and toe-off (constrained)", 0.0, 1000.0),
    ParamSpec(
        "nonnegativity_weight", _W.nonnegativity, "weight of negative force while searching (constrained)", 0.0, 1000.0
    ),
    ParamSpec(
        "nonnegativity_final_weight",
        _W.nonnegativity_final,
        "weight of negative force in the final solve (constrained)",
        0.0,
        10000.0,
    ),
    ParamSpec(
        "prior_weight",
        _P.weight,
        "weight of the prior on the dynamic parameters (0: none)",
        0.0,
        100.0,
        tier=CALIBRATION,
    ),
    ParamSpec(
        "prior_lam",
        _P.lam,
        "prior centre of m1/m2 (Clark et al. 2017; calibrate_athlete sets the athlete's)",
        0.01,
        1000.0,
        tier=CALIBRATION,
    ),
    ParamSpec(
        "prior_w1_sq", _P.w1_sq, "prior centre of k1/m1 (Morin et al. 2005)", 1.0, 1e6, unit="s^-2", tier=CALIBRATION
    ),
    ParamSpec("prior_w2_sq", _P.w2_sq, "prior centre of k2/m2", 1.0, 1e7, unit="s^-2", tier=CALIBRATION),
    ParamSpec("prior_zeta", _P.zeta, "prior centre of the damping ratio", 0.001, 100.0, tier=CALIBRATION),
    ParamSpec(
        "prior_log_sd",
        _P.log_sd,
        "prior spread of (lam, w1_sq, w2_sq, zeta) in natural-log units (4 values > 0)",
        tier=CALIBRATION,
    ),
    ParamSpec(
        "fixed_dynamics",
        False,
        "msd: use the prior centre as the dynamics and fit the initial state only (linear, fast)",
        tier=CALIBRATION,
    ),
    ParamSpec("lam_min", _B.lam[0], "lower bound of m1/m2", 0.01, 1000.0),
    ParamSpec("lam_max", _B.lam[1], "upper bound of m1/m2", 0.01, 1000.0),
    ParamSpec("w1_sq_min", _B.w1_sq[0], "lower bound of k1/m1", 1.0, 1e6, unit="s^-2"),
    ParamSpec("w1_sq_max", _B.w1_sq[1], "upper bound of k1/m1", 1.0, 1e6, unit="s^-2"),
    ParamSpec("w2_sq_min", _B.w2_sq[0], "lower bound of k2/m2", 1.0, 1e7, unit="s^-2"),
    ParamSpec("w2_sq_max", _B.w2_sq[1], "upper bound of k2/m2", 1.0, 1e7, unit="s^-2"),
    ParamSpec("zeta_min", _B.zeta[0], "lower bound of the damping ratio", 0.001, 100.0),
    ParamSpec("zeta_max", _B.zeta[1], "upper bound of the damping ratio", 0.001, 100.0),
)


def check_params(p: Mapping[str, Any]) -> None:
    """Every lower bound below its upper bound."""
    for name in _BOUNDED:
        lo, hi = p[f"{name}_min"], p[f"{name}_max"]
        if lo >= hi:
            raise SettingsError(f"{name}_min={lo} must be < {name}_max={hi}")


def from_params(p: Mapping[str, Any]) -> dict[str, Any]:
    """The builder's settings from checked parameter values."""
    return preprocessing_settings(p) | dict(
        objective=p["objective"],
        n_starts=p["n_starts"],
        max_nfev=p["max_nfev"],
        weights=ConstraintWeights(
            impulse=p["impulse_weight"],
            edges=p["edges_weight"],
            nonnegativity=p["nonnegativity_weight"],
            nonnegativity_final=p["nonnegativity_final_weight"],
        ),
        prior=ParameterPrior(
            lam=p["prior_lam"],
            w1_sq=p["prior_w1_sq"],
            w2_sq=p["prior_w2_sq"],
            zeta=p["prior_zeta"],
            log_sd=p["prior_log_sd"],
            weight=p["prior_weight"],
        ),
        fixed_dynamics=p["fixed_dynamics"],
        bounds=MsdBounds(**{name: (p[f"{name}_min"], p[f"{name}_max"]) for name in _BOUNDED}),
    )


MSD = ModelEntry(
    name="msd",
    build=_build,
    settings=FIT_KEYS | PREPROCESSING_KEYS,
    params=PREPROCESSING_PARAMS + PARAMS,
    from_params=from_params,
    check_params=check_params,
    calibrated=True,
    variants=(
        # the paper's objective converges slowly: given 40 evaluations, so that it is compared at its best
        Variant(
            "msd seed (paper objective, 40 evaluations)",
            {"objective": "seed", "prior": ParameterPrior(weight=0.0), "max_nfev": 40},
        ),
        Variant("msd seed + prior", {"objective": "seed"}),
        Variant("msd constrained, no prior", {"prior": ParameterPrior(weight=0.0)}),
        Variant("**msd constrained (default)**"),
        Variant("msd constrained, previous step time", step_time="previous"),
        Variant("msd constrained, half the last stride (live)", step_time="half_stride"),
        Variant("msd constrained, prior weight 0.03", {"prior": ParameterPrior(weight=0.03)}),
        Variant("msd constrained, prior weight 0.3", {"prior": ParameterPrior(weight=0.3)}),
        Variant("msd constrained, 3 starts", {"n_starts": 3}),
        Variant("msd constrained, 40 evaluations (default 12)", {"max_nfev": 40}),
        Variant("msd constrained, 6 Hz", {"cutoff_hz": 6.0}),
        Variant("msd constrained, 14 Hz", {"cutoff_hz": 14.0}),
        Variant("msd constrained, no impulse term", {"weights": ConstraintWeights(impulse=0.0)}),
    ),
)

__all__ = ["FIT_KEYS", "MSD", "PARAMS", "MsdModel", "check_params", "from_params"]
