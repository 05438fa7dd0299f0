"""The parameters of both nodes, in one catalogue (no ROS import).

The detector's settings, the estimator's (the models declare theirs in their own modules, read
through :mod:`running_load.model.registry`) and those of the nodes themselves (QoS, diagnostics,
batching). The nodes build their ``ParameterDescriptor`` from it, ``config/params.yaml``
documents it, and the offline tools read the same YAML, so a parameter file means the same
thing live and offline.
"""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path
from typing import Any

import yaml

from running_load.errors import SettingsError
from running_load.model.base import LoadModel
from running_load.model.registry import DEFAULT_MODEL, MODEL_NAMES, REGISTRY, model_entry, model_params
from running_load.parameters import LEG_LENGTH_SPEC, ParamSpec
from running_load.segmentation import DetectorSettings
from running_load.segmentation.settings import EVENT_METHODS, TOEOFF_CUES
from running_load.segmentation.foot import SITES
from running_load.features.session import SessionSettings
from running_load.features.step_metrics import RunnerGeometry

#: a runner's plausible body mass (kg): the one limit of body_mass_kg and of every --body-mass-kg
BODY_MASS_RANGE_KG = (20.0, 300.0)
AXES = ("auto", "x", "-x", "y", "-y", "z", "-z")


_D = DetectorSettings()
DETECTOR_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("accel_units", _D.accel_units, "auto: detect g at start and convert (warning); mps2: REP-145, refuse g; g: convert", choices=("auto", "mps2", "g")),
    ParamSpec("accel_range_g", _D.accel_range_g, "sensor range (g); samples within 1 % of it mark the stance CLIPPED", 1.0, 200.0),
    ParamSpec("use_orientation", _D.use_orientation, "take the vertical from the Imu orientation (when its covariance is reported) instead of the signal"),
    ParamSpec("vertical_axis", _D.vertical_axis, "auto: gravity estimated from the signal; or the sensor axis along the trunk", choices=AXES),
    ParamSpec("ap_axis", _D.ap_axis, "auto: the horizontal direction of propulsion minus braking; or the sensor axis pointing forward", choices=AXES),
    ParamSpec(
        "event_method", _D.event_method,
        "free_fall_edges: tangents of the vertical loading edges to free fall; ap_extrema: AP extrema; vertical_levels: vertical crossings",
        choices=EVENT_METHODS,
    ),
    ParamSpec("td_offset_s", _D.td_offset_s, "added to the free_fall_edges touch-down (s): the pelvis lag behind the force (population default; calibrate_athlete fits the athlete's)", -0.15, 0.15),
    ParamSpec("upper_back_td_shift_s", _D.upper_back_td_shift_s, "added to td_offset_s when sensor_site is upper_back (s): the force reaches the upper trunk later (population)", -0.15, 0.15),
    ParamSpec(
        "pelvis_lever_arm_m", _D.pelvis_lever_arm_m,
        "free_fall_edges at the pelvis, with a gyro: time the events at the point this far forward of the sensor (m), the pelvis' centre; 0: at the sensor",
        0.0, 0.3,
    ),
    ParamSpec("pelvis_centre_td_shift_s", _D.pelvis_centre_td_shift_s, "added to td_offset_s when the events are timed at the pelvis' centre (s, population)", -0.15, 0.15),
    ParamSpec(
        "pelvis_centre_edge_lag_shift_s", _D.pelvis_centre_edge_lag_shift_s,
        "added to edge_toeoff_lag_s when the events are timed at the pelvis' centre (s, population)", -0.15, 0.15,
    ),
    ParamSpec(
        "pelvis_centre_edge_gain_shift", _D.pelvis_centre_edge_gain_shift,
        "added to edge_toeoff_lag_step_gain when the events are timed at the pelvis' centre (s/s, population)", -1.0, 1.0,
    ),
    ParamSpec("to_offset_s", _D.to_offset_s, "added to the free_fall_edges toe-off (s): 0 for the population, the athlete's from calibrate_athlete", -0.15, 0.15),
    ParamSpec(
        "to_offset_step_gain", _D.to_offset_step_gain,
        "added to the free_fall_edges toe-off per second of the stream's step time away from 0.35 s (s/s): 0 for the population, "
        "the athlete's from calibrate_athlete when its bags span rhythms",
        -1.0, 1.0,
    ),
    ParamSpec("edge_toeoff_lag_s", _D.edge_toeoff_lag_s, "free_fall_edges: the unloading edge's foot lies this much before the force's toe-off at a 0.35 s step (s, population)", -0.15, 0.15),
    ParamSpec(
        "edge_toeoff_lag_step_gain", _D.edge_toeoff_lag_step_gain,
        "free_fall_edges: the unloading edge's lag grows this much per second of the stream's step time (s/s, population; rhythm clamped to 0.25-0.45 s; 0: one lag)",
        -1.0, 1.0,
    ),
    ParamSpec(
        "toeoff_cue", _D.toeoff_cue,
        "free_fall_edges toe-off: auto (per stream, the cue with steadier contact times; the unloading edge when sensor_site is upper_back), "
        "edge (unloading edge), ap_minimum (AP minimum) or free_fall_level (the pelvis' centre's fall through level_toeoff_g)",
        choices=TOEOFF_CUES,
    ),
    ParamSpec(
        "level_toeoff_g", _D.level_toeoff_g,
        "free_fall_edges at the pelvis' centre: a toe-off cue where its vertical specific force falls through this level after the stance's peak (g; 0: none)",
        0.0, 1.0,
    ),
    ParamSpec(
        "level_toeoff_lag_s", _D.level_toeoff_lag_s,
        "free_fall_edges: the free-fall level crossing lies this much before the force's toe-off at a 0.35 s step (s, population)", -0.15, 0.15,
    ),
    ParamSpec(
        "level_toeoff_lag_step_gain", _D.level_toeoff_lag_step_gain,
        "free_fall_edges: the level crossing's lag grows this much per second of the stream's step time (s/s, population)", -1.0, 1.0,
    ),
    ParamSpec(
        "rhythm_steps", _D.rhythm_steps,
        "free_fall_edges: the toe-off lags' rhythm is the median of this many step times, the stance's own and those before it",
        1, 9,
    ),
    ParamSpec("td_edge_fraction", _D.td_edge_fraction, "free_fall_edges: the loading edge is the first rise through this fraction of the stance peak", 0.05, 0.95),
    ParamSpec("to_edge_fraction", _D.to_edge_fraction, "free_fall_edges: the unloading edge is the last fall through this fraction of the stance peak", 0.05, 0.95),
    ParamSpec("sensor_site", _D.sensor_site, "where the IMU is worn, for the foot labels: pelvis (sacrum, lower back), upper_back, or auto (label only where both rules agree)", choices=SITES),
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

