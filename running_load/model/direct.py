"""``direct`` and ``direct_balanced``: the trunk taken as the whole body's centre of mass.

``direct`` is body mass times the low-pass filtered vertical trunk specific force;
``direct_balanced`` scales it per step so that its impulse balances body weight over the step
(``int GRF dt = M g T_step``): the baseline the MSD must beat.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.errors import StanceInputError
from running_load.model.base import ModelEntry, Preprocessing, StepEstimate, Variant, flags_for
from running_load.signal.stance import Stance


@dataclass
class DirectModel:
    """``direct`` and ``direct_balanced``.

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
        step = stance.balance_period_s
        if self.balance_impulse and step is not None:
            impulse = float(np.trapezoid(force, prep.t_s))
            if impulse <= 0:
                raise StanceInputError("trunk signal has no positive impulse over the stance; cannot balance it")
            force = force * (G * step / impulse)
        flags = flags_for(stance, self.balance_impulse, step)
        return StepEstimate.without_trunk_model(
            self.name, stance, step, prep.t_s, force, prep.f_vertical_mps2, {}, flags, start
        )


def _entry(balance_impulse: bool, *variants: Variant) -> ModelEntry:
    def build(**settings: Any) -> DirectModel:
        return DirectModel(balance_impulse=balance_impulse, preprocessing=Preprocessing.from_settings(settings))

    return ModelEntry(name=DirectModel(balance_impulse).name, build=build, baseline=True, variants=variants)


DIRECT = _entry(False, Variant("direct (10 Hz)"))
DIRECT_BALANCED = _entry(
    True, Variant("direct_balanced (10 Hz)"), Variant("direct_balanced (6 Hz)", {"cutoff_hz": 6.0})
)

__all__ = ["DIRECT", "DIRECT_BALANCED", "DirectModel"]
