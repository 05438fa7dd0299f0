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
from running_load.parameters import CALIBRATION, LEG_LENGTH_SPEC, TIER_TITLES, TIERS, USER, ParamSpec
from running_load.segmentation import DetectorSettings
from running_load.segmentation.settings import DETECTOR_PARAMS
from running_load.features.session import SessionSettings
from running_load.features.step_metrics import RunnerGeometry

#: a runner's plausible body mass (kg): the one limit of body_mass_kg and of every --body-mass-kg
BODY_MASS_RANGE_KG = (20.0, 300.0)


#: the estimator's parameters: the model, the body mass, every registered model's own
#: (:func:`running_load.model.registry.model_params`), the calibration's record
ESTIMATOR_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("model", DEFAULT_MODEL, "load model", choices=MODEL_NAMES, tier=USER),
    ParamSpec(
        "body_mass_kg",
        0.0,
        "runner's mass for newtons; 0 = unknown: only N/kg and BW are published",
        *BODY_MASS_RANGE_KG,
        zero_means_unset=True,
        unit="kg",
        tier=USER,
    ),
    *model_params(),
    ParamSpec(
        "calibration_body_mass_kg",
        0.0,
        "body mass at calibration; 0: not a calibration file",
        *BODY_MASS_RANGE_KG,
        zero_means_unset=True,
        unit="kg",
        tier=CALIBRATION,
    ),
    ParamSpec(
        "calibration_provenance",
        "",
        "calibrate_athlete's record: inputs, stance count, date, cross-validated metrics (JSON)",
        tier=CALIBRATION,
    ),
)

#: the runner-facing figures (running_load.features.step_metrics) and the session summary
#: (running_load.features.session)
RUNNER_PARAMS: tuple[ParamSpec, ...] = (
    LEG_LENGTH_SPEC,
    ParamSpec(
        "running_speed_mps",
        0.0,
        "running speed (a treadmill's) for the leg stiffness and the session; 0 = unknown "
        "(a geometry_msgs/TwistStamped on the 'speed' topic overrides it live)",
        0.5,
        12.0,
        zero_means_unset=True,
        unit="m/s",
        tier=USER,
    ),
    ParamSpec(
        "session_period_s",
        10.0,
        "period of the 'session' summary (wall clock; sent only when steps came)",
        0.1,
        3600.0,
        read_only=True,
        unit="s",
    ),
    ParamSpec(
        "running_timeout_s",
        5.0,
        "a bout of running ends after this long without a running step",
        0.5,
        600.0,
        read_only=True,
        unit="s",
    ),
)
ESTIMATOR_PARAMS = ESTIMATOR_PARAMS + RUNNER_PARAMS


#: parameters that every node declares besides its own catalogue
NODE_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec(
        "qos_depth", 1000, "subscription queue depth (a 500-1000 Hz stream needs about 1 s)", 1, 100000, read_only=True
    ),
    ParamSpec(
        "qos_reliability",
        "best_effort",
        "subscription reliability",
        choices=("best_effort", "reliable"),
        read_only=True,
        tier=USER,
    ),
    ParamSpec("diagnostics_period_s", 1.0, "period of /diagnostics", 0.1, 60.0, read_only=True, unit="s"),
    ParamSpec(
        "log_steps",
        True,
        "log one INFO line per stance or step (at most one per second); false: the start, exit "
        "and link (matched) lines only",
        tier=USER,
    ),
)

#: the stance detector's input batching
DETECTOR_NODE_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec(
        "batch_period_s",
        0.005,
        "after handling the queued IMU messages, wait this long so that one wake-up serves several, except while a "
        "stance's toe-off search runs; 0: one wake-up per message",
        0.0,
        0.05,
        read_only=True,
        unit="s",
    ),
)

