"""``stance_detector``: sensor_msgs/Imu in, one stance message per foot contact out.

Subscribes ``imu`` (relative: remap with ``-r imu:=/vest/imu/data``), sensor-data QoS.
Publishes ``stance`` (trajectory_msgs/JointTrajectory, see :mod:`running_load.messages.encoding`) and
``/diagnostics``. All stamps are sensor time (the Imu header stamps), never wall clock.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from typing import Any

import numpy as np

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.event_handler import QoSRequestedIncompatibleQoSInfo, SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu
from trajectory_msgs.msg import JointTrajectory

from running_load.pipeline.config import (
    DETECTOR_NODE_PARAMS,
    DETECTOR_PARAMS,
    NODE_DECLARED_PARAMS,
    NODE_PARAMS,
    detector_settings,
)
from running_load.messages.encoding import stance_to_wire
from running_load.messages.input_gate import ImuGate
from running_load.messages.topics import IMU, STANCE
from running_load.io.bags import TYPESTORE
from running_load.messages.cdr import encode_stance
from running_load.messages.imu_cdr import ImuDecodeError, decode_imu, imu_frame_id
from running_load.nodes.common import (
    build,
    changed_from_defaults,
    check_params_files,
    declare,
    drain,
    end,
    init,
    LinkWatch,
    make_param_callback,
    print_help,
    report_unknown_overrides,
    sensor_qos,
    spin,
    status,
    stopped_while_starting,
)
from running_load.pipeline.steps import FIRST_START_NOTE, detector_kernels_cached, warm_up_detector
from running_load.segmentation import DetectedStance, StanceDetector
from running_load.segmentation.settings import G_CONVERTED

MAX_FRAME_ID = 256  # a frame_id is copied to the outputs only up to this length


def _frame_id(raw: bytes) -> str:
    """The Imu's ``header.frame_id`` (up to :data:`MAX_FRAME_ID` characters) from its CDR bytes."""
    if len(raw) >= 2 and raw[1] == 1:  # little-endian CDR: read in place
        return imu_frame_id(raw, MAX_FRAME_ID)
    return str(TYPESTORE.deserialize_cdr(bytes(raw), "sensor_msgs/msg/Imu").header.frame_id)[:MAX_FRAME_ID]


