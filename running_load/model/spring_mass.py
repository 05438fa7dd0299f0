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
from running_load.signal import FloatArray
from running_load.stance import Stance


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

        def per_kg(t_rel: FloatArray) -> FloatArray:
            t_rel = np.asarray(t_rel, dtype=float)
            inside = (t_rel >= 0) & (t_rel <= tc)
            return np.where(inside, fmax * np.sin(np.pi * np.clip(t_rel, 0, tc) / tc), 0.0)

        return StepEstimate.without_trunk_model(
            self.name, stance, step, prep.t_s, per_kg(prep.t_s), prep.f_vertical_mps2,
            {"peak_per_kg": float(fmax), "flight_time_s": float(tf)}, flags_for(stance, True, step), start,
            evaluate=lambda t_abs: per_kg(np.asarray(t_abs, dtype=float) - stance.touchdown_s),
        )


def _build(**settings: Any) -> SpringMassModel:
    return SpringMassModel(preprocessing=Preprocessing.from_settings(settings))


SPRING_MASS = ModelEntry(name="spring_mass", build=_build, baseline=True, variants=(Variant("spring_mass (Morin 2005)"),))

__all__ = ["SPRING_MASS", "SpringMassModel"]
