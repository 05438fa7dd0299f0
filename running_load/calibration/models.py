"""Per-athlete calibration from one force-plate session (no ROS).

Two calibrated models, both chosen so that the GRF predicted *from the trunk signal*, with the
per-step fit exactly as it runs live, is closest to the measured force over the calibration
stances:

* ``msd``, mode ``prior`` (default): the MSD fit's prior on ``(lam, w1_sq, w2_sq, zeta)`` becomes
  the athlete's (empirical Bayes: centre and spread of the dynamics fitted stance by stance to the
  force, weight chosen through the full per-step fit). Mode
  ``fixed``: the four dynamic parameters themselves, fixed, so that each step only solves the
  initial state (a linear problem). Fixed dynamics leave a step no freedom for the
  stance-to-stance changes of speed and slope, which the calibrated prior keeps, hence the
  default; ``lab/results/validation.md`` scores both on unseen trials.
* ``linear_transfer``: the ridge FIR of :mod:`running_load.model.linear_transfer`.

:func:`calibrate` cross-validates by group (a bag, or a block of consecutive stances), keeps
the model with the lowest cross-validated median stance RMSE, and refits every model on all
stances; :func:`calibration_yaml` renders the result as a ``load_estimator`` parameter file with
its provenance.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.optimize

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.errors import CalibrationError, SettingsError
from running_load.evaluation import ModelScore, ReferenceStance, merge_scores, score_model
from running_load.model import REGISTRY
from running_load.model.fitting import MsdBounds, ParameterPrior
from running_load.model.linear_transfer import fit_linear_transfer
from running_load.pipeline.config import ESTIMATOR_PARAMS, load_model

#: the registered models that the calibration fits per athlete (each has a calibrator below)
CALIBRATED_MODELS: tuple[str, ...] = tuple(e.name for e in REGISTRY if e.calibrated)
MSD_MODES: tuple[str, ...] = ("prior", "fixed")
_PRIOR_KEYS = ("prior_lam", "prior_w1_sq", "prior_w2_sq", "prior_zeta")


@dataclass(frozen=True)
class CalibrationSettings:
    """How to calibrate.

    Attributes:
        msd_mode: ``prior`` (calibrate the prior of the per-step fit) or ``fixed`` (fix the dynamics).
        max_msd_stances: stances (evenly spread) that the MSD search fits per evaluation; each
            evaluation runs the full per-step fit on all of them, so this bounds the time.
        max_evaluations: Powell's evaluation budget for the fixed-dynamics search (mode ``fixed``).
        min_stances: fewest calibration stances accepted.
        cv_folds: folds of the cross-validation (by bag when there are several, else by blocks
            of consecutive stances); 0 skips it.
        refine_margin: the MSD fit's cut-off and constraint weights are then searched on the
            calibration stances (see :func:`refine_fit_settings`); a change is kept only when it
            lowers the mean stance RMSE by more than this fraction. None: not searched.
        ridge / half_taps / harmonics: the linear_transfer regression.
    """

    msd_mode: str = "prior"
    max_msd_stances: int = 60
    max_evaluations: int = 60
    min_stances: int = 20
    cv_folds: int = 3
    refine_margin: float | None = 0.02
    ridge: float = 1e-4
    half_taps: int = 10
    harmonics: int = 6

    def __post_init__(self) -> None:
        if self.msd_mode not in MSD_MODES:
            raise SettingsError(f"msd_mode must be one of {MSD_MODES}, got {self.msd_mode!r}")
        if self.max_msd_stances < 5 or self.max_evaluations < 5:
            raise SettingsError(
                f"max_msd_stances ({self.max_msd_stances}) and max_evaluations ({self.max_evaluations}) must be >= 5"
            )
        if self.min_stances < 10:
            raise SettingsError(f"min_stances must be >= 10, got {self.min_stances}")
        if self.cv_folds == 1 or self.cv_folds < 0:
            raise SettingsError(f"cv_folds must be 0 (none) or >= 2, got {self.cv_folds}")
        if self.refine_margin is not None and not (0.0 <= self.refine_margin < 1.0):
            raise SettingsError(f"refine_margin must be within [0, 1) or None, got {self.refine_margin}")


@dataclass
class CalibrationResult:
    """What a calibration found.

    Attributes:
        params: ``load_estimator`` parameters of every calibrated model (``model`` the chosen one).
        chosen_model: the model with the lowest cross-validated median stance RMSE.
        cv: cross-validated figures per model (and ``uncalibrated msd``), see :func:`summarise`.
        train: the same figures on the calibration stances themselves.
        n_stances: calibration stances.
        groups: distinct cross-validation groups.
        refined: the MSD fit settings the calibration changed from the starting parameters
            (cut-off, constraint weights; see :func:`refine_fit_settings`).
        kept_uncalibrated: no calibrated model beat the uncalibrated ``msd`` on the held-out stances
            (median stance RMSE and active-peak MAPE): ``params`` keep the starting parameters.
    """

    params: dict[str, Any]
    chosen_model: str
    cv: dict[str, dict[str, float]] = field(default_factory=dict)
    train: dict[str, dict[str, float]] = field(default_factory=dict)
    n_stances: int = 0
    groups: int = 0
    refined: dict[str, float] = field(default_factory=dict)
    kept_uncalibrated: bool = False


def summarise(stances: Sequence[ReferenceStance], values: dict[str, Any]) -> dict[str, float]:
    """Score the model of ``values`` on stances: the issue's figures (RMSE and bias in BW, MAPE in %)."""
    return _figures(score_model("x", load_model(values), stances))