#: the algorithm's parameters of each node (what the offline tools apply from a parameter file)
ALGORITHM_PARAMS: dict[str, tuple[ParamSpec, ...]] = {
    "stance_detector": DETECTOR_PARAMS,
    "load_estimator": ESTIMATOR_PARAMS,
}
#: everything each node declares, in declaration order
NODE_DECLARED_PARAMS: dict[str, tuple[ParamSpec, ...]] = {
    "stance_detector": DETECTOR_PARAMS + NODE_PARAMS + DETECTOR_NODE_PARAMS,
    "load_estimator": ESTIMATOR_PARAMS + NODE_PARAMS,
}
#: keys a parameter file may hold that the offline tools do not apply: rclpy's own, and the
#: nodes' QoS, diagnostics and batching
NOT_APPLIED_OFFLINE: frozenset[str] = frozenset(
    {"use_sim_time", "provenance"}
    | {s.name for specs in NODE_DECLARED_PARAMS.values() for s in specs}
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


def _yaml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, tuple):
        return "[" + ", ".join(repr(float(v)) for v in value) + "]"
    if isinstance(value, (int, float)):
        return repr(value)
    return f'"{value}"'


def _spec_note(s: ParamSpec) -> str:
    """What a parameter takes, after its description: range and unit, or choices; read-only."""
    note = s.description + "."
    if s.range_text():
        note += f" {s.range_text()}."
    if s.read_only:
        note += " Read-only (restart to change)."
    return note


def _wrapped_comment(text: str, indent: str, width: int = 118) -> list[str]:
    lines, line = [], ""
    for word in text.split():
        if line and len(indent) + 2 + len(line) + 1 + len(word) > width:
            lines.append(f"{indent}# {line}")
            line = word
        else:
            line = f"{line} {word}" if line else word
    return lines + ([f"{indent}# {line}"] if line else [])


def render_params_yaml() -> str:
    """``config/params.yaml``: both nodes' parameters by tier, what a user sets active, the rest a commented template.

    Generated from the declarations (``test/pipeline/test_config.py`` keeps the file in step): each
    parameter's text, range, unit and default, the tiers in the order of :data:`~running_load.parameters.TIERS`.
    """
    out = [
        "# running_load's two nodes, their parameters by tier (generated from the package's declarations: edit those,",
        "# then `python -m running_load.pipeline.config > config/params.yaml`). Load with:",
        "#   ros2 run running_load stance_detector --ros-args --params-file config/params.yaml",
        "# The offline tools (reprocess_bag, calibrate_athlete --params-file) read the same file. What you set is",
        "# active; below it every other parameter with its default, commented out: uncomment a line to change it.",
    ]
    for node, specs in NODE_DECLARED_PARAMS.items():
        out += ["", f"{node}:", "  ros__parameters:"]
        for tier in TIERS:
            chosen = [s for s in specs if s.tier == tier]
            if not chosen:
                continue
            out += ["", f"    # ---- {TIER_TITLES[tier]}"]
            for s in chosen:
                out += _wrapped_comment(_spec_note(s), "    ")
                if isinstance(s.default, tuple) and not s.default:
                    # an empty array has no type in a ROS parameter file: calibrate_athlete writes it
                    out.append(f"    # {s.name}: []  (written by calibrate_athlete)")
                    continue
                line = f"{s.name}: {_yaml_value(s.default)}"
                out.append(f"    {line}" if tier == USER else f"    # {line}")
    return "\n".join(out) + "\n"


def render_parameters_md() -> str:
    """``docs/parameters.md``: every parameter of both nodes by tier, as a table.

    Generated from the declarations, as ``config/params.yaml`` is.
    """
    out = [
        "# Parameters",
        "",
        "Generated from the package's declarations (`python -m running_load.pipeline.config --markdown`); the same",
        "text as `stance_detector --help`, `load_estimator --help` and the comments of `config/params.yaml`. A",
        "parameter is set with `-p NAME:=VALUE`, a parameter file (`--params-file`), or at run time",
        "(`ros2 param set`) unless it is read-only; the offline tools read the same file.",
    ]
    for node, specs in NODE_DECLARED_PARAMS.items():
        out += ["", f"## {node}"]
        for tier in TIERS:
            chosen = [s for s in specs if s.tier == tier]
            if not chosen:
                continue
            out += [
                "",
                f"### {TIER_TITLES[tier]}",
                "",
                "| parameter | default | range | unit | what it does |",
                "|---|---|---|---|---|",
            ]
            for s in chosen:
                rng = s.domain_text().replace("one of: ", "").replace("|", "\\|") or "any"
                ro = " Read-only." if s.read_only else ""
                out.append(f"| `{s.name}` | `{_yaml_value(s.default)}` | {rng} | {s.unit} | {s.description}.{ro} |")
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    import sys

    sys.stdout.write(render_parameters_md() if sys.argv[1:] == ["--markdown"] else render_params_yaml())
