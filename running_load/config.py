"""The parameters of both nodes, in one catalogue (no ROS import).

The nodes build their ``ParameterDescriptor`` from it, ``config/params.yaml`` documents it, and the
offline tools read the same YAML, so a parameter file means the same thing live and offline.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import yaml

from running_load.errors import SettingsError
from running_load.model import ConstraintWeights, MsdBounds, ParameterPrior, make_model
from running_load.model.estimators import MODEL_NAMES, LoadModel
from running_load.segmentation import DetectorSettings

#: a runner's plausible body mass (kg): the one limit of body_mass_kg and of every --body-mass-kg
BODY_MASS_RANGE_KG = (20.0, 300.0)
_KIND_NAMES = {float: "a number", int: "an integer", str: "a string", bool: "true or false"}
AXES = ("auto", "x", "-x", "y", "-y", "z", "-z")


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
    """

    name: str
    default: Any
    description: str
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] | None = None
    read_only: bool = False
    zero_means_unset: bool = False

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


_D = DetectorSettings()
DETECTOR_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("accel_units", _D.accel_units, "auto: detect g at start and convert (warning); mps2: REP-145, refuse g; g: convert", choices=("auto", "mps2", "g")),
    ParamSpec("accel_range_g", _D.accel_range_g, "sensor range (g); samples within 1 % of it mark the stance CLIPPED", 1.0, 200.0),
    ParamSpec("use_orientation", _D.use_orientation, "take the vertical from the Imu orientation (when its covariance is reported) instead of the signal"),
    ParamSpec("vertical_axis", _D.vertical_axis, "auto: gravity estimated from the signal; or the sensor axis along the trunk", choices=AXES),
    ParamSpec("ap_axis", _D.ap_axis, "auto: principal horizontal axis, signed by braking; or the sensor axis pointing forward", choices=AXES),
    ParamSpec("event_method", _D.event_method, "ap_extrema: events from the AP signal; vertical_levels: from vertical crossings", choices=("ap_extrema", "vertical_levels")),
    ParamSpec("warmup_s", _D.warmup_s, "samples used to learn units, rate, gravity and levels (s)", 0.2, 10.0),
    ParamSpec("gravity_tau_s", _D.gravity_tau_s, "time constant of the gravity estimate (s)", 0.5, 60.0),
    ParamSpec("detect_cutoff_hz", _D.detect_cutoff_hz, "causal low-pass for detection (Hz)", 2.0, 100.0),
    ParamSpec("event_cutoff_hz", _D.event_cutoff_hz, "zero-phase low-pass for event timing (Hz)", 2.0, 100.0),
    ParamSpec("on_fraction", _D.on_fraction, "hysteresis ON level, fraction of the flight-to-peak range", 0.01, 0.99),
    ParamSpec("off_fraction", _D.off_fraction, "hysteresis OFF level, fraction of the range (< on_fraction)", 0.01, 0.99),
    ParamSpec("min_contact_s", _D.min_contact_s, "shortest plausible contact (s)", 0.02, 1.0),
    ParamSpec("max_contact_s", _D.max_contact_s, "longest plausible contact (s)", 0.05, 2.0),
    ParamSpec("min_step_s", _D.min_step_s, "shortest step, also the refractory time (s)", 0.05, 2.0),
    ParamSpec("max_step_s", _D.max_step_s, "longest step that still gives a step time (s)", 0.1, 5.0),
    ParamSpec("min_range_g", _D.min_range_g, "smallest flight-to-peak range that counts as running (g)", 0.05, 10.0),
    ParamSpec("reorder_window_s", _D.reorder_window_s, "samples this late are still put in order (s); adds as much latency", 0.0, 0.5),
    ParamSpec("time_jump_reset_s", _D.time_jump_reset_s, "a stamp this much older than the newest resets the detector (s)", 0.01, 60.0),
)

