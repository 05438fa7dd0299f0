"""Live pipeline latency and CPU: both nodes as processes, a synthetic 500 Hz stream published here.

Latency: from the wall time this process published the first sample stamped at or after a step's
toe-off, to the wall time the step summary arrived here (so it includes the detector's need to see
some samples after toe-off, the fit and DDS). The toe-off is the detector's own estimate (the
step's ``toeoff_stamp_s``), and beside it the true one: the simulator's, or the force's 20 N
crossing on the real sample, so that an estimate's error does not pass for latency. CPU: the
nodes' user+system time from /proc over the run, as a share of one core. Steps lost: true
contacts minus summaries received. Printed, never asserted (the machine is shared).
"""

from __future__ import annotations

import argparse
import bisect
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", "59")

import rclpy  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from sensor_msgs.msg import Imu, JointState  # noqa: E402

from running_load.nodes.common import ns_to_stamp  # noqa: E402
from running_load.evaluation.reference import reference_contacts  # noqa: E402
from running_load.io.csv_recording import read_csv_recording  # noqa: E402
from running_load.segmentation import DetectorSettings, StanceDetector  # noqa: E402
from running_load.signal.synthetic import running_stream  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

TICK = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as fh:
        parts = fh.read().rsplit(")", 1)[1].split()
    return (int(parts[11]) + int(parts[12])) / TICK


