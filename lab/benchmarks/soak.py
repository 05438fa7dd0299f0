"""Soak (``make soak``, not in CI): hours of 500 Hz synthetic running through both live nodes.

The stream is published here, pre-serialised, at ``--rate`` times real time (reliable QoS, deep
queues: a soak measures the nodes, not DDS's drops). Printed, never asserted:

* resident memory of each node after warm-up and at the end (``/proc/PID/status`` VmRSS), and
  the growth in between (target < 5 MB);
* stances and steps received against the stances the offline detector finds in the same
  samples (steps lost);
* the nodes' p99 and max callback time from their ``/diagnostics``.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", "63")

import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from sensor_msgs.msg import Imu, JointState  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402

from running_load.nodes.common import ns_to_stamp  # noqa: E402
from running_load.segmentation import DetectorSettings, StanceDetector  # noqa: E402
from running_load.signal.synthetic import running_stream  # noqa: E402


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hours", type=float, default=2.0)
    parser.add_argument("--rate", type=float, default=5.0, help="replay speed (x real time)")
    parser.add_argument("--warmup-min", type=float, default=5.0, help="stream minutes before the memory baseline")
    args = parser.parse_args()
    duration_s = args.hours * 3600.0
    print(f"generating {args.hours:g} h of 500 Hz running ...", flush=True)
    s = running_stream(duration_s=duration_s, start_s=1_700_000_000.0, seed=2, jitter_s=0.005)
    t_ns = np.round(s.t_s * 1e9).astype(np.int64)
    acc = s.accel_mps2
    det = StanceDetector(DetectorSettings())
    expected = 0
    for k in range(0, len(t_ns), 50_000):
        expected += len(det.push_many(t_ns[k : k + 50_000] * 1e-9, acc[k : k + 50_000]))
    print(f"{len(t_ns)} samples; the offline detector finds {expected} stances", flush=True)

    env = dict(os.environ)
    deep = ["-p", "qos_reliability:=reliable", "-p", "qos_depth:=20000"]
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "running_load.nodes.stance_detector", "--ros-args", *deep],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        ),
        subprocess.Popen(
            [sys.executable, "-m", "running_load.nodes.load_estimator", "--ros-args", "-p", "body_mass_kg:=70.0"],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        ),
    ]
    rclpy.init()
    node = Node("soak")
    reliable = QoSProfile(depth=20000, reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(Imu, "imu", reliable)
    counts = {"stance": 0, "step": 0}
    diags: dict[str, dict[str, str]] = {}
    worst: dict[str, float] = {}

    def on_diag(arr: DiagnosticArray) -> None:
        for st in arr.status:
            values = {kv.key: kv.value for kv in st.values}
            diags[st.name] = values
            if "callback_ms_p99" in values and values["callback_ms_p99"] != "nan":
                worst[st.name] = max(worst.get(st.name, 0.0), float(values["callback_ms_p99"]))

    node.create_subscription(
        JointTrajectory, "stance", lambda _m: counts.__setitem__("stance", counts["stance"] + 1), reliable
    )
    node.create_subscription(JointState, "step", lambda _m: counts.__setitem__("step", counts["step"] + 1), reliable)
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 100)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    spinner = threading.Thread(target=ex.spin, daemon=True)
    spinner.start()
    deadline = time.monotonic() + 30
    while (pub.get_subscription_count() < 1 or node.count_publishers("step") < 1) and time.monotonic() < deadline:
        time.sleep(0.1)
    time.sleep(1.0)

    msg = Imu()
    msg.header.frame_id = "imu_link"
    rate_hz = 500.0 * args.rate
    warm_k = int(args.warmup_min * 60 * 500)
    baseline: list[float] = []
    samples: list[tuple[float, float, float]] = []
    start = time.monotonic()
    next_report = start
    for k in range(len(t_ns)):
        msg.header.stamp = ns_to_stamp(int(t_ns[k]))
        msg.linear_acceleration.x, msg.linear_acceleration.y, msg.linear_acceleration.z = (
            float(acc[k, 0]),
            float(acc[k, 1]),
            float(acc[k, 2]),
        )
        pub.publish(serialize_message(msg))
        if k == warm_k:
            baseline = [rss_mb(p.pid) for p in procs]
        now = time.monotonic()
        if now >= next_report:
            samples.append((t_ns[k] * 1e-9 - t_ns[0] * 1e-9, *[rss_mb(p.pid) for p in procs]))
            print(
                f"stream {samples[-1][0] / 60:6.1f} min: RSS detector {samples[-1][1]:.1f} MB, estimator"
                f" {samples[-1][2]:.1f} MB; stances {counts['stance']}, steps {counts['step']}",
                flush=True,
            )
            next_report = now + 60.0
        delay = start + (k + 1) / rate_hz - now
        if delay > 0:
            time.sleep(delay)
    wall = time.monotonic() - start
    deadline = time.monotonic() + 60
    while counts["step"] < expected and time.monotonic() < deadline:
        time.sleep(0.5)
    time.sleep(3.0)
    final = [rss_mb(p.pid) for p in procs]
    for p in procs:
        p.send_signal(signal.SIGINT)
    for p in procs:
        p.wait(timeout=30)
    ex.shutdown()
    spinner.join(timeout=5)
    node.destroy_node()
    rclpy.try_shutdown()
    print()
    print(f"soak: {args.hours:g} h of 500 Hz stream ({len(t_ns)} messages) at {args.rate:g}x in {wall / 60:.1f} min")
    for name, b, f in zip(("stance_detector", "load_estimator"), baseline or final, final):
        print(
            f"  {name}: RSS after {args.warmup_min:g} min warm-up {b:.1f} MB, at the end {f:.1f} MB, growth"
            f" {f - b:+.2f} MB"
        )
    print(
        f"  stances received {counts['stance']} of {expected} (lost {expected - counts['stance']}); steps received"
        f" {counts['step']}"
    )
    for name, values in diags.items():
        print(
            f"  {name}: callback p99 last {values.get('callback_ms_p99')} ms, worst p99 over the run"
            f" {worst.get(name, float('nan')):.2f} ms, max"
            f" {values.get('callback_ms_max', values.get('processing_latency_ms_max'))} ms"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
