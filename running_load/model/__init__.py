"""Load models: the two-mass MSD model, its fitter and the baselines, by name (no ROS import)."""

from running_load.model.base import LoadModel, ModelEntry, Preprocessing, StepEstimate
from running_load.model.fitting import ConstraintWeights, MsdBounds, MsdFitter, ParameterPrior
from running_load.model.msd import MsdParameters, simulate
from running_load.model.registry import MODEL_NAMES, REGISTRY, make_model, model_entry

__all__ = [
    "MODEL_NAMES",
    "REGISTRY",
    "ConstraintWeights",
    "LoadModel",
    "ModelEntry",
    "MsdBounds",
    "MsdFitter",
    "MsdParameters",
    "ParameterPrior",
    "Preprocessing",
    "StepEstimate",
    "make_model",
    "model_entry",
    "simulate",
]