def run(
    rate_factor: float,
    t_s: np.ndarray,
    accel_mps2: np.ndarray,
    expected: int,
    true_toeoffs_s: np.ndarray,
    detector_args: Sequence[str] = (),
) -> dict[str, float]:
    """Publish the stream at ``rate_factor`` through both nodes; latencies of the steps received."""
    env = dict(os.environ)
    det_params = [a for kv in ["qos_reliability:=reliable", *detector_args] for a in ("-p", kv)]
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "running_load.nodes.stance_detector", "--ros-args", *det_params],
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
    node = Node(f"bench_live_{int(rate_factor * 10)}")
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(Imu, "imu", qos)
    arrivals: list[tuple[float, float, float]] = []  # (wall, toe-off stamp, declaring sample's stamp)

    def on_step(m: JointState) -> None:
        d = dict(zip(m.name, m.position))
        arrivals.append((time.monotonic(), d["toeoff_stamp_s"], d["declared_stamp_s"]))

    node.create_subscription(JointState, "step", on_step, qos)
    diag: dict[str, float] = {}

    def on_diag(m: DiagnosticArray) -> None:
        for st in m.status:
            if "load estimation" in st.name:
                for kv in st.values:
                    if kv.key in ("processing_latency_ms_median", "callback_ms_p99", "fit_time_ms_median"):
                        diag["estimator_" + kv.key] = float(kv.value)

    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    th = threading.Thread(target=ex.spin, daemon=True)
    th.start()
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and (pub.get_subscription_count() < 1 or node.count_publishers("step") < 1):
            time.sleep(0.05)
        time.sleep(1.0)
        # serialised before the clock starts: a sensor driver does not build Python objects, and
        # this process must not steal the cores it is measuring
        frames = []
        for k in range(len(t_s)):
            m = Imu()
            m.header.stamp = ns_to_stamp(int(round(t_s[k] * 1e9)))
            m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z = (
                float(v) for v in accel_mps2[k]
            )
            frames.append(serialize_message(m))
        cpu0 = [cpu_seconds(p.pid) for p in procs]
        sent_wall = np.empty(len(t_s))
        start = time.monotonic()
        for k in range(len(t_s)):
            sent_wall[k] = time.monotonic()
            pub.publish(frames[k])
            delay = start + (k + 1) / (500.0 * rate_factor) - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        elapsed = time.monotonic() - start
        time.sleep(2.0)
        cpu1 = [cpu_seconds(p.pid) for p in procs]
    finally:
        for p in procs:
            p.send_signal(signal.SIGINT)
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
        ex.shutdown()
        th.join(timeout=5)
        node.destroy_node()
    stamps = list(t_s)
    lat, lat_true, proc = [], [], []
    warm_end = t_s[0] + 1.5  # steps seen during the detector's warm-up are declared when it ends
    for wall, toe, declared in arrivals:
        if toe < warm_end:
            continue
        k = bisect.bisect_left(stamps, toe)
        j = bisect.bisect_left(stamps, declared - 1e-7)
        if k < len(stamps):
            lat.append((wall - sent_wall[k]) * 1e3)
        near = int(np.argmin(np.abs(true_toeoffs_s - toe))) if len(true_toeoffs_s) else -1
        if near >= 0 and abs(true_toeoffs_s[near] - toe) < 0.08:
            k_true = bisect.bisect_left(stamps, true_toeoffs_s[near])
            if k_true < len(stamps):
                lat_true.append((wall - sent_wall[k_true]) * 1e3)
        if j < len(stamps):
            proc.append((wall - sent_wall[j]) * 1e3)
    lat_a = np.array(lat) if lat else np.array([np.nan])
    proc_a = np.array(proc) if proc else np.array([np.nan])
    true_a = np.array(lat_true) if lat_true else np.array([np.nan])
    return {
        "rate": rate_factor,
        "steps": len(arrivals),
        "expected": expected,
        "lat_first": float(lat_a[0]),  # the session's first step: the kernels were loaded at the node's start
        "lat_median": float(np.median(lat_a)),
        "lat_p99": float(np.percentile(lat_a, 99)),
        "true_median": float(np.median(true_a)),
        "true_p99": float(np.percentile(true_a, 99)),
        "proc_median": float(np.median(proc_a)),
        "proc_p99": float(np.percentile(proc_a, 99)),
        "cpu_detector": 100 * (cpu1[0] - cpu0[0]) / elapsed,
        "cpu_estimator": 100 * (cpu1[1] - cpu0[1]) / elapsed,
        **diag,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="stream length (s of sensor time)")
    args = parser.parse_args()
    rclpy.init()
    try:
        rows = []
        for rate, seconds in ((1.0, args.seconds), (5.0, 2 * args.seconds), (10.0, 3 * args.seconds)):
            s = running_stream(duration_s=seconds, start_s=1_700_000_000.0, seed=11)
            # the steps expected: those the offline core finds in the same samples (no flush: a
            # live node never ends, so the last contact may not be declared)
            expected = len(StanceDetector().push_many(s.t_s, s.accel_mps2))
            rows.append({"stream": "synthetic", **run(rate, s.t_s, s.accel_mps2, expected, s.toeoffs_s)})
        # the bundled real recordings (sacrum, treadmill), one after the other as one stream with the
        # demo's mounting; the steps expected are those the offline core finds in the same samples
        t_all, a_all, to_all = [], [], []
        # three passes over both files (stamps moved on): 84 steps, but 28 distinct stances, each
        # three times, so the p99 is the worst of those 28 (its three copies)
        recs = [read_csv_recording(path) for path in sorted((ROOT / "data" / "sample").glob("*.csv"))]
        for k, rec in enumerate(recs * 3):
            t_k = 1_700_000_000.0 + 10.0 * k + rec.t_s - rec.t_s[0]
            t_all.append(t_k)
            a_all.append(rec.accel_mps2)
            if rec.force_n is not None:
                to_all.extend(c.toeoff_s for c in reference_contacts(t_k, rec.force_n))
        t_real, a_real = np.concatenate(t_all), np.concatenate(a_all)
        real_args = ("vertical_axis:=z", "ap_axis:=x")
        core = StanceDetector(DetectorSettings(vertical_axis="z", ap_axis="x"))
        expected_real = len(core.push_many(t_real, a_real))
        for rate in (1.0, 5.0):
            rows.append({
                "stream": "bundled real sample",
                **run(rate, t_real, a_real, expected_real, np.array(to_all), real_args),
            })
    finally:
        rclpy.try_shutdown()
    print("live pipeline (two node processes, DDS on loopback, 500 Hz):")
    for r in rows:
        print(
            f"  {r['stream']}, {r['rate']:.0f}x: {r['steps']} of {r['expected']} steps received, latency toe-off sample"
            f" -> summary median {r['lat_median']:.1f} ms, p99 {r['lat_p99']:.1f} ms, first step {r['lat_first']:.1f}"
            f" ms (from the true toe-off: median {r['true_median']:.1f} ms, p99 {r['true_p99']:.1f} ms; declaring"
            f" sample -> summary median {r['proc_median']:.1f} ms, p99 {r['proc_p99']:.1f} ms); CPU detector"
            f" {r['cpu_detector']:.0f} %, estimator {r['cpu_estimator']:.0f} % of one core; in the estimator, stance"
            f" received -> summary published median {r.get('estimator_processing_latency_ms_median', float('nan')):.1f}"
            f" ms (last diagnostics window), fit {r.get('estimator_fit_time_ms_median', float('nan')):.1f} ms"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
