"""Exceptions raised by the core.

Every exception raised on bad input derives from :class:`RunningLoadError`, and the input-related
ones also from :class:`ValueError`, so callers may catch either. Messages name the bad value.
"""


class RunningLoadError(Exception):
    """Base class of every exception raised by running_load."""


class SettingsError(RunningLoadError, ValueError):
    """An algorithm setting is out of range, not finite or inconsistent with another one."""


class StanceInputError(RunningLoadError, ValueError):
    """The samples handed to a model or fitter cannot describe a stance."""


class NonFiniteInputError(StanceInputError):
    """The stance holds NaN or infinite samples."""


class TooFewSamplesError(StanceInputError):
    """The stance has fewer samples than the model can resolve."""


class StanceTooShortError(StanceInputError):
    """The stance lasts less than the shortest contact the model accepts."""


class ConstantSignalError(StanceInputError):
    """The trunk signal does not vary over the stance (sensor stuck or disconnected)."""


class SaturatedSignalError(StanceInputError):
    """Too much of the stance sits at the sensor's range limit to be fitted."""


class FitError(RunningLoadError):
    """The optimiser failed to produce a finite fit for a valid stance."""


class DataFormatError(RunningLoadError, ValueError):
    """A data file does not have the documented layout."""


class CalibrationError(RunningLoadError):
    """The calibration data cannot calibrate (too few stances, no overlap, no contacts)."""
