"""Load models: the two-mass MSD model, its fitter and the baselines (no ROS import)."""

from running_load.model.estimators import MODEL_NAMES, LoadModel, StepEstimate, make_model
from running_load.model.fitting import ConstraintWeights, MsdBounds, MsdFitter, ParameterPrior
from running_load.model.msd import MsdParameters, simulate

__all__ = [
    "MODEL_NAMES",
    "ConstraintWeights",
    "LoadModel",
    "MsdBounds",
    "MsdFitter",
    "MsdParameters",
    "ParameterPrior",
    "StepEstimate",
    "make_model",
    "simulate",
]
