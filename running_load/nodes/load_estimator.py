"""``load_estimator``: stance messages in, the step's force and loading features out.

Subscribes ``stance`` (from ``stance_detector``). Publishes, all stamped in sensor time:

* ``grf`` (geometry_msgs/WrenchStamped): one message per model sample, ``force.z`` in N;
* ``grf/impact_peak`` and ``grf/active_peak`` (WrenchStamped) stamped at the peak's time, N (an
  impact peak only where the estimate has an impact transient);
* ``step`` (sensor_msgs/JointState): every feature by name (see :mod:`running_load.messages.encoding`);
* ``session`` (JointState): the session's figures by name (:mod:`running_load.features.session`), every
  ``session_period_s`` while new steps come, stamped at the last step's touch-down;
* ``/diagnostics``.

Subscribes ``speed`` (geometry_msgs/TwistStamped, optional): the running speed, the norm of
``twist.linear`` (m/s), overrides ``running_speed_mps`` from its first message on.

Without ``body_mass_kg`` (0) the node warns at start and publishes only ``step`` (its N/kg and BW
fields; the newton fields are NaN): ``grf`` and the peaks are in newtons by contract.
"""

from __future__ import annotations

import math
import time
from collections import deque
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import TwistStamped, WrenchStamped
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from running_load.pipeline.config import (
    ESTIMATOR_PARAMS,
    NODE_DECLARED_PARAMS,
    body_mass,
    calibration_warnings,
    load_model,
    runner_geometry,
    session_settings,
)
from running_load.messages.encoding import StanceDecodeError, stance_from_wire
from running_load.errors import SettingsError
from running_load.messages.topics import (
    ESTIMATOR_OUTPUTS,
    GRF,
    JOINT_STATE_TYPE,
    SESSION,
    SPEED,
    STANCE,
    STEP,
    WRENCH_TYPE,
)
from running_load.messages.cdr import decode_stance, encode_joint_state
from running_load.nodes.common import (
    build,
    changed_from_defaults,
    check_params_files,
    declare,
    end,
    init,
    LinkWatch,
    make_param_callback,
    print_help,
    report_unknown_overrides,
    spin,
    status,
    stopped_while_starting,
)
from running_load.pipeline.config import NODE_PARAMS
from running_load.pipeline.steps import (
    FIRST_START_NOTE,
    estimate_step,
    estimator_kernels_cached,
    step_fields,
    step_messages,
    warm_up,
)
from running_load.features.session import SessionSummary
from running_load.features.step_metrics import RunnerGeometry

#: the rclpy class of each output's message type
_MESSAGES = {JOINT_STATE_TYPE: JointState, WRENCH_TYPE: WrenchStamped}


