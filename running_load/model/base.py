"""What every load model shares: the estimate, the interface, the signal preparation, the registry entry.

A model module (``direct.py``, ``spring_mass.py``, ``msd_estimator.py``, ``linear_transfer.py``)
holds one algorithm behind :class:`LoadModel`, declares its parameters (:class:`ParamSpec`) and a
:class:`ModelEntry`, and :mod:`running_load.model.registry` lists the entries by name.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.errors import SettingsError
from running_load.parameters import ParamSpec
from running_load.signal.filters import FloatArray
from running_load.signal.stance import (
    PreparedStance,
    Stance,
    StanceFlag,
    check_saturation,
    check_stance_samples,
    prepare_stance,
)


@dataclass(frozen=True)
class StepEstimate:
    """A model's force estimate for one stance.

    Attributes:
        model: model name (``msd:constrained``, ``direct``, ...).
        touchdown_s: touch-down stamp (s, sensor time).
        toeoff_s: toe-off stamp (s, sensor time).
        step_time_s: the period of the impulse balance used (s; ``Stance.balance_period_s``), or None.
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

    @classmethod
    def without_trunk_model(
        cls,
        model: str,
        stance: Stance,
        step_time_s: float | None,
        t_rel_s: FloatArray,
        grf_per_kg: FloatArray,
        trunk_measured_mps2: FloatArray,
        params: dict[str, float],
        flags: StanceFlag,
        start: float,
        evaluate: Callable[[FloatArray], FloatArray] | None = None,
    ) -> StepEstimate:
        """The estimate of a model without a trunk prediction, on times from touch-down ``t_rel_s``.

        ``start`` is the ``time.perf_counter()`` at which the estimate began (for ``fit_time_s``);
        ``evaluate`` defaults to linear interpolation of the samples, zero outside the contact.
        """
        td = stance.touchdown_s
        return cls(
            model=model,
            touchdown_s=td,
            toeoff_s=stance.toeoff_s,
            step_time_s=step_time_s,
            t_s=td + t_rel_s,
            grf_per_kg=grf_per_kg,
            trunk_measured_mps2=trunk_measured_mps2,
            trunk_model_mps2=None,
            params=params,
            flags=flags,
            fit_time_s=time.perf_counter() - start,
            evaluate=evaluate if evaluate is not None else interp_evaluator(td, t_rel_s, grf_per_kg),
        )


class LoadModel(Protocol):
    """What every load model offers."""

    name: str

    def estimate(self, stance: Stance) -> StepEstimate:
        """Estimate the force of one stance (raises :class:`StanceInputError` on unusable input)."""


#: the settings of :class:`Preprocessing`, accepted by every model's builder
PREPROCESSING_KEYS: frozenset[str] = frozenset(
    {"cutoff_hz", "grid_rate_hz", "min_contact_s", "min_samples", "saturation_fraction_max"}
)


@dataclass
class Preprocessing:
    """Shared signal preparation and stance checks of every model.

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

    @classmethod
    def from_settings(cls, settings: Mapping[str, Any]) -> Preprocessing:
        """The preparation from a builder's settings (the :data:`PREPROCESSING_KEYS` among them)."""
        return cls(**{k: v for k, v in settings.items() if k in PREPROCESSING_KEYS})

    def check_samples(self, stance: Stance) -> None:
        """Raise a specific :class:`StanceInputError` for a stance the models cannot use."""
        check_stance_samples(stance, self.min_contact_s, int(self.min_samples))

    def check_saturation(self, stance: Stance) -> None:
        """Raise :class:`SaturatedSignalError` when too much of the stance sits at the sensor range."""
        check_saturation(stance, self.saturation_fraction_max)

    def prepare(self, stance: Stance) -> PreparedStance:
        """Check and prepare a stance (raises a specific :class:`StanceInputError`)."""
        self.check_samples(stance)
        self.check_saturation(stance)
        return prepare_stance(stance, self.cutoff_hz, self.grid_rate_hz)


# The evaluators are small classes, not closures, so that an estimate pickles (the reprocessing's
# fit processes send their steps back).


@dataclass(frozen=True)
class InterpEvaluator:
    """``evaluate`` of an estimate known at samples: linear in between, zero outside the contact."""

    touchdown_s: float
    t_rel_s: FloatArray
    values: FloatArray

    def __call__(self, t_abs: FloatArray) -> FloatArray:
        return np.interp(
            np.asarray(t_abs, dtype=float) - self.touchdown_s, self.t_rel_s, self.values, left=0.0, right=0.0
        )


