"""One parameter of a node or a model: name, default, range, unit, text and tier, declared once (no ROS import).

Each parameter is declared beside the settings it belongs to: the detector's as the fields of
``DetectorSettings`` (:func:`param`), each model's in its module (read through
:mod:`running_load.model.registry`), the nodes' own in :mod:`running_load.pipeline.config`.
Everything else derives from the declaration: the settings' range checks, the nodes'
``ParameterDescriptor`` and ``--help``, ``config/params.yaml`` and ``docs/parameters.md``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from running_load.errors import SettingsError

#: the tiers, in the order the parameter file and the docs show them
USER = "user"  # what a user sets: the input's units and axes, the sensor site, body mass, model, speed
ADVANCED = "advanced"  # tuning of the algorithms; the defaults are the validated ones
CALIBRATION = "calibration"  # population values that calibrate_athlete replaces with the athlete's
TIERS = (USER, ADVANCED, CALIBRATION)
TIER_TITLES = {
    USER: "What you set",
    ADVANCED: "Advanced tuning (the defaults are the validated ones)",
    CALIBRATION: "Calibration (population values; calibrate_athlete writes the athlete's)",
}

_KIND_NAMES = {float: "a number", int: "an integer", str: "a string", bool: "true or false"}


@dataclass(frozen=True)
class ParamSpec:
    """One node parameter.

    Attributes:
        name: parameter name.
        default: default value (its Python type is the parameter's type).
        description: what it does, with its unit.
        low / high: inclusive range for numbers (None: unbounded).
        choices: allowed strings (None: any).
        read_only: a change needs a restart.
        zero_means_unset: 0 is also allowed, meaning "not known" (``body_mass_kg``).
        unit: the SI unit (``s``, ``Hz``, ``g``, ``kg`` ...; empty: none).
        tier: :data:`USER`, :data:`ADVANCED` or :data:`CALIBRATION`.
    """

    name: str
    default: Any
    description: str
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] | None = None
    read_only: bool = False
    zero_means_unset: bool = False
    unit: str = ""
    tier: str = ADVANCED

    def __post_init__(self) -> None:
        if self.tier not in TIERS:
            raise ValueError(f"{self.name}: tier must be one of {TIERS}, got {self.tier!r}")

    def range_text(self) -> str:
        """The values it takes with its unit.

        ``[low, high] unit`` (``or 0 (unknown)``), ``one of: a, b``, or the unit alone.
        """
        unit = f" {self.unit}" if self.unit else ""
        if self.low is not None:
            return f"[{self.low}, {self.high}]{unit}" + (" or 0 (unknown)" if self.zero_means_unset else "")
        return self.domain_text() or self.unit

    def domain_text(self) -> str:
        """The values it takes, as the docs print them.

        ``[low, high]`` (``or 0 (unknown)``), ``one of: a, b``, or ``""``.
        """
        if self.low is not None:
            return f"[{self.low}, {self.high}]" + (" or 0 (unknown)" if self.zero_means_unset else "")
        if self.choices:
            return "one of: " + ", ".join(map(str, self.choices))
        return ""

    def check(self, value: Any) -> Any:
        """Return the value if valid, else raise :class:`SettingsError` naming it."""
        kind = type(self.default)
        if kind is tuple:
            if value is None:
                return self.default
            if not isinstance(value, (str, bytes)) and hasattr(value, "__len__"):
                value = list(value)  # rclpy hands DOUBLE_ARRAY values over as array.array
            if not isinstance(value, list) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value
            ):
                raise SettingsError(f"{self.name} must be a list of finite numbers, got {str(value)[:80]!r}")
            return tuple(float(v) for v in value)
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
            raise SettingsError(f"{self.name} must be {_KIND_NAMES.get(kind, kind.__name__)}, got {value!r}")
        if kind in (int, float):
            if not math.isfinite(value):
                raise SettingsError(f"{self.name} must be finite, got {value!r}")
            if self.zero_means_unset and value == 0:
                return value
            if self.low is not None and value < self.low or self.high is not None and value > self.high:
                unset = " (0: unknown)" if self.zero_means_unset else ""
                raise SettingsError(f"{self.name}={value!r} is outside [{self.low}, {self.high}]{unset}")
        if self.choices is not None and value not in self.choices:
            raise SettingsError(f"{self.name} must be one of {self.choices}, got {value!r}")
        return value


def param(
    default: Any,
    description: str,
    low: float | None = None,
    high: float | None = None,
    *,
    choices: tuple[str, ...] | None = None,
    unit: str = "",
    tier: str = ADVANCED,
    read_only: bool = False,
) -> Any:
    """A settings dataclass field that is a parameter: its default, and its :class:`ParamSpec` as the field's metadata.

    The spec's name is the field's (:func:`specs_of`); :func:`check_fields` checks an instance against it.
    """
    spec = ParamSpec("", default, description, low, high, choices, read_only, unit=unit, tier=tier)
    return dataclasses.field(default=default, metadata={"spec": spec})


def specs_of(cls: type) -> tuple[ParamSpec, ...]:
    """The parameters that a settings dataclass declares with :func:`param`, in field order, named as its fields."""
    return tuple(
        dataclasses.replace(f.metadata["spec"], name=f.name) for f in dataclasses.fields(cls) if "spec" in f.metadata
    )


def check_fields(obj: Any) -> None:
    """Check every :func:`param` field of a settings instance against its spec; raises :class:`SettingsError`."""
    for spec in specs_of(type(obj)):
        spec.check(getattr(obj, spec.name))


__all__ = ["ADVANCED", "CALIBRATION", "TIERS", "TIER_TITLES", "USER", "ParamSpec", "check_fields", "param", "specs_of"]


#: the athlete's leg length, one parameter for the leg stiffness (``running_load.features.step_metrics``) and
#: the segmented-leg models' segment lengths (``running_load.model.segmented_legs``)
LEG_LENGTH_SPEC = ParamSpec(
    "leg_length_m",
    0.0,
    "standing leg length, great trochanter to the ground: the leg stiffness and the segmented-leg "
    "models ks, ksas, ksaa (segment lengths by Winter's ratios; required by them); 0 = unknown",
    0.4,
    1.4,
    zero_means_unset=True,
    unit="m",
    tier=USER,
)