class LoadEstimatorNode(Node):
    """The live load estimator."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("load_estimator", **kwargs)
        specs = NODE_DECLARED_PARAMS["load_estimator"]
        self._params = declare(self, specs)
        report_unknown_overrides(self, specs)
        est_values = {s.name: self._params[s.name] for s in ESTIMATOR_PARAMS}
        self.model = load_model(est_values)
        if not estimator_kernels_cached():
            self.get_logger().info(FIRST_START_NOTE)  # a long wait without a word looks like a hang
        self._warm_up_s = warm_up(self.model)  # kernels loaded before the first stance (see start_line)
        self.body_mass_kg = body_mass(est_values)
        self._calibration_warnings = calibration_warnings(est_values)
        for w in self._calibration_warnings:
            self.get_logger().warning(f"calibration: {w}")
        self.add_on_set_parameters_callback(make_param_callback(specs, self._params, self._apply))
        if self.body_mass_kg is None:
            self.get_logger().warning(
                "body_mass_kg is not set: publishing 'step' in N/kg and BW only; 'grf' and the peaks "
                "(newtons) stay silent until body_mass_kg is set"
            )
        self.sub = self.create_subscription(
            JointTrajectory,
            STANCE.name,
            self._on_stance,
            QoSProfile(depth=STANCE.depth, reliability=ReliabilityPolicy.RELIABLE),
            raw=True,
        )
        # the outputs of interface.ESTIMATOR_OUTPUTS, by topic name (what step_messages yields)
        self._output_pubs = {
            t.name: self.create_publisher(
                _MESSAGES[t.msgtype], t.name, QoSProfile(depth=t.depth, reliability=ReliabilityPolicy.RELIABLE)
            )
            for t in ESTIMATOR_OUTPUTS
        }
        # the input and the main output's links (the others' are not logged)
        self.links = LinkWatch(
            self,
            {
                "stance_publishers": (self.sub, "publisher"),
                "step_subscribers": (self._output_pubs[STEP.name], "subscriber"),
            },
        )
        self.geometry = runner_geometry(est_values)
        self._speed_topic_mps: float | None = None  # the speed topic's last value, once one came
        self.session = SessionSummary(session_settings(est_values))
        self._session_published = 0  # steps_seen at the last session message
        self._session_frame = ""
        self._session_td_ns = 0
        self.create_subscription(
            TwistStamped,
            SPEED.name,
            self._on_speed,
            QoSProfile(depth=SPEED.depth, reliability=ReliabilityPolicy.RELIABLE),
        )
        # wall (steady) time: with use_sim_time a replay's /clock stops at its end, and the last steps
        # still need a message
        self.create_timer(
            self.session.settings.period_s, self._publish_session, clock=Clock(clock_type=ClockType.STEADY_TIME)
        )
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_timer(self._params["diagnostics_period_s"], self._publish_diagnostics)
        self.counts = {"stances": 0, "steps": 0, "fit_failures": 0, "bad_messages": 0, "time_resets": 0}
        self._fit_ms: deque[float] = deque(maxlen=200)
        self._latency_ms: deque[float] = deque(maxlen=2000)  # stance received -> outputs published
        self._last_error = ""
        self._last_td_ns: int | None = None
        self._steps_window = 0
        self._diag_wall = time.monotonic()
        self.get_logger().debug("parameters: " + ", ".join(f"{k}={v}" for k, v in sorted(self._params.items())))

    def start_line(self) -> str:
        """The INFO line at start: topics, model, body mass, what differs from the defaults."""
        changed = changed_from_defaults(ESTIMATOR_PARAMS + NODE_PARAMS, self._params)
        step = self._output_pubs[STEP.name].topic_name
        if self.body_mass_kg:
            outputs = f"{step}, {self._output_pubs[GRF.name].topic_name} and its peaks"
            mass = f"body mass {self.body_mass_kg:.1f} kg"
        else:  # newtons need the mass: without it only the step's N/kg and BW figures go out
            outputs = f"{step} (N/kg and BW; no {self._output_pubs[GRF.name].topic_name} without body_mass_kg)"
            mass = "body mass not set"
        return (
            f"listening on {self.sub.topic_name}, publishing {outputs}; model {self.model.name}, {mass}; "
            + (f"parameters changed: {changed}" if changed else "default parameters")
            + f"; model ready in {self._warm_up_s:.2f} s"
        )

    def exit_line(self) -> str:
        """The line at exit: stances in, steps out, what failed."""
        c = self.counts
        return (
            f"stopped: {c['stances']} stances received, {c['steps']} steps published, "
            f"{c['fit_failures']} without an estimate, {c['bad_messages']} undecodable, {c['time_resets']} time resets"
        )

    def _apply(self, merged: dict[str, Any]) -> None:
        values = {s.name: merged[s.name] for s in ESTIMATOR_PARAMS}
        model = load_model(values)  # raises SettingsError for invalid or inconsistent values
        warnings = calibration_warnings(values)
        warm_up(model)  # a new model's first step is not slower than the others
        self.model = model
        self.body_mass_kg = body_mass(values)
        geometry = runner_geometry(values)
        if self._speed_topic_mps is not None:
            geometry = RunnerGeometry(geometry.leg_length_m, self._speed_topic_mps)
        self.geometry = geometry
        if warnings != self._calibration_warnings:
            for w in warnings:
                self.get_logger().warning(f"calibration: {w}")
        self._calibration_warnings = warnings

    def _on_stance(self, raw: bytes) -> None:
        # taken as CDR bytes (raw subscription): rclpy's message (one object per trajectory point,
        # fast_cdr) costs far more than decoding the bytes here
        received = time.perf_counter()
        self.counts["stances"] += 1
        try:
            wire, frame = decode_stance(raw)
            stance = stance_from_wire(wire)
        except (StanceDecodeError, SettingsError, IndexError, ValueError) as exc:
            self.counts["bad_messages"] += 1
            self._last_error = str(exc)
            return
        td_ns = wire.stamp_ns
        if self._last_td_ns is not None and td_ns < self._last_td_ns:
            # the stream went back in time (looped replay, /clock reset): count it, carry on
            self.counts["time_resets"] += 1
        self._last_td_ns = td_ns
        result = estimate_step(stance, self.model, self.body_mass_kg, self.geometry)
        if result.estimate is None or result.features is None:
            self.counts["fit_failures"] += 1
            self._last_error = result.error
            return
        self._fit_ms.append(result.estimate.fit_time_s * 1e3)
        fields = step_fields(result)
        if fields is not None:
            self.session.add(stance.touchdown_s, fields)
            self._session_td_ns, self._session_frame = td_ns, frame
        # as CDR bytes, the summary first (the same messages reprocess_bag writes: step_messages)
        for k, (topic, _stamp_ns, data) in enumerate(step_messages(result, td_ns, frame, self.body_mass_kg)):
            self._output_pubs[topic].publish(data)
            if k == 0:
                self.counts["steps"] += 1
                self._steps_window += 1
                self._latency_ms.append((time.perf_counter() - received) * 1e3)
        if self._params["log_steps"]:
            f = result.features
            self.get_logger().info(
                f"step {self.counts['steps']}: contact {f.contact_time_s * 1e3:.0f} ms, "
                + (f"impact {f.impact_peak_bw:.2f} BW, " if f.has_impact_transient else "no impact transient, ")
                + f"active {f.active_peak_bw:.2f} BW"
                + (f" ({f.active_peak_n:.0f} N)" if self.body_mass_kg else "")
                + (
                    f", loading rate {f.loading_rate_avg_bwps:.0f} BW/s"
                    if math.isfinite(f.loading_rate_avg_bwps)
                    else ""
                )
                + (f", flags {int(result.flags)}" if result.flags else "")
                + f", fit {result.estimate.fit_time_s * 1e3:.0f} ms",
                throttle_duration_sec=1.0,
            )

    def _on_speed(self, msg: TwistStamped) -> None:
        v = msg.twist.linear
        speed = math.sqrt(v.x * v.x + v.y * v.y + v.z * v.z)
        if not math.isfinite(speed):
            self.counts["bad_messages"] += 1
            return
        self._speed_topic_mps = speed
        self.geometry = RunnerGeometry(self.geometry.leg_length_m, speed)

    def _publish_session(self) -> None:
        """The session's figures, when steps came since the last message (running_load.features.session)."""
        if self.session.steps_seen == self._session_published:
            return
        self._session_published = self.session.steps_seen
        figures = self.session.figures()
        data = encode_joint_state(
            self._session_td_ns, self._session_frame, list(figures), np.array(list(figures.values()))
        )
        self._output_pubs[SESSION.name].publish(data)

    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        wall = max(now - self._diag_wall, 1e-9)
        self._diag_wall = now
        fit = np.array(self._fit_ms) if self._fit_ms else np.array([math.nan])
        lat = np.array(self._latency_ms) if self._latency_ms else np.array([math.nan])
        level, message = DiagnosticStatus.OK, f"model {self.model.name}"
        if self.counts["fit_failures"] or self.counts["bad_messages"]:
            level, message = DiagnosticStatus.WARN, f"{message}; last problem: {self._last_error}"
        if self.body_mass_kg is None:
            level = DiagnosticStatus.WARN if level == DiagnosticStatus.OK else level
            message += "; body_mass_kg not set (no newtons)"
        if self._calibration_warnings:
            level = DiagnosticStatus.WARN if level == DiagnosticStatus.OK else level
            message += "; calibration: " + "; ".join(self._calibration_warnings)
        values = {
            **self.counts,
            **self.links.counts,
            "steps_per_minute": 60.0 * self._steps_window / wall,
            "fit_time_ms_median": float(np.median(fit)),
            "fit_time_ms_max": float(np.max(fit)),
            "processing_latency_ms_median": float(np.median(lat)),
            "processing_latency_ms_max": float(np.max(lat)),
            "callback_ms_p99": float(np.percentile(lat, 99)),
            "body_mass_kg": self.body_mass_kg if self.body_mass_kg is not None else math.nan,
        }
        self._steps_window = 0
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [status(f"{self.get_name()}: load estimation", "", level, message, values)]
        self.diag_pub.publish(arr)


def main(args: list[str] | None = None) -> None:
    """Run the node until Ctrl-C or an external shutdown; ``--help`` before ``--ros-args`` lists its parameters."""
    if print_help(args, "load_estimator", __doc__ or "", NODE_DECLARED_PARAMS["load_estimator"]):
        return
    check_params_files(args, "load_estimator")
    init(args)
    node = None
    try:
        node = build(LoadEstimatorNode)
        spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        if node is None:
            stopped_while_starting("load_estimator")
    finally:
        end(node)


if __name__ == "__main__":
    main()
