"""``spring_mass``: the spring-mass / half-sine estimate of Morin et al. (2005).

From contact and flight time only: ``F(t) = F_max sin(pi t / t_c)`` with
``F_max = M g (pi/2)(t_f/t_c + 1)``, ``t_f = T_step - t_c``; its impulse is ``M g T_step`` by
construction.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.errors import StanceInputError
from running_load.model.base import ModelEntry, Preprocessing, StepEstimate, Variant, flags_for
from running_load.signal.filters import FloatArray
from running_load.signal.stance import Stance


@dataclass
class SpringMassModel:
    """``spring_mass``: a half-sine whose peak follows Morin et al. (2005).

    Without a step time the flight time is unknown and a ``StanceInputError`` is raised.
    """

    preprocessing: Preprocessing = field(default_factory=Preprocessing)
    name: str = "spring_mass"

    def estimate(self, stance: Stance) -> StepEstimate:
        start = time.perf_counter()
        prep = self.preprocessing.prepare(stance)
        step = stance.balance_period_s
        if step is None:
            raise StanceInputError("spring_mass needs the step time (flight time) of the stance; none is known")
        tc = prep.contact_time_s
        tf = step - tc
        fmax = G * 0.5 * np.pi * (tf / tc + 1.0)
        sine = HalfSine(stance.touchdown_s, tc, fmax)
        return StepEstimate.without_trunk_model(
            self.name,
            stance,
            step,
            prep.t_s,
            sine.per_kg(prep.t_s),
            prep.f_vertical_mps2,
            {"peak_per_kg": float(fmax), "flight_time_s": float(tf)},
            flags_for(stance, True, step),
            start,
            evaluate=sine,
        )


@dataclass(frozen=True)
class HalfSine:
    """The half-sine force (N/kg) of a contact; called with stamps it is the estimate's ``evaluate``."""

    touchdown_s: float
    contact_s: float
    peak_per_kg: float

    def per_kg(self, t_rel: FloatArray) -> FloatArray:
        """The force at times from touch-down."""
        t_rel = np.asarray(t_rel, dtype=float)
        inside = (t_rel >= 0) & (t_rel <= self.contact_s)
        return np.where(
            inside, self.peak_per_kg * np.sin(np.pi * np.clip(t_rel, 0, self.contact_s) / self.contact_s), 0.0
        )

    def __call__(self, t_abs: FloatArray) -> FloatArray:
        return self.per_kg(np.asarray(t_abs, dtype=float) - self.touchdown_s)


def _build(**settings: Any) -> SpringMassModel:
    return SpringMassModel(preprocessing=Preprocessing.from_settings(settings))


SPRING_MASS = ModelEntry(
    name="spring_mass", build=_build, baseline=True, variants=(Variant("spring_mass (Morin 2005)"),)
)

__all__ = ["SPRING_MASS", "SpringMassModel"]