class StanceDetectorNode(Node):
    """The live stance detector."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("stance_detector", **kwargs)
        specs = NODE_DECLARED_PARAMS["stance_detector"]
        self._params = declare(self, specs)
        report_unknown_overrides(self, specs)
        self.detector = StanceDetector(detector_settings({s.name: self._params[s.name] for s in DETECTOR_PARAMS}))
        if not detector_kernels_cached():
            self.get_logger().info(FIRST_START_NOTE)  # a long wait without a word looks like a hang
        self._warm_up_s = warm_up_detector()  # kernels loaded before the first sample
        self.add_on_set_parameters_callback(make_param_callback(specs, self._params, self._apply))
        self.gate = ImuGate(self.detector)
        self.incompatible_qos = 0
        self._frame_id = ""
        self._rate_window: list[float] = []
        self._last_diag_count = 0
        self._published = 0
        # DDS matches endpoints some time after the graph lists them (seconds on a loaded machine):
        # a stance published before any subscriber matched reached no one, and is counted as such
        self._unheard = 0
        self._said_units = False  # the one WARN line of a stream in g
        qos = sensor_qos(self._params["qos_depth"], self._params["qos_reliability"])
        # the IMU subscription lives on a bare helper node with its own executor (see spin_pair):
        # its wait set holds one subscription, so a 500-1000 Hz stream costs little per message
        self.io_node = rclpy.create_node(
            f"{self.get_name()}_io", context=self.context, start_parameter_services=False, enable_rosout=False
        )
        self.lock = threading.Lock()
        self._callback_ms: deque[float] = deque(maxlen=2000)  # per wake-up (one drained batch)
        self._batch_period_s = float(self._params["batch_period_s"])
        # taken as CDR bytes (raw) and decoded by io.imu_cdr, as the offline reprocessing does:
        # rclpy's Imu object (nested messages, three covariance arrays) costs several times that
        # decoding, at 500-1000 messages a second
        self.undecodable = 0
        self.sub = self.io_node.create_subscription(
            Imu,
            IMU.name,
            self._on_imu_batch,
            qos,
            event_callbacks=SubscriptionEventCallbacks(incompatible_qos=self._on_incompatible_qos),
            raw=True,
        )
        self.pub = self.create_publisher(
            JointTrajectory, STANCE.name, QoSProfile(depth=STANCE.depth, reliability=ReliabilityPolicy.RELIABLE)
        )
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_timer(self._params["diagnostics_period_s"], self._publish_diagnostics)
        # polled on this node, not the helper node whose wait set the 500-1000 Hz stream wakes
        self.links = LinkWatch(
            self, {"imu_publishers": (self.sub, "publisher"), "stance_subscribers": (self.pub, "subscriber")}
        )
        self._diag_wall = time.monotonic()
        self.get_logger().debug("parameters: " + ", ".join(f"{k}={v}" for k, v in sorted(self._params.items())))

    def start_line(self) -> str:
        """The INFO line at start: topics, QoS, the settings that decide detection, what differs from the defaults."""
        changed = changed_from_defaults(DETECTOR_PARAMS + NODE_PARAMS + DETECTOR_NODE_PARAMS, self._params)
        return (
            f"listening on {self.sub.topic_name} ({self._params['qos_reliability']}, depth"
            f" {self._params['qos_depth']}), publishing {self.pub.topic_name}; units {self._params['accel_units']},"
            f" vertical axis {self._params['vertical_axis']}, AP axis {self._params['ap_axis']}; "
            + (f"parameters changed: {changed}" if changed else "default parameters")
            + f"; ready in {self._warm_up_s:.2f} s"
        )

    def exit_line(self) -> str:
        """The line at exit: samples, stances, what was dropped or rejected."""
        c = self.detector.counters.as_dict()
        lost = {
            k: v
            for k, v in {**c, **{f"rejected_{k}": v for k, v in self.rejected.items()}}.items()
            if v and k.startswith(("dropped", "rejected", "stances_r", "stances_at_sensor"))
        }
        unheard = f" ({self._unheard} before any subscriber matched)" if self._unheard else ""
        return (
            f"stopped: {c.get('samples_received', 0)} IMU samples, {self._published} stances published{unheard}; "
            + (
                "dropped or rejected: " + ", ".join(f"{k} {v}" for k, v in sorted(lost.items()))
                if lost
                else "nothing dropped"
            )
        )

    # ------------------------------------------------------------------------------ parameters
    def _apply(self, merged: dict[str, Any]) -> None:
        settings = detector_settings({s.name: merged[s.name] for s in DETECTOR_PARAMS})  # raises SettingsError
        with self.lock:
            self.detector.update_settings(settings)

    # ------------------------------------------------------------------------------------ input
    @property
    def rejected(self) -> dict[str, int]:
        """Refused input by reason: the gate's, and offers of an incompatible QoS."""
        return {**self.gate.rejected, "incompatible_qos": self.incompatible_qos, "undecodable": self.undecodable}

    def _on_incompatible_qos(self, info: QoSRequestedIncompatibleQoSInfo) -> None:
        self.incompatible_qos += 1
        self.get_logger().warning(
            f"incompatible QoS offered on '{self.sub.topic_name}' (policy id {info.last_policy_kind}); "
            f"this node asks for {self._params['qos_reliability']}: no data will arrive"
        )

    def _on_imu_batch(self, raw: bytes) -> None:
        start = time.perf_counter()
        with self.lock:
            self._on_imu(raw)
            drain(self.sub, Imu, self._on_imu, raw=True)
            self._callback_ms.append((time.perf_counter() - start) * 1e3)
            # let the next samples queue up: one wake-up then serves several (this thread only
            # serves the IMU subscription; parameters and diagnostics run in the other). Not while
            # a stance's toe-off search runs: the sample that ends it is handled as it arrives, not
            # up to a nap later
            nap = 0.0 if self.detector.declaration_pending else self._batch_period_s
        if nap > 0:
            time.sleep(nap)

    def _on_imu(self, raw: bytes) -> None:
        try:
            s = decode_imu(raw, TYPESTORE)
        except ImuDecodeError:
            # DDS checks the type, so only a foreign writer's broken bytes land here: counted
            self.undecodable += 1
            return
        stamp_ns = s.stamp_ns
        if not self.gate.admit(stamp_ns, s.accel_cov0):
            return
        if not self._frame_id:
            self._frame_id = _frame_id(raw)
        q = s.orientation if self.gate.uses_orientation(s.orientation_cov0) else None
        w = s.gyro if self.gate.uses_gyro(s.gyro_cov0) else None
        t_s = stamp_ns * 1e-9
        self._rate_window.append(t_s)
        for detected in self.detector.push(t_s, s.accel, q, w):
            self._publish(detected)

    def _publish(self, d: DetectedStance) -> None:
        # the CDR bytes directly: one rclpy object per sample (fast_cdr) would cost far more
        self.pub.publish(encode_stance(stance_to_wire(d.stance, d.tilt_deg, d.index), self._frame_id))
        self._published += 1
        if not self.pub.get_subscription_count():  # this stance's own moment, not the last poll's
            self._unheard += 1
        if self._params["log_steps"]:
            st = d.stance
            self.get_logger().info(
                f"stance {self._published}: touch-down {st.touchdown_s:.3f} s, contact {st.contact_time_s * 1e3:.0f} ms"
                + (f", step {st.step_time_s * 1e3:.0f} ms" if st.step_time_s is not None else "")
                + (f", flags {int(st.flags)}" if st.flags else ""),
                throttle_duration_sec=1.0,
            )

    # ------------------------------------------------------------------------------ diagnostics
    def _publish_diagnostics(self) -> None:
        with self.lock:
            self._publish_diagnostics_locked()

    def _publish_diagnostics_locked(self) -> None:
        st = self.detector.status
        c = self.detector.counters.as_dict()
        now = time.monotonic()
        wall = max(now - self._diag_wall, 1e-9)
        self._diag_wall = now
        stamps, self._rate_window = self._rate_window, []
        rate = (len(stamps) - 1) / (stamps[-1] - stamps[0]) if len(stamps) > 2 and stamps[-1] > stamps[0] else 0.0
        steps = self._published - self._last_diag_count
        self._last_diag_count = self._published
        level = DiagnosticStatus.OK
        message = "running" if st.running else "not running"
        if st.units_converted and not self._said_units and self.detector.settings.accel_units == "auto":
            self._said_units = True
            self.get_logger().warning(G_CONVERTED)
        if st.units_refused or self.rejected["covariance_not_reported"] or self.rejected["incompatible_qos"]:
            level, message = DiagnosticStatus.ERROR, "input refused: " + (
                "stream in g while accel_units=mps2"
                if st.units_refused
                else (
                    "linear_acceleration_covariance[0] = -1 (not reported)"
                    if self.rejected["covariance_not_reported"]
                    else "incompatible QoS"
                )
            )
        elif not stamps:
            level, message = DiagnosticStatus.WARN, "no IMU data"
        elif st.units_converted:
            level, message = DiagnosticStatus.WARN, message + "; input in g converted to m/s^2 (REP-145 wants m/s^2)"
        elif c["stances_at_sensor_gyro_implausible"]:
            level, message = (
                DiagnosticStatus.WARN,
                message
                + "; angular velocity faster than a trunk turns (deg/s sent as rad/s?): stances timed at the sensor",
            )
        elif st.running and not st.rhythm_trusted:
            # steps are still published, each with its rhythm_trusted value; none is invented
            level, message = DiagnosticStatus.WARN, message + "; irregular rhythm: the steps are not to be trusted"
        elif steps and not self.links.counts["stance_subscribers"]:
            # published into the void: the estimator (or a recorder) is not there or has not matched yet
            level, message = (
                DiagnosticStatus.WARN,
                message + f"; no subscriber on {self.pub.topic_name}: its stances reach no one",
            )
        cb = np.array(self._callback_ms) if self._callback_ms else np.array([math.nan])
        values: dict[str, Any] = {
            "input_rate_hz": rate,
            "callback_ms_p99": float(np.percentile(cb, 99)),
            "callback_ms_max": float(np.max(cb)),
            "nominal_rate_hz": st.rate_hz,
            "steps_per_minute": 60.0 * steps / wall,
            "stances_published": self._published,
            **self.links.counts,
            "stances_published_unheard": self._unheard,
            "running": st.running,
            "units": st.units or "unknown",
            "tilt_deg": st.tilt_deg,
            "upside_down": st.upside_down,
            "rhythm_trusted": st.rhythm_trusted,
            "rhythm_step_time_cv": st.rhythm_cv,
            **{f"rejected_{k}": v for k, v in self.rejected.items()},
            **c,
        }
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [status(f"{self.get_name()}: stance detection", self._frame_id, level, message, values)]
        self.diag_pub.publish(arr)


def main(args: list[str] | None = None) -> None:
    """Run the node until Ctrl-C or an external shutdown; ``--help`` before ``--ros-args`` lists its parameters."""
    if print_help(args, "stance_detector", __doc__ or "", NODE_DECLARED_PARAMS["stance_detector"]):
        return
    check_params_files(args, "stance_detector")
    init(args)
    node = None
    try:
        node = build(StanceDetectorNode)
        spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        if node is None:
            stopped_while_starting("stance_detector")
    finally:
        end(node)


if __name__ == "__main__":
    main()