_W, _P, _B = ConstraintWeights(), ParameterPrior(), MsdBounds()
ESTIMATOR_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("model", "msd", "load model", choices=MODEL_NAMES),
    ParamSpec("objective", "constrained", "msd objective: constrained (physics added) or seed (the paper's)", choices=("constrained", "seed")),
    ParamSpec(
        "body_mass_kg", 0.0, "runner's mass (kg) for newtons; 0 = unknown: only N/kg and BW are published",
        *BODY_MASS_RANGE_KG, zero_means_unset=True,
    ),
    ParamSpec("cutoff_hz", 10.0, "zero-phase low-pass of the trunk signal before fitting (Hz)", 1.0, 100.0),
    ParamSpec("grid_rate_hz", 250.0, "rate of the model's uniform grid and of the grf output (Hz)", 20.0, 2000.0),
    ParamSpec("n_starts", 1, "grid points refined by the local fit", 1, 20),
    ParamSpec("max_nfev", 12, "evaluation budget of each local fit: bounds a step's worst-case fit time", 4, 200),
    ParamSpec("impulse_weight", _W.impulse, "weight of the impulse balance (constrained)", 0.0, 1000.0),
    ParamSpec("edges_weight", _W.edges, "weight of zero force at touch-down and toe-off (constrained)", 0.0, 1000.0),
    ParamSpec("nonnegativity_weight", _W.nonnegativity, "weight of negative force while searching (constrained)", 0.0, 1000.0),
    ParamSpec("nonnegativity_final_weight", _W.nonnegativity_final, "weight of negative force in the final solve (constrained)", 0.0, 10000.0),
    ParamSpec("prior_weight", _P.weight, "weight of the prior on the dynamic parameters (0: none)", 0.0, 100.0),
    ParamSpec("prior_lam", _P.lam, "prior centre of m1/m2 (literature default; calibrate_athlete sets the athlete's)", 0.01, 1000.0),
    ParamSpec("prior_w1_sq", _P.w1_sq, "prior centre of k1/m1 (s^-2)", 1.0, 1e6),
    ParamSpec("prior_w2_sq", _P.w2_sq, "prior centre of k2/m2 (s^-2)", 1.0, 1e7),
    ParamSpec("prior_zeta", _P.zeta, "prior centre of the damping ratio", 0.001, 100.0),
    ParamSpec("prior_log_sd", _P.log_sd, "prior spread of (lam, w1_sq, w2_sq, zeta) in natural-log units (4 values > 0)"),
    ParamSpec("fixed_dynamics", False, "msd: use the prior centre as the dynamics and fit the initial state only (linear, fast)"),
    ParamSpec("lam_min", _B.lam[0], "lower bound of m1/m2", 0.01, 1000.0),
    ParamSpec("lam_max", _B.lam[1], "upper bound of m1/m2", 0.01, 1000.0),
    ParamSpec("w1_sq_min", _B.w1_sq[0], "lower bound of k1/m1 (s^-2)", 1.0, 1e6),
    ParamSpec("w1_sq_max", _B.w1_sq[1], "upper bound of k1/m1 (s^-2)", 1.0, 1e6),
    ParamSpec("w2_sq_min", _B.w2_sq[0], "lower bound of k2/m2 (s^-2)", 1.0, 1e7),
    ParamSpec("w2_sq_max", _B.w2_sq[1], "upper bound of k2/m2 (s^-2)", 1.0, 1e7),
    ParamSpec("zeta_min", _B.zeta[0], "lower bound of the damping ratio", 0.001, 100.0),
    ParamSpec("zeta_max", _B.zeta[1], "upper bound of the damping ratio", 0.001, 100.0),
    ParamSpec("lt_coefficients", (), "linear_transfer: coefficients from calibrate_athlete (empty: not calibrated)"),
    ParamSpec("lt_half_taps", 10, "linear_transfer: FIR taps on each side of a sample", 0, 200),
    ParamSpec("lt_harmonics", 6, "linear_transfer: sine harmonics of the stance shape", 0, 50),
    ParamSpec("lt_step_ratio_nominal", 2.5, "linear_transfer: step time over contact time when no step time is known", 1.01, 20.0),
    ParamSpec("lt_balance_impulse", False, "linear_transfer: rescale each step so its impulse balances body weight"),
    ParamSpec("lt_cutoff_hz", 10.0, "linear_transfer: zero-phase low-pass of the trunk signal (Hz)", 1.0, 100.0),
    ParamSpec("lt_grid_rate_hz", 250.0, "linear_transfer: rate the coefficients were fitted at (Hz)", 20.0, 2000.0),
    ParamSpec(
        "calibration_body_mass_kg", 0.0, "body mass at calibration (kg); 0: not a calibration file",
        *BODY_MASS_RANGE_KG, zero_means_unset=True,
    ),
    ParamSpec("calibration_provenance", "", "calibrate_athlete's record: inputs, stance count, date, cross-validated metrics (JSON)"),
)


