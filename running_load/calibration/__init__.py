"""Per-athlete calibration from a force-plate session: the models, the event timing, the athlete file.

* :mod:`.data`: the detector's stances of a bag paired with the force's contacts;
* :mod:`.models`: the MSD fit's prior (or fixed dynamics) and ``linear_transfer``, cross-validated;
* :mod:`.timing`: the athlete's touch-down and toe-off offsets;
* :mod:`.athlete_file`: the result as a parameter file of both nodes, with its provenance.
"""

from running_load.calibration.athlete_file import calibration_yaml
from running_load.calibration.data import stances_from_bag
from running_load.calibration.models import (
    CALIBRATED_MODELS,
    CALIBRATORS,
    REFINED_KEYS,
    CalibrationResult,
    CalibrationSettings,
    calibrate,
    calibrate_linear_transfer,
    calibrate_msd,
    refine_fit_settings,
    summarise,
)
from running_load.calibration.timing import (
    MIN_RHYTHM_SPAN_S,
    TIMING_WINDOW_S,
    TimingCalibration,
    calibrate_timing,
    paired_differences,
    paired_rhythms,
    timing_from_differences,
)
from running_load.errors import CalibrationError

__all__ = [
    "CALIBRATED_MODELS",
    "CALIBRATORS",
    "MIN_RHYTHM_SPAN_S",
    "REFINED_KEYS",
    "TIMING_WINDOW_S",
    "CalibrationError",
    "CalibrationResult",
    "CalibrationSettings",
    "TimingCalibration",
    "calibrate",
    "calibrate_linear_transfer",
    "calibrate_msd",
    "calibrate_timing",
    "calibration_yaml",
    "paired_differences",
    "paired_rhythms",
    "refine_fit_settings",
    "stances_from_bag",
    "summarise",
    "timing_from_differences",
]