#: the estimator's parameters: the model, the body mass, every registered model's own
#: (:func:`running_load.model.registry.model_params`), the calibration's record
ESTIMATOR_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("model", DEFAULT_MODEL, "load model", choices=MODEL_NAMES),
    ParamSpec(
        "body_mass_kg", 0.0, "runner's mass (kg) for newtons; 0 = unknown: only N/kg and BW are published",
        *BODY_MASS_RANGE_KG, zero_means_unset=True,
    ),
    *model_params(),
    ParamSpec(
        "calibration_body_mass_kg", 0.0, "body mass at calibration (kg); 0: not a calibration file",
        *BODY_MASS_RANGE_KG, zero_means_unset=True,
    ),
    ParamSpec("calibration_provenance", "", "calibrate_athlete's record: inputs, stance count, date, cross-validated metrics (JSON)"),
)

#: the runner-facing figures (running_load.features.step_metrics) and the session summary (running_load.features.session)
RUNNER_PARAMS: tuple[ParamSpec, ...] = (
    LEG_LENGTH_SPEC,
    ParamSpec(
        "running_speed_mps", 0.0, "running speed (m/s, a treadmill's) for the leg stiffness and the session; 0 = unknown "
        "(a geometry_msgs/TwistStamped on the 'speed' topic overrides it live)", 0.5, 12.0, zero_means_unset=True,
    ),
    ParamSpec("session_period_s", 10.0, "period of the 'session' summary (s, wall clock; sent only when steps came)", 0.1, 3600.0, read_only=True),
    ParamSpec("running_timeout_s", 5.0, "a bout of running ends after this long without a running step (s)", 0.5, 600.0, read_only=True),
)
ESTIMATOR_PARAMS = ESTIMATOR_PARAMS + RUNNER_PARAMS


#: parameters that every node declares besides its own catalogue
NODE_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("qos_depth", 1000, "subscription queue depth (a 500-1000 Hz stream needs about 1 s)", 1, 100000, read_only=True),
    ParamSpec("qos_reliability", "best_effort", "subscription reliability", choices=("best_effort", "reliable"), read_only=True),
    ParamSpec("diagnostics_period_s", 1.0, "period of /diagnostics (s)", 0.1, 60.0, read_only=True),
    ParamSpec("log_steps", True, "log one INFO line per stance or step (at most one per second); false: the start, exit and link (matched) lines only"),
)