def _checked(specs: tuple[ParamSpec, ...], values: dict[str, Any]) -> dict[str, Any]:
    by_name = {s.name: s for s in specs}
    out = {s.name: s.default for s in specs}
    for k, v in values.items():
        if k not in by_name:
            raise SettingsError(f"unknown parameter {k!r}")
        out[k] = by_name[k].check(v)
    return out


def detector_settings(values: dict[str, Any]) -> DetectorSettings:
    """Detector settings from parameters (defaults for the missing ones); raises SettingsError."""
    p = _checked(DETECTOR_PARAMS, values)
    names = {f.name for f in fields(DetectorSettings)}
    return DetectorSettings(**{k: v for k, v in p.items() if k in names})


def load_model(values: dict[str, Any]) -> LoadModel:
    """The load model from parameters; raises SettingsError (also for inconsistent pairs)."""
    p = _checked(ESTIMATOR_PARAMS, values)
    for name in ("lam", "w1_sq", "w2_sq", "zeta"):
        lo, hi = p[f"{name}_min"], p[f"{name}_max"]
        if lo >= hi:
            raise SettingsError(f"{name}_min={lo} must be < {name}_max={hi}")
    settings: dict[str, Any] = {"cutoff_hz": p["cutoff_hz"], "grid_rate_hz": p["grid_rate_hz"]}
    if p["model"] == "linear_transfer":
        if not p["lt_coefficients"]:
            raise SettingsError("model linear_transfer needs lt_coefficients: load an athlete file from calibrate_athlete")
        settings = {
            "coefficients": p["lt_coefficients"],
            "half_taps": p["lt_half_taps"],
            "harmonics": p["lt_harmonics"],
            "step_ratio_nominal": p["lt_step_ratio_nominal"],
            "balance_impulse": p["lt_balance_impulse"],
            "cutoff_hz": p["lt_cutoff_hz"],
            "grid_rate_hz": p["lt_grid_rate_hz"],
        }
    if p["model"] == "msd":
        settings.update(
            objective=p["objective"],
            n_starts=p["n_starts"],
            max_nfev=p["max_nfev"],
            weights=ConstraintWeights(
                impulse=p["impulse_weight"],
                edges=p["edges_weight"],
                nonnegativity=p["nonnegativity_weight"],
                nonnegativity_final=p["nonnegativity_final_weight"],
            ),
            prior=ParameterPrior(
                lam=p["prior_lam"], w1_sq=p["prior_w1_sq"], w2_sq=p["prior_w2_sq"], zeta=p["prior_zeta"],
                log_sd=p["prior_log_sd"], weight=p["prior_weight"],
            ),
            fixed_dynamics=p["fixed_dynamics"],
            bounds=MsdBounds(
                lam=(p["lam_min"], p["lam_max"]),
                w1_sq=(p["w1_sq_min"], p["w1_sq_max"]),
                w2_sq=(p["w2_sq_min"], p["w2_sq_max"]),
                zeta=(p["zeta_min"], p["zeta_max"]),
            ),
        )
    return make_model(p["model"], **settings)


def calibration_warnings(values: dict[str, Any]) -> list[str]:
    """What does not fit between a calibration's parameters and their use (empty: all consistent).

    A calibration describes one athlete at one body mass; a different ``body_mass_kg`` at use
    time means another athlete, or the same one weeks later, and the newtons scale with it.

    Raises:
        SettingsError: a calibration file (it carries ``calibration_provenance``) without its
            body mass.
    """
    p = _checked(ESTIMATOR_PARAMS, values)
    if not p["calibration_provenance"]:
        return []
    cal = p["calibration_body_mass_kg"]
    if cal <= 0:
        raise SettingsError("calibration file has no calibration_body_mass_kg: it cannot be trusted for this athlete")
    use = p["body_mass_kg"]
    if use <= 0:
        return [f"body_mass_kg is not set; the calibration was made at {cal:.1f} kg"]
    if abs(use - cal) > 0.02 * cal:
        return [
            f"body_mass_kg {use:.1f} kg differs from the calibration's {cal:.1f} kg by "
            f"{100 * (use - cal) / cal:+.1f} %: another athlete, or a recalibration is due"
        ]
    return []


def check_body_mass(value: float | None) -> float | None:
    """A body mass given on a command line: the kg, or None for unknown (None or 0).

    Raises:
        SettingsError: outside :data:`BODY_MASS_RANGE_KG`, with the same message as the parameter's.
    """
    if value is None:
        return None
    return body_mass({"body_mass_kg": float(value)})


