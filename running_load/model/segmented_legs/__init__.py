"""Segmented-leg running models: knee spring (KS), knee + ankle springs (KSAS), knee spring + ankle actuator (KSAA).

* :mod:`.mechanics`: the chains' equations of motion (compiled), their integration, the spring-mass model;
* :mod:`.fits`: a stance fitted to the hip trajectory of markers, or to a trunk IMU's signal;
* :mod:`.model`: ``ks``, ``ksas`` and ``ksaa`` behind the load-model interface (the registry's entries).
"""

from running_load.model.segmented_legs.fits import (
    FitResult,
    MarkerStance,
    TrunkObjective,
    fit_batched,
    fit_markers,
    fit_trunk,
    touchdown_state,
)
from running_load.model.segmented_legs.mechanics import (
    DEMPSTER,
    JOINTS,
    LEG_RATIOS,
    SEGMENTS,
    Dynamics,
    HuntCrossley,
    LegChain,
    Trajectory,
    simulate,
    simulate_sm,
)
from running_load.model.segmented_legs.model import (
    DEFAULT_LEG_LENGTH_M,
    KS,
    KSAA,
    KSAS,
    POPULATION_CONTACT,
    SegmentedLegModel,
)

__all__ = [
    "KS",
    "KSAA",
    "KSAS",
    "DEFAULT_LEG_LENGTH_M",
    "POPULATION_CONTACT",
    "SegmentedLegModel",
    "DEMPSTER",
    "JOINTS",
    "LEG_RATIOS",
    "SEGMENTS",
    "Dynamics",
    "FitResult",
    "HuntCrossley",
    "LegChain",
    "MarkerStance",
    "Trajectory",
    "TrunkObjective",
    "fit_batched",
    "fit_markers",
    "fit_trunk",
    "simulate",
    "simulate_sm",
    "touchdown_state",
]