#: the stance detector's input batching
DETECTOR_NODE_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec(
        "batch_period_s",
        # 5 ms: the detector node takes 12-13 % of a core at 500 Hz against 21 % at 2 ms (rclpy's
        # cost per wake-up), toe-off -> summary p99 29 ms against 28 ms (lab/benchmarks/bench_live.py);
        # skipped while a toe-off search runs, which took that p99 to 22.5-23.5 ms
        0.005,
        "after handling the queued IMU messages, wait this long so that one wake-up serves several (s), except while a stance's toe-off search runs; 0: one wake-up per message",
        0.0,
        0.05,
        read_only=True,
    ),
)

#: the algorithm's parameters of each node (what the offline tools apply from a parameter file)
ALGORITHM_PARAMS: dict[str, tuple[ParamSpec, ...]] = {"stance_detector": DETECTOR_PARAMS, "load_estimator": ESTIMATOR_PARAMS}
#: everything each node declares, in declaration order
NODE_DECLARED_PARAMS: dict[str, tuple[ParamSpec, ...]] = {
    "stance_detector": DETECTOR_PARAMS + NODE_PARAMS + DETECTOR_NODE_PARAMS,
    "load_estimator": ESTIMATOR_PARAMS + NODE_PARAMS,
}
#: keys a parameter file may hold that the offline tools do not apply: rclpy's own, and the
#: nodes' QoS, diagnostics and batching
NOT_APPLIED_OFFLINE: frozenset[str] = frozenset(
    {"use_sim_time", "provenance"} | {s.name for specs in NODE_DECLARED_PARAMS.values() for s in specs}
    - {s.name for specs in ALGORITHM_PARAMS.values() for s in specs}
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
    for entry in REGISTRY:
        if entry.check_params is not None:
            entry.check_params(p)
    entry = model_entry(p["model"])
    return entry.build(**entry.from_params(p))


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


def runner_geometry(values: dict[str, Any]) -> RunnerGeometry:
    """Leg length and speed from the estimator's parameters (0: unknown)."""
    p = _checked(RUNNER_PARAMS, {k: v for k, v in values.items() if k in {s.name for s in RUNNER_PARAMS}})
    return RunnerGeometry(float(p["leg_length_m"]), float(p["running_speed_mps"]))


def session_settings(values: dict[str, Any]) -> SessionSettings:
    """The session summary's settings from the estimator's parameters."""
    p = _checked(RUNNER_PARAMS, {k: v for k, v in values.items() if k in {s.name for s in RUNNER_PARAMS}})
    return SessionSettings(running_timeout_s=float(p["running_timeout_s"]), period_s=float(p["session_period_s"]))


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
    out: dict[str, dict[str, Any]] = {node: {} for node in ALGORITHM_PARAMS}
    known = {node: {s.name for s in specs} for node, specs in ALGORITHM_PARAMS.items()}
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
        targets = list(ALGORITHM_PARAMS) if name in ("**", "*") else [name]
        for target in targets:
            if target not in out:
                raise SettingsError(f"parameter file {path}: no node named {node_key!r}")
            for k, v in params.items():
                if k in known[target]:
                    out[target][k] = v
                elif k not in NOT_APPLIED_OFFLINE and not any(k in known[o] for o in targets):
                    raise SettingsError(f"parameter file {path}: {k!r} matches no parameter of {target}")
    return out


def render_params_yaml() -> str:
    """The documented ``config/params.yaml``: every parameter of both nodes with its default."""

    def block(node: str, specs: tuple[ParamSpec, ...]) -> list[str]:
        lines = [f"{node}:", "  ros__parameters:"]
        for s in specs:
            rng = f" {s.domain_text()}" if s.low is not None else ""
            ch = f" {s.domain_text()}." if s.choices else ""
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
        "# Parameters of running_load's nodes, with their defaults (generated from running_load.pipeline.config;",
        "# test_params_yaml.py keeps the two in step). Load with:",
        "#   ros2 run running_load stance_detector --ros-args --params-file config/params.yaml",
        "# Offline tools (reprocess_bag --params-file) read the same file.",
        "",
    ]
    for k, (node, specs) in enumerate(NODE_DECLARED_PARAMS.items()):
        if k:
            out.append("")
        out += block(node, specs)
    return "\n".join(out) + "\n"