def body_mass(values: dict[str, Any]) -> float | None:
    """``body_mass_kg`` or None when unknown (0)."""
    m = _checked(ESTIMATOR_PARAMS, {k: v for k, v in values.items() if k == "body_mass_kg"})["body_mass_kg"]
    return float(m) if m > 0 else None


def read_params_file(path: str | Path) -> dict[str, dict[str, Any]]:
    """Read a ROS 2 parameter YAML: ``{node_name_or_/**: {ros__parameters: {...}}}``.

    Returns ``{"stance_detector": {...}, "load_estimator": {...}}``, wildcard entries applied to
    both; a key that no node declares raises :class:`SettingsError` naming it.
    """
    try:
        data = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise SettingsError(f"cannot read parameter file {path}: {exc}") from exc
    if not isinstance(data, dict):
        raise SettingsError(f"parameter file {path} must map node names to ros__parameters")
    out: dict[str, dict[str, Any]] = {"stance_detector": {}, "load_estimator": {}}
    known = {"stance_detector": {s.name for s in DETECTOR_PARAMS}, "load_estimator": {s.name for s in ESTIMATOR_PARAMS}}
    from running_load.nodes_catalogue import DETECTOR_NODE_PARAMS, NODE_PARAMS

    ros_builtin = {"use_sim_time", "provenance"} | {s.name for s in NODE_PARAMS + DETECTOR_NODE_PARAMS}
    for node_key, body in data.items():
        name = str(node_key).strip("/").split("/")[-1]
        if body is None:
            continue
        if not isinstance(body, dict) or "ros__parameters" not in body:
            found = ", ".join(repr(str(k)) for k in body) if isinstance(body, dict) else repr(body)[:40]
            raise SettingsError(
                f"parameter file {path}: {node_key!r} has no 'ros__parameters' key (found {found}): "
                "nothing of it would be applied"
            )
        params = body["ros__parameters"] or {}
        if not isinstance(params, dict):
            raise SettingsError(f"parameter file {path}: {node_key!r}: ros__parameters must map names to values")
        targets = ["stance_detector", "load_estimator"] if name in ("**", "*") else [name]
        for target in targets:
            if target not in out:
                raise SettingsError(f"parameter file {path}: no node named {node_key!r}")
            for k, v in params.items():
                if k in known[target]:
                    out[target][k] = v
                elif k not in ros_builtin and not any(k in known[o] for o in targets):
                    raise SettingsError(f"parameter file {path}: {k!r} matches no parameter of {target}")
    return out


def render_params_yaml() -> str:
    """The documented ``config/params.yaml``: every parameter of both nodes with its default."""
    from running_load.nodes_catalogue import DETECTOR_NODE_PARAMS, NODE_PARAMS

    def block(node: str, specs: tuple[ParamSpec, ...]) -> list[str]:
        lines = [f"{node}:", "  ros__parameters:"]
        for s in specs:
            rng = f" [{s.low}, {s.high}]{' or 0 (unknown)' if s.zero_means_unset else ''}" if s.low is not None else ""
            ch = f" one of: {', '.join(s.choices)}." if s.choices else ""
            ro = " Read-only (restart to change)." if s.read_only else ""
            lines.append(f"    # {s.description}.{rng}{ch}{ro}")
            value = s.default
            if isinstance(value, tuple) and not value:
                # an empty array has no type in a ROS parameter file: calibrate_athlete writes it
                lines.append(f"    # {s.name}: [] (set by calibrate_athlete)")
                continue
            if isinstance(value, tuple):
                lines.append(f"    {s.name}: [{', '.join(repr(float(v)) for v in value)}]")
                continue
            text = ("true" if value else "false") if isinstance(value, bool) else repr(value) if isinstance(value, (int, float)) else f'"{value}"'
            lines.append(f"    {s.name}: {text}")
        return lines

    out = [
        "# Parameters of running_load's nodes, with their defaults (generated from running_load.config;",
        "# test_params_yaml.py keeps the two in step). Load with:",
        "#   ros2 run running_load stance_detector --ros-args --params-file config/params.yaml",
        "# Offline tools (reprocess_bag --params-file) read the same file.",
        "",
    ]
    out += block("stance_detector", DETECTOR_PARAMS + NODE_PARAMS + DETECTOR_NODE_PARAMS)
    out.append("")
    out += block("load_estimator", ESTIMATOR_PARAMS + NODE_PARAMS)
    return "\n".join(out) + "\n"
