"""The load models by name, one line per model.

Read by ``make_model``, the configuration, the calibration and the validation.

Adding a model: write its module (the class behind :class:`~running_load.model.base.LoadModel`,
its :class:`~running_load.parameters.ParamSpec` list and its :class:`~running_load.model.base.ModelEntry`)
and add the entry to :data:`REGISTRY`; ``test/test_model_contract.py`` then runs it through the
contract every model keeps (``docs/architecture.md``).
"""

from __future__ import annotations

from typing import Any

from running_load.errors import SettingsError
from running_load.model.base import LoadModel, ModelEntry
from running_load.model.direct import DIRECT, DIRECT_BALANCED
from running_load.model.impact_impulse import CLARK_IMPULSE, MSD_IMPACT
from running_load.model.linear_transfer import LINEAR_TRANSFER
from running_load.model.msd_estimator import MSD
from running_load.model.segmented_legs import KS, KSAA, KSAS
from running_load.model.spring_mass import SPRING_MASS
from running_load.model.three_mass import THREE_MASS
from running_load.parameters import ParamSpec

#: every model, the default first
REGISTRY: tuple[ModelEntry, ...] = (
    MSD,
    DIRECT,
    DIRECT_BALANCED,
    SPRING_MASS,
    LINEAR_TRANSFER,
    THREE_MASS,
    CLARK_IMPULSE,
    MSD_IMPACT,
    KS,
    KSAS,
    KSAA,
)

MODELS: dict[str, ModelEntry] = {e.name: e for e in REGISTRY}
MODEL_NAMES: tuple[str, ...] = tuple(MODELS)
DEFAULT_MODEL: str = REGISTRY[0].name


def model_entry(name: str) -> ModelEntry:
    """The registry entry of a model (raises :class:`SettingsError` for an unknown name)."""
    try:
        return MODELS[name]
    except KeyError:
        raise SettingsError(f"unknown model {name!r}; choose one of {MODEL_NAMES}") from None


def make_model(name: str, **settings: Any) -> LoadModel:
    """Build a model by name.

    Args:
        name: one of ``MODEL_NAMES``.
        **settings: the entry's ``settings``: ``objective``, ``bounds`` (:class:`MsdBounds`),
            ``weights`` (:class:`ConstraintWeights`), ``prior``, ``n_starts``, ``grid_counts``,
            ``max_nfev``, ``fixed_dynamics`` for ``msd``; ``coefficients``, ``half_taps``,
            ``harmonics``, ``step_ratio_nominal``, ``balance_impulse`` for ``linear_transfer``;
            ``cutoff_hz``, ``grid_rate_hz``, ``min_contact_s``, ``min_samples``,
            ``saturation_fraction_max`` for all.

    Raises:
        SettingsError: unknown name or setting, or an invalid value.
    """
    entry = model_entry(name)
    unknown = set(settings) - entry.settings
    if unknown:
        raise SettingsError(f"model {name!r} has no setting(s) {sorted(unknown)}")
    return entry.build(**settings)


def model_params() -> tuple[ParamSpec, ...]:
    """Return every model's parameters, each name once, in registry order.

    A name shared by several models, such as ``cutoff_hz``, must be declared alike by each.
    """
    out: dict[str, ParamSpec] = {}
    for entry in REGISTRY:
        for spec in entry.params:
            if spec.name in out and out[spec.name] != spec:
                raise SettingsError(f"models declare parameter {spec.name!r} differently")
            out.setdefault(spec.name, spec)
    return tuple(out.values())


__all__ = ["DEFAULT_MODEL", "MODELS", "MODEL_NAMES", "REGISTRY", "make_model", "model_entry", "model_params"]