def interp_evaluator(td: float, t_rel: FloatArray, values: FloatArray) -> Callable[[FloatArray], FloatArray]:
    """``evaluate`` of an estimate known at samples: linear in between, zero outside the contact."""
    return InterpEvaluator(td, t_rel, values)


class _ModelForce(Protocol):
    def grf_per_kg_at(self, t_from_touchdown_s: npt.ArrayLike) -> FloatArray: ...


@dataclass(frozen=True)
class ContactEvaluator:
    """``evaluate`` of a fitted model: its force from touch-down to toe-off, zero outside."""

    touchdown_s: float
    toeoff_s: float
    fit: _ModelForce

    def __call__(self, t_abs: FloatArray) -> FloatArray:
        t = np.asarray(t_abs, dtype=float)
        inside = (t >= self.touchdown_s) & (t <= self.toeoff_s)
        return np.where(inside, self.fit.grf_per_kg_at(t - self.touchdown_s), 0.0)


def flags_for(stance: Stance, uses_step_time: bool, step_time_s: float | None) -> StanceFlag:
    """The stance's flags, plus NO_STEP_TIME where the model needed a step time and had none."""
    flags = stance.flags
    if uses_step_time and step_time_s is None:
        flags |= StanceFlag.NO_STEP_TIME
    return flags


#: the parameters of the shared preparation, as the nodes and parameter files name them
PREPROCESSING_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("cutoff_hz", 10.0, "zero-phase low-pass of the trunk signal before fitting", 1.0, 100.0, unit="Hz"),
    ParamSpec("grid_rate_hz", 250.0, "rate of the model's uniform grid and of the grf output", 20.0, 2000.0, unit="Hz"),
)


def preprocessing_settings(p: Mapping[str, Any]) -> dict[str, Any]:
    """The builder settings of :data:`PREPROCESSING_PARAMS` from checked parameter values."""
    return {"cutoff_hz": p["cutoff_hz"], "grid_rate_hz": p["grid_rate_hz"]}


@dataclass(frozen=True)
class Variant:
    """One row of the validation's model table (:mod:`lab.validation.grf`).

    Attributes:
        label: the row's label.
        settings: the builder's settings.
        step_time: ``"next"``, ``"previous"`` or ``"half_stride"`` (see
            :func:`running_load.evaluation.reference_stances`).
    """

    label: str
    settings: Mapping[str, Any] = field(default_factory=dict)
    step_time: str = "next"


@dataclass(frozen=True)
class ModelEntry:
    """A model as the registry knows it.

    Attributes:
        name: the name that ``make_model``, the ``model`` parameter and the CLIs use.
        build: keyword settings -> model; raises :class:`SettingsError` for an invalid value.
        settings: the names ``build`` accepts (``make_model`` refuses the rest); default: the
            preparation's.
        params: the estimator parameters the model reads (names, defaults, ranges,
            descriptions); default: the preparation's.
        from_params: checked parameter values (every estimator parameter) -> ``build``'s settings;
            raises :class:`SettingsError` when they cannot build the model; default: the
            preparation's.
        check_params: consistency of a parameter set (min < max ...), run whichever model is
            chosen, so that a node refuses an inconsistent set at once; None: nothing to check.
        baseline: a comparison model (its validation rows come first).
        calibrated: the calibration (:mod:`running_load.calibration`) fits it per athlete.
        variants: its rows in the validation's model table.
        example_params: parameters that a working instance needs besides the defaults (the
            contract test builds every model with them).
    """

    name: str
    build: Callable[..., LoadModel]
    settings: frozenset[str] = PREPROCESSING_KEYS
    params: tuple[ParamSpec, ...] = PREPROCESSING_PARAMS
    from_params: Callable[[Mapping[str, Any]], dict[str, Any]] = preprocessing_settings
    check_params: Callable[[Mapping[str, Any]], None] | None = None
    baseline: bool = False
    calibrated: bool = False
    variants: tuple[Variant, ...] = ()
    example_params: Mapping[str, Any] = field(default_factory=dict)


__all__ = [
    "PREPROCESSING_KEYS",
    "PREPROCESSING_PARAMS",
    "LoadModel",
    "ModelEntry",
    "Preprocessing",
    "StepEstimate",
    "Variant",
    "flags_for",
    "interp_evaluator",
    "preprocessing_settings",
]