def _figures(score: ModelScore) -> dict[str, float]:
    row = score.row()
    return {
        "n": float(row["n"]),
        "failed": float(row["failed"]),
        "rmse_bw_median": row["rmse_median"],
        "rmse_bw_mean": row["rmse_mean"],
        "active_peak_mape": row["active_mape"],
        "impulse_mape": row["impulse_mape"],
        "impact_peak_bias_bw": row["impact_bias"],
    }


def _spread(stances: Sequence[ReferenceStance], n: int) -> list[ReferenceStance]:
    if len(stances) <= n:
        return list(stances)
    idx = np.unique(np.linspace(0, len(stances) - 1, n).round().astype(int))
    return [stances[i] for i in idx]


def _bounds_of(p: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = MsdBounds(
        lam=(p["lam_min"], p["lam_max"]),
        w1_sq=(p["w1_sq_min"], p["w1_sq_max"]),
        w2_sq=(p["w2_sq_min"], p["w2_sq_max"]),
        zeta=(p["zeta_min"], p["zeta_max"]),
    ).arrays()
    return np.log(lo), np.log(hi)


def _fixed_values(base: dict[str, Any], log_theta: np.ndarray) -> dict[str, Any]:
    v = dict(base, model="msd", fixed_dynamics=True)
    v.update({k: float(np.exp(log_theta[i])) for i, k in enumerate(_PRIOR_KEYS)})
    return v


def _mean_rmse(values: dict[str, Any], stances: Sequence[ReferenceStance]) -> float:
    score = score_model("calibration", load_model(values), stances)
    if not score.rmse_bw:
        return 1e3
    # a failed stance costs what a very poor one does, so that no setting wins by failing
    return float((np.sum(score.rmse_bw) + 1.0 * len(score.failures)) / len(stances))


#: cut-offs (Hz) the refinement tries for the fit's zero-phase low-pass, besides the current one
REFINE_CUTOFFS_HZ: tuple[float, ...] = (6.0, 8.0, 10.0, 12.0, 15.0, 20.0)
#: factors the refinement tries on each constraint weight of the constrained objective
REFINE_WEIGHT_FACTORS: tuple[float, ...] = (0.3, 3.0)
_REFINE_WEIGHTS = ("impulse_weight", "edges_weight")
#: the estimator parameters the refinement may change
REFINED_KEYS: tuple[str, ...] = ("cutoff_hz", *_REFINE_WEIGHTS)


def _with_defaults(values: dict[str, Any]) -> dict[str, Any]:
    """Every estimator parameter: the given values over the catalogue's defaults."""
    return {s.name: s.default for s in ESTIMATOR_PARAMS} | dict(values)


def _halves(stances: Sequence[ReferenceStance]) -> list[list[ReferenceStance]]:
    """Two halves that share no recording: the cross-validation's two folds (:func:`_folds`)."""
    return [[s for s, keep in zip(stances, mask) if keep] for mask in _folds([s.trial for s in stances], 2)]


def refine_fit_settings(
    values: dict[str, Any], stances: Sequence[ReferenceStance], margin: float
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Choose the MSD fit's cut-off, then its constraint weights, for these stances.

    A coordinate search (every option of one setting, then the next) scored, like the rest of the
    calibration, by the mean stance RMSE of the full per-step fit against the force. An option
    replaces the current setting only when it lowers that cost by more than ``margin``
    (relative) on *each* of two halves of the stances that share no recording
    (:func:`_halves`): a gain that one set of trials shows and the other does not is a fit to
    those trials. Scored on the whole set instead, the refinement fits the calibration trials
    themselves and predicts unseen trials worse.

    Returns:
        The values (changed where it helped) and a record of what was tried and kept.
    """
    p = _with_defaults(values)
    halves = _halves(stances)
    best_cost = [_mean_rmse(values, h) for h in halves]
    record: dict[str, Any] = {"cost_before": list(best_cost), "changed": {}}
    if len(halves) < 2:  # one stance: nothing to confirm a gain on
        record["cost_after"] = list(best_cost)
        return dict(values), record
    best = dict(values)
    coordinates: list[tuple[str, list[float]]] = [("cutoff_hz", [c for c in REFINE_CUTOFFS_HZ if c != p["cutoff_hz"]])]
    if p["objective"] == "constrained":
        coordinates += [(k, [p[k] * f for f in REFINE_WEIGHT_FACTORS]) for k in _REFINE_WEIGHTS if p[k] > 0]
    for key, options in coordinates:
        # every option of this setting is scored; the best of those that pay on both halves wins
        scored = [(float(v), [_mean_rmse(dict(best, **{key: float(v)}), h) for h in halves]) for v in options]
        paying = [(v, c) for v, c in scored if all(ci < bi * (1.0 - margin) for ci, bi in zip(c, best_cost))]
        if paying:
            value, best_cost = min(paying, key=lambda vc: sum(vc[1]))
            best = dict(best, **{key: value})
            record["changed"][key] = value
    record["cost_after"] = list(best_cost)
    return best, record


def stance_dynamics(
    stance: ReferenceStance, base: dict[str, Any], start: np.ndarray, lower: np.ndarray, upper: np.ndarray
) -> np.ndarray:
    """``ln (lam, w1_sq, w2_sq, zeta)`` that best predict one stance's force from its trunk signal.

    The initial state is fitted to the trunk (and the constraints) as live; only the dynamics see
    the force. Bounded least squares (``trf``) over the four values.
    """

    def residual(x: np.ndarray) -> np.ndarray:
        est = load_model(_fixed_values(base, x)).estimate(stance.stance)
        e = est.evaluate(stance.t_ref_s)
        return (e - stance.force_ref_per_kg) / (G * np.sqrt(len(e)))

    sol = scipy.optimize.least_squares(
        residual, np.clip(start, lower + 1e-3, upper - 1e-3), bounds=(lower, upper), max_nfev=60
    )
    return sol.x


def calibrate_msd(
    stances: Sequence[ReferenceStance], base: dict[str, Any], settings: CalibrationSettings
) -> dict[str, Any]:
    """The MSD parameters for these stances: the athlete's prior (mode ``prior``) or fixed dynamics.

    Mode ``prior`` (empirical Bayes): each stance's dynamics are fitted to its force (the initial
    state still from the trunk, as live); the prior's centre is their median, its spread their
    robust (MAD) spread, floored at 0.1; its weight, and whether the athlete's spread or the
    literature's is used, are chosen from a small grid by the mean stance RMSE of the *full*
    per-step fit on the calibration stances. Mode ``fixed``: the four dynamic parameters that
    minimise that RMSE with the per-step fit reduced to the initial state, searched with Powell's
    method (derivative-free: the objective is piecewise smooth in them). Either way the fit's
    cut-off and constraint weights are then refined (:func:`refine_fit_settings`).
    """
    subset = _spread(stances, settings.max_msd_stances)
    p = _with_defaults(base)
    lower, upper = _bounds_of(p)
    literature = np.log([ParameterPrior().lam, ParameterPrior().w1_sq, ParameterPrior().w2_sq, ParameterPrior().zeta])
    if settings.msd_mode == "fixed":
        start = np.clip(np.log([p[k] for k in _PRIOR_KEYS]), lower + 1e-3, upper - 1e-3)
        sol = scipy.optimize.minimize(
            lambda x: _mean_rmse(_fixed_values(base, x), subset),
            start,
            method="Powell",
            bounds=list(zip(lower, upper)),
            options={"maxfev": int(settings.max_evaluations), "xtol": 0.05, "ftol": 1e-3},
        )
        return _refined(_fixed_values(base, sol.x), subset, settings)
    per_stance = np.array([stance_dynamics(s, base, literature, lower, upper) for s in subset])
    centre = np.median(per_stance, axis=0)
    spread = np.maximum(1.4826 * np.median(np.abs(per_stance - centre), axis=0), 0.1)
    best: tuple[float, dict[str, Any]] | None = None
    for log_sd in (tuple(float(v) for v in spread), ParameterPrior().log_sd):
        for weight in (0.03, 0.1, 0.3, 1.0):
            v = dict(base, model="msd", fixed_dynamics=False, prior_weight=weight, prior_log_sd=log_sd)
            v.update({k: float(np.exp(centre[i])) for i, k in enumerate(_PRIOR_KEYS)})
            cost = _mean_rmse(v, subset)
            if best is None or cost < best[0]:
                best = (cost, v)
    assert best is not None
    return _refined(best[1], subset, settings)


def _refined(
    values: dict[str, Any], subset: Sequence[ReferenceStance], settings: CalibrationSettings
) -> dict[str, Any]:
    if settings.refine_margin is None:
        return values
    return refine_fit_settings(values, subset, settings.refine_margin)[0]


def calibrate_linear_transfer(
    stances: Sequence[ReferenceStance], base: dict[str, Any], settings: CalibrationSettings
) -> dict[str, Any]:
    """The linear_transfer parameters for these stances."""
    fit = fit_linear_transfer(
        [s.stance for s in stances],
        [(s.t_ref_s - s.stance.touchdown_s, s.force_ref_per_kg) for s in stances],
        half_taps=settings.half_taps,
        harmonics=settings.harmonics,
        ridge=settings.ridge,
        cutoff_hz=float(base.get("lt_cutoff_hz", 10.0)),
        grid_rate_hz=float(base.get("lt_grid_rate_hz", 250.0)),
    )
    return dict(
        base,
        model="linear_transfer",
        lt_coefficients=fit.coefficients,
        lt_half_taps=settings.half_taps,
        lt_harmonics=settings.harmonics,
        lt_step_ratio_nominal=float(np.clip(fit.step_ratio_nominal, 1.01, 20.0)),
    )


CALIBRATORS: dict[str, Callable[[Sequence[ReferenceStance], dict[str, Any], CalibrationSettings], dict[str, Any]]] = {
    "msd": calibrate_msd,
    "linear_transfer": calibrate_linear_transfer,
}


def _folds(groups: Sequence[Any], n_folds: int) -> list[np.ndarray]:
    """Test masks: one per group when there are several groups (up to ``n_folds``), else blocks."""
    g = np.asarray([str(x) for x in groups])
    distinct = list(dict.fromkeys(g))
    if len(distinct) >= 2:
        labels = np.array([distinct.index(x) % n_folds for x in g])
    else:
        labels = (np.arange(len(g)) * n_folds) // len(g)
    return [labels == k for k in range(n_folds) if np.any(labels == k) and not np.all(labels == k)]


def calibrate(
    stances: Sequence[ReferenceStance],
    groups: Sequence[Any] | None = None,
    settings: CalibrationSettings | None = None,
    base: dict[str, Any] | None = None,
    models: Sequence[str] = CALIBRATED_MODELS,
    log: Callable[[str], None] = lambda _m: None,
) -> CalibrationResult:
    """Calibrate the models on stances, cross-validate them, and choose one.

    Args:
        stances: calibration stances (trunk stance plus the reference force over its contact).
        groups: a label per stance (its bag or trial) for the cross-validation; None: blocks.
        settings: how to calibrate.
        base: ``load_estimator`` parameters to start from (body mass, bounds, cut-off ...).
        models: which of ``CALIBRATED_MODELS`` to calibrate.
        log: progress messages.

    Raises:
        CalibrationError: fewer stances than ``settings.min_stances``.
        SettingsError: an unknown model or invalid settings.
    """
    settings = settings or CalibrationSettings()
    base = dict(base or {})
    for m in models:
        if m not in CALIBRATED_MODELS:
            raise SettingsError(f"cannot calibrate model {m!r}; choose from {CALIBRATED_MODELS}")
    if len(stances) < settings.min_stances:
        raise CalibrationError(
            f"{len(stances)} stances have both the trunk signal and the reference force; at least "
            f"{settings.min_stances} are needed for a calibration"
        )
    groups = list(groups) if groups is not None else [0] * len(stances)
    result = CalibrationResult(
        params={}, chosen_model=models[0], n_stances=len(stances), groups=len(set(map(str, groups)))
    )
    uncal = dict(base, model="msd")
    fitted: dict[str, dict[str, Any]] = {}
    for m in models:
        log(f"calibrating {m} on {len(stances)} stances")
        fitted[m] = CALIBRATORS[m](stances, base, settings)
        result.train[m] = summarise(stances, fitted[m])
    if "msd" in fitted:
        start = _with_defaults(base)
        result.refined = {
            k: float(fitted["msd"][k]) for k in REFINED_KEYS if k in fitted["msd"] and fitted["msd"][k] != start[k]
        }
        if result.refined:
            log(f"msd fit settings changed by the calibration: {result.refined}")
    if settings.cv_folds >= 2:
        masks = _folds(groups, settings.cv_folds)
        pooled: dict[str, list[ReferenceStance]] = {}
        held: dict[str, list[tuple[dict[str, Any], list[ReferenceStance]]]] = {m: [] for m in models}
        for k, mask in enumerate(masks):
            train = [s for s, keep in zip(stances, mask) if not keep]
            test = [s for s, keep in zip(stances, mask) if keep]
            for m in models:
                log(f"cross-validation fold {k + 1}/{len(masks)}: {m}, {len(train)} stances in, {len(test)} out")
                held[m].append((CALIBRATORS[m](train, base, settings), test))
            pooled.setdefault("test", []).extend(test)
        for m in models:
            result.cv[m] = _pooled_summary(held[m])
        result.cv["uncalibrated msd"] = summarise(pooled["test"], uncal)
        score = {m: result.cv[m]["rmse_bw_median"] for m in models}
    else:
        score = {m: result.train[m]["rmse_bw_median"] for m in models}
    result.chosen_model = min(score, key=lambda m: score[m] if np.isfinite(score[m]) else np.inf)
    params: dict[str, Any] = {}
    for m in models:
        params.update({k: v for k, v in fitted[m].items() if k != "model"})
    params["model"] = result.chosen_model
    result.params = params
    if result.cv and not _beats(result.cv[result.chosen_model], result.cv["uncalibrated msd"]):
        # a calibration that predicts unseen stances worse than none is not written: the athlete keeps the
        # starting parameters (the event timing, calibrated apart, still applies)
        log(f"no calibrated model beat the uncalibrated msd on the held-out stances: {result.chosen_model} is not kept")
        result.kept_uncalibrated = True
        result.chosen_model = "msd"
        result.params = dict(uncal)
        result.refined = {}
    return result


def _beats(calibrated: dict[str, float], uncalibrated: dict[str, float]) -> bool:
    """Whether a calibrated model predicts held-out stances better than none: a lower median RMSE, no worse peak."""
    rmse, rmse0 = calibrated["rmse_bw_median"], uncalibrated["rmse_bw_median"]
    ap, ap0 = calibrated["active_peak_mape"], uncalibrated["active_peak_mape"]
    return bool(np.isfinite(rmse) and rmse < rmse0 and not (np.isfinite(ap) and np.isfinite(ap0) and ap > ap0))


def _pooled_summary(folds: list[tuple[dict[str, Any], list[ReferenceStance]]]) -> dict[str, float]:
    """Figures over every held-out stance, each scored by the calibration that did not see it."""
    return _figures(merge_scores([score_model("cv", load_model(values), test) for values, test in folds]))
