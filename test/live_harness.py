"""The live-test harness: the nodes as processes, a test node that publishes Imu and records outputs."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu, JointState

from running_load.nodes.common import ns_to_stamp, said_matched

RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)


def _start(module: str, *ros_args: str, log: Path) -> subprocess.Popen:
    cmd = [sys.executable, "-m", module, "--ros-args", *ros_args]
    # the fault handler on: a node that has not ended after Ctrl-C is sent SIGABRT (see _stop), and its
    # log then holds every thread's stack
    return subprocess.Popen(
        cmd, stdout=open(log, "w"), stderr=subprocess.STDOUT, env={**os.environ, "PYTHONFAULTHANDLER": "1"}
    )


def _start_pair(tmp_path: Path, detector_args: list[str], estimator_args: list[str]) -> list[subprocess.Popen]:
    return [
        _start("running_load.nodes.stance_detector", *detector_args, log=tmp_path / "det.log"),
        _start("running_load.nodes.load_estimator", *estimator_args, log=tmp_path / "est.log"),
    ]


def _stop(procs: list[subprocess.Popen]) -> list[int]:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    codes = []
    for p in procs:
        try:
            codes.append(p.wait(timeout=15))
        except subprocess.TimeoutExpired:
            # a node that printed its exit line and still hangs (seen about once in 20 runs of
            # test_trial13, after the exit line): its stacks go to its log, the test fails on the code
            p.send_signal(signal.SIGABRT)
            try:
                codes.append(p.wait(timeout=10))
            except subprocess.TimeoutExpired:
                p.kill()
                codes.append(p.wait())
    return codes


def matched(log: Path, topic: str, side: str) -> bool:
    """Whether a node's log says its endpoint on ``topic`` matched a ``side`` ("subscriber" or "publisher")."""
    return said_matched(log.read_text() if log.exists() else "", topic, side)


class Harness:
    """A test node that publishes Imu and records the nodes' outputs."""

    def __init__(self) -> None:
        self.node = Node("running_load_test")
        self.pub = self.node.create_publisher(Imu, "imu", RELIABLE)
        self.steps: list[JointState] = []
        self.grf: list[WrenchStamped] = []
        self.step_sub = self.node.create_subscription(JointState, "step", self.steps.append, RELIABLE)
        self.node.create_subscription(WrenchStamped, "grf", self.grf.append, RELIABLE)
        self.impact_peaks: list[WrenchStamped] = []
        self.node.create_subscription(WrenchStamped, "grf/impact_peak", self.impact_peaks.append, RELIABLE)
        self.ex = SingleThreadedExecutor()
        self.ex.add_node(self.node)
        self.thread = threading.Thread(target=self.ex.spin, daemon=True)
        self.thread.start()

    def wait_for(self, predicate, timeout: float = 30.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(0.05)
        return False

    def wait_for_graph_of(self, sub, log: Path) -> None:
        """Until this node's IMU publisher and ``sub`` (its subscription to the detector's stances) have matched.

        Both sides of the stance link: the subscription's count is its own match, ``log`` (the
        detector's) says when the detector's publisher matched it.
        """
        assert self.wait_for(
            lambda: self.pub.get_subscription_count() >= 1
            and sub.get_publisher_count() >= 1
            and matched(log, "/stance", "subscriber")
        ), f"no node publishing {sub.topic_name} came up"
        time.sleep(0.2)

    def wait_for_graph(self, logs: Path) -> None:
        """Until every link of the pair has matched, on both of its sides: IMU in, stances between the nodes, steps out.

        The graph lists endpoints before they match, and a reliable message sent before its writer
        matched the reader reaches no one (CI once: 22 stances published, the first 9 before the
        match, 13 received). This node's endpoints give their own side; the nodes' matched lines in
        ``logs`` (det.log, est.log) give theirs.
        """
        det, est = logs / "det.log", logs / "est.log"
        assert self.wait_for(
            lambda: self.pub.get_subscription_count() >= 1
            and self.step_sub.get_publisher_count() >= 1
            and matched(det, "/imu", "publisher")
            and matched(det, "/stance", "subscriber")
            and matched(est, "/stance", "publisher")
            and matched(est, "/step", "subscriber")
        ), "nodes did not come up"
        time.sleep(0.2)

    def publish(
        self,
        t_ns: np.ndarray,
        acc: np.ndarray,
        rate_factor: float = 2.0,
        rate_hz: float = 500.0,
        gyro: np.ndarray | None = None,
    ) -> None:
        start = time.monotonic()
        for k in range(len(t_ns)):
            m = Imu()
            m.header.stamp = ns_to_stamp(int(t_ns[k]))
            m.header.frame_id = "imu_link"
            m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z = (float(v) for v in acc[k])
            if gyro is not None:
                m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = (float(v) for v in gyro[k])
            self.pub.publish(m)
            delay = start + (k + 1) / (rate_hz * rate_factor) - time.monotonic()
            if delay > 0:
                time.sleep(delay)

    def call(self, srv_type, name: str, request):
        client = self.node.create_client(srv_type, name)
        assert client.wait_for_service(timeout_sec=15), f"service {name} not available"
        future = client.call_async(request)
        assert self.wait_for(future.done, 15), f"no answer from {name}"
        return future.result()

    def close(self) -> None:
        self.ex.shutdown()
        self.thread.join(timeout=5)
        self.node.destroy_node()


def parameter_msg(name: str, value) -> ParameterMsg:
    """A SetParameters entry typed from the Python value."""
    if isinstance(value, bool):
        v = ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value)
    elif isinstance(value, float):
        v = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
    elif isinstance(value, int):
        v = ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=value)
    elif isinstance(value, list):
        v = ParameterValue(type=ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=value)
    else:
        v = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=str(value))
    return ParameterMsg(name=name, value=v)


def replay_with_sim_time(
    harness: Harness, tmp_path: Path, bag: Path, estimator_args: list[str], min_steps: int
) -> None:
    """Both nodes on ``use_sim_time``, ``replay_bag --clock`` at 2x; returns once ``min_steps`` arrived."""
    sim = ["-p", "use_sim_time:=true"]
    procs = _start_pair(tmp_path, [*sim, "-p", "qos_reliability:=reliable"], [*sim, *estimator_args])
    try:
        harness.wait_for_graph(tmp_path)
        res = subprocess.run(
            [sys.executable, "-m", "running_load.nodes.replay_bag", str(bag), "--rate", "2", "--clock"],
            capture_output=True,
            text=True,
            timeout=120,
            env=dict(os.environ),
        )
        assert res.returncode == 0, res.stderr
        assert harness.wait_for(lambda: len(harness.steps) >= min_steps)
        time.sleep(1.0)
    finally:
        _stop(procs)
