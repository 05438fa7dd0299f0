"""The segmented-leg models behind the load-model interface: ``ks``, ``ksas`` and ``ksaa`` in the registry."""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.errors import SettingsError, StanceInputError
from running_load.model.base import (
    PREPROCESSING_KEYS,
    PREPROCESSING_PARAMS,
    ModelEntry,
    Preprocessing,
    StepEstimate,
    flags_for,
    interp_evaluator,
    preprocessing_settings,
)
from running_load.parameters import LEG_LENGTH_SPEC
from running_load.signal.stance import Stance, StanceFlag
from running_load.model.segmented_legs.fits import NOMINAL_MASS_KG, fit_trunk
from running_load.model.segmented_legs.mechanics import SEGMENTS, HuntCrossley

# --------------------------------------------------------------------------------------------
# the registry models: ``ks``, ``ksas``, ``ksaa`` from the trunk signal alone

#: ``ksaa``'s ground from a trunk IMU: the median of the intermediate fits (contact free) over the
#: six Hamner runners' sampled stances (``lab/results/validation.md``, segmented legs; there each
#: runner is scored with the other five runners' median)
POPULATION_CONTACT = HuntCrossley(stiffness=1.75e5, damping_spm=0.42)

#: the leg length of a model built in Python without one (m); from parameters (the nodes, the
#: offline tools) ``leg_length_m`` is required: a model of the wrong leg gives the wrong force
DEFAULT_LEG_LENGTH_M = 0.90


@dataclass
class SegmentedLegModel:
    """``ks``, ``ksas``, ``ksaa`` fitted to one stance's trunk signal (:func:`fit_trunk`).

    Offline models: a fit is far too slow for a live step (the README's model table). A
    simulation that collapses before toe-off keeps its estimate (zero after the collapse) and is
    flagged FIT_FAILED.
    """

    kind: str
    leg_length_m: float = DEFAULT_LEG_LENGTH_M
    max_nfev: int = 20
    contact: HuntCrossley = POPULATION_CONTACT
    preprocessing: Preprocessing = field(default_factory=Preprocessing)

    def __post_init__(self) -> None:
        if self.kind not in SEGMENTS:
            raise SettingsError(f"segmented-leg model must be one of {sorted(SEGMENTS)}, got {self.kind!r}")
        if not (LEG_LENGTH_SPEC.low <= float(self.leg_length_m) <= LEG_LENGTH_SPEC.high):
            raise SettingsError(
                f"leg_length_m must be within [{LEG_LENGTH_SPEC.low}, {LEG_LENGTH_SPEC.high}] m, got"
                f" {self.leg_length_m!r}"
            )
        if int(self.max_nfev) < 1:
            raise SettingsError(f"max_nfev must be >= 1, got {self.max_nfev!r}")

    @property
    def name(self) -> str:
        return self.kind

    def estimate(self, stance: Stance) -> StepEstimate:
        start = time.perf_counter()
        prep = self.preprocessing.prepare(stance)
        step = stance.balance_period_s
        res = fit_trunk(
            self.kind,
            prep.t_s,
            prep.f_vertical_mps2,
            prep.contact_time_s,
            step,
            float(self.leg_length_m),
            contact=self.contact,
            max_nfev=int(self.max_nfev),
        )
        per_kg = res.vertical_grf_n(prep.t_s) / NOMINAL_MASS_KG
        if not np.all(np.isfinite(per_kg)):
            raise StanceInputError(f"{self.kind}: the simulation of this stance diverged")
        tr = res.trajectory
        trunk = np.interp(prep.t_s, tr.t_s, tr.hip_acc_mps2[:, 1] + G)
        flags = flags_for(stance, True, step)
        if res.covered_fraction < 1.0 - 1e-6:
            flags |= StanceFlag.FIT_FAILED
        td = stance.touchdown_s
        params = dict(res.params) | {"covered_fraction": res.covered_fraction}
        return StepEstimate(
            model=self.kind,
            touchdown_s=td,
            toeoff_s=stance.toeoff_s,
            step_time_s=step,
            t_s=td + prep.t_s,
            grf_per_kg=per_kg,
            trunk_measured_mps2=prep.f_vertical_mps2,
            trunk_model_mps2=trunk,
            params=params,
            flags=flags,
            fit_time_s=time.perf_counter() - start,
            evaluate=interp_evaluator(td, prep.t_s, per_kg),
        )


def _entry(kind: str) -> ModelEntry:
    def build(**settings: Any) -> SegmentedLegModel:
        extra = {k: settings[k] for k in ("leg_length_m", "max_nfev") if k in settings}
        return SegmentedLegModel(kind, preprocessing=Preprocessing.from_settings(settings), **extra)

    def from_params(p: Mapping[str, Any]) -> dict[str, Any]:
        # leg_length_m is the runner's (running_load.pipeline.config.RUNNER_PARAMS), shared with the leg stiffness
        if not p.get("leg_length_m", 0.0) > 0:
            raise SettingsError(
                f"model {kind} needs leg_length_m (the athlete's leg length, great trochanter to the ground, m)"
            )
        return preprocessing_settings(p) | {"leg_length_m": p["leg_length_m"]}

    return ModelEntry(
        name=kind,
        build=build,
        settings=PREPROCESSING_KEYS | {"leg_length_m", "max_nfev"},
        params=PREPROCESSING_PARAMS,
        from_params=from_params,
        example_params={"leg_length_m": DEFAULT_LEG_LENGTH_M},
    )


KS, KSAS, KSAA = _entry("ks"), _entry("ksas"), _entry("ksaa")
