"""The fault catalogue, live side (docs/reliability.md): the nodes as processes over loopback DDS."""

from __future__ import annotations

import math
import re
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from live_harness import Harness, _start, _start_pair, _stop, matched, parameter_msg  # noqa: E402
from rcl_interfaces.srv import GetParameters, SetParameters  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from sensor_msgs.msg import Imu  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402

from running_load.pipeline.config import NODE_DECLARED_PARAMS, detector_settings  # noqa: E402
from running_load.nodes.common import ns_to_stamp  # noqa: E402
from running_load.segmentation import StanceDetector  # noqa: E402
from running_load.signal.synthetic import running_stream  # noqa: E402


def _stream(duration_s: float = 10.0, seed: int = 8) -> tuple[np.ndarray, np.ndarray]:
    s = running_stream(duration_s=duration_s, start_s=1_700_000_000.0, seed=seed)
    return np.round(s.t_s * 1e9).astype(np.int64), s.accel_mps2


def _raw(t_ns: np.ndarray, acc: np.ndarray, cov0: float = 0.0, frame: str = "imu_link") -> list[bytes]:
    out = []
    for k in range(len(t_ns)):
        m = Imu()
        m.header.stamp = ns_to_stamp(int(t_ns[k]))
        m.header.frame_id = frame
        m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z = (float(v) for v in acc[k])
        m.linear_acceleration_covariance[0] = cov0
        out.append(serialize_message(m))
    return out


def _offline_touchdowns(t_ns: np.ndarray, acc: np.ndarray) -> list[int]:
    det = StanceDetector(detector_settings({}))
    return [int(round(d.stance.touchdown_s * 1e9)) for d in det.push_many(t_ns * 1e-9, acc)]


def _stance_stamps(msgs: list[JointTrajectory]) -> list[int]:
    return [m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec for m in msgs]


def _publish_paced(pub, raws: list[bytes], rate_hz: float) -> None:
    start = time.monotonic()
    for k, r in enumerate(raws):
        pub.publish(r)
        delay = start + (k + 1) / rate_hz - time.monotonic()
        if delay > 0:
            time.sleep(delay)


def _diag_values(diags: list[DiagnosticArray], prefix: str) -> dict[str, str]:
    mine = [d.status[0] for d in diags if d.status and d.status[0].name.startswith(prefix)]
    return {kv.key: kv.value for kv in mine[-1].values} if mine else {}


@pytest.mark.slow
def test_refused_samples_bursts_jumps_and_huge_frames(harness: Harness, tmp_path: Path) -> None:
    """One detector, one stream that does everything wrong in turn; the clean parts' steps all arrive."""
    stances: list[JointTrajectory] = []
    diags: list[DiagnosticArray] = []
    stance_sub = harness.node.create_subscription(
        JointTrajectory, "stance", stances.append, QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    )
    harness.node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 100)
    burst_pub = harness.node.create_publisher(
        Imu, "imu", QoSProfile(depth=30000, reliability=ReliabilityPolicy.RELIABLE)
    )
    proc = _start(
        "running_load.nodes.stance_detector",
        "-p",
        "qos_reliability:=reliable",
        "-p",
        "qos_depth:=30000",
        log=tmp_path / "det.log",
    )
    t_ns, acc = _stream(30.0)
    a, b, c = 1500, 3000, 8000
    try:
        assert harness.wait_for(
            lambda: burst_pub.get_subscription_count() >= 1
            and stance_sub.get_publisher_count() >= 1
            and matched(tmp_path / "det.log", "/stance", "subscriber"),
            20,
        )
        time.sleep(0.5)
        _publish_paced(burst_pub, _raw(t_ns[:a], acc[:a], cov0=-1.0), 5000.0)  # REP-145: not reported
        _publish_paced(burst_pub, _raw(np.zeros(b - a, dtype=np.int64), acc[a:b]), 5000.0)  # zero stamps
        # 10 MB frame_id in one message, then 10 000 messages as one burst
        _publish_paced(burst_pub, _raw(t_ns[b : b + 1], acc[b : b + 1], frame="f" * 10_000_000), 100.0)
        # the burst also carries duplicated stamps, a local reordering and a 200 ms gap
        idx = np.arange(b + 1, c + 2000)
        idx = np.insert(idx, [500, 2500, 4500], idx[[500, 2500, 4500]])  # duplicates
        idx[3000:3003] = idx[3000:3003][::-1]  # out of order by 2 samples (within reorder_window_s)
        idx = np.delete(idx, np.arange(6000, 6100))  # a 200 ms gap
        sent = np.concatenate([[b], idx])
        raws = _raw(t_ns[idx], acc[idx])
        start = time.monotonic()
        for r in raws[:10000]:
            burst_pub.publish(r)
        burst_s = time.monotonic() - start
        _publish_paced(burst_pub, raws[10000:], 2000.0)
        # then a backwards jump: the same stream again (looped replay)
        _publish_paced(burst_pub, _raw(t_ns[b : c + 2000], acc[b : c + 2000]), 2000.0)
        expected_first = _offline_touchdowns(t_ns[sent], acc[sent])
        expected = _offline_touchdowns(t_ns[b : c + 2000], acc[b : c + 2000])
        assert harness.wait_for(lambda: len(stances) >= len(expected_first) + len(expected), 60)
        time.sleep(1.5)
    finally:
        codes = _stop([proc])
        harness.node.destroy_publisher(burst_pub)
    assert codes == [0], (tmp_path / "det.log").read_text()[-3000:]
    got = _stance_stamps(stances)
    first, second = got[: len(expected_first)], got[len(expected_first) :]
    assert first == expected_first and len(expected_first) >= 30  # burst: no step lost, the same stamps
    assert len(expected_first) == len(expected) - 1  # the gap cost exactly its stance
    assert second == expected  # looped: reset, then the clean stream's steps
    assert burst_s < 2.0, burst_s
    assert all(len(m.header.frame_id) <= 256 for m in stances)
    values = _diag_values(diags, "stance_detector")
    assert values["rejected_covariance_not_reported"] == str(a) and values["rejected_zero_stamp"] == str(b - a)
    assert int(values["time_resets"]) == 1 and int(values["gaps"]) == 1
    assert int(values["dropped_duplicate"]) == 3 and int(values["dropped_out_of_order"]) == 0  # reordered, kept
    assert "callback_ms_p99" in values


def _mounted_in_g_and_clipped(range_g: float = 8.0) -> tuple[np.ndarray, np.ndarray]:
    """A stream as a badly configured wearable sends it: upside down, tilted 25 deg, in g, clipped at the range."""
    from running_load.constants import STANDARD_GRAVITY_MPS2 as G
    from running_load.signal.synthetic import rotation_matrix

    s = running_stream(duration_s=12.0, start_s=1_700_000_000.0, seed=6)
    acc = s.accel_mps2.copy()
    acc[:, 2] = G + (acc[:, 2] - G) * (range_g / 1.2)  # impacts beyond the sensor's range
    rot = rotation_matrix("y", 25) @ rotation_matrix("x", 180)
    return np.round(s.t_s * 1e9).astype(np.int64), np.clip((rot @ acc.T).T, -range_g * G, range_g * G) / G


@pytest.mark.slow
@pytest.mark.parametrize("units", ["auto", "mps2"])
def test_a_stream_in_g_upside_down_tilted_and_clipped_live_as_offline(
    units: str, harness: Harness, tmp_path: Path
) -> None:
    """Live, the same core as offline: the same stances, CLIPPED flags, units, tilt; refused when g is not allowed."""
    from running_load.signal.stance import StanceFlag

    stances: list[JointTrajectory] = []
    diags: list[DiagnosticArray] = []
    stance_sub = harness.node.create_subscription(
        JointTrajectory, "stance", stances.append, QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    )
    harness.node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 100)
    pub = harness.node.create_publisher(Imu, "imu", QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE))
    proc = _start(
        "running_load.nodes.stance_detector",
        "-p",
        "qos_reliability:=reliable",
        "-p",
        "qos_depth:=10000",
        "-p",
        "accel_range_g:=8.0",
        "-p",
        f"accel_units:={units}",
        log=tmp_path / "det.log",
    )
    t_ns, acc_g = _mounted_in_g_and_clipped()
    det = StanceDetector(detector_settings({"accel_range_g": 8.0, "accel_units": units}))
    expected = det.push_many(t_ns * 1e-9, acc_g)
    try:
        assert harness.wait_for(
            lambda: pub.get_subscription_count() >= 1
            and stance_sub.get_publisher_count() >= 1
            and matched(tmp_path / "det.log", "/stance", "subscriber"),
            20,
        )
        time.sleep(0.5)
        _publish_paced(pub, _raw(t_ns, acc_g), 2500.0)
        assert harness.wait_for(lambda: len(stances) >= len(expected), 30)
        n_diag = len(diags)
        assert harness.wait_for(lambda: len(diags) >= n_diag + 2, 10)  # a report after the last sample
    finally:
        codes = _stop([proc])
        harness.node.destroy_publisher(pub)
    assert codes == [0], (tmp_path / "det.log").read_text()[-3000:]
    statuses = [d.status[0] for d in diags if d.status and d.status[0].name.startswith("stance_detector")]
    status, streaming = statuses[-1], [st for st in statuses if st.message != "no IMU data"][-1]
    values = {kv.key: kv.value for kv in status.values}  # the last report: every sample counted
    assert _stance_stamps(stances) == [int(round(d.stance.touchdown_s * 1e9)) for d in expected]
    if units == "mps2":  # REP-145 asked for: refused, named, every sample counted
        assert expected == [] and stances == []
        assert status.level == b"\x02" and "stream in g" in status.message
        # every sample but the two that the 4 ms reorder window still holds at 500 Hz
        assert values["dropped_units_refused"] == str(det.counters.dropped_units_refused) == str(len(t_ns) - 2)
        return
    assert len(expected) >= 30
    flags = [int(m.points[0].effort[2]) for m in stances]
    assert flags == [int(d.stance.flags) for d in expected]
    assert all(f & StanceFlag.CLIPPED for f in flags)  # every impact reached the range
    assert streaming.level == b"\x01" and "input in g converted" in streaming.message
    assert values["units"] == "g" and values["upside_down"] == "True"
    assert float(values["tilt_deg"]) == pytest.approx(det.status.tilt_deg, abs=1e-3) and 20 < det.status.tilt_deg < 40


@pytest.mark.slow
def test_detector_restarted_mid_stream_discards_the_partial_stance(harness: Harness, tmp_path: Path) -> None:
    stances: list[JointTrajectory] = []
    stance_sub = harness.node.create_subscription(
        JointTrajectory, "stance", stances.append, QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    )
    s = running_stream(duration_s=16.0, start_s=1_700_000_000.0, seed=9)
    t_ns, acc = np.round(s.t_s * 1e9).astype(np.int64), s.accel_mps2
    k = int(np.searchsorted(s.touchdowns_s, s.t_s[len(s.t_s) // 2]))
    half = int(np.searchsorted(s.t_s, 0.5 * (s.touchdowns_s[k] + s.toeoffs_s[k])))  # mid-stance: must not be reported
    args = ["-p", "qos_reliability:=reliable"]
    proc = _start("running_load.nodes.stance_detector", *args, log=tmp_path / "det1.log")
    try:
        harness.wait_for_graph_of(stance_sub, tmp_path / "det1.log")
        harness.publish(t_ns[:half], acc[:half])
        assert harness.wait_for(lambda: len(stances) >= 8, 20)
    finally:
        _stop([proc])
    n_first = len(stances)
    proc = _start("running_load.nodes.stance_detector", *args, log=tmp_path / "det2.log")
    try:
        harness.wait_for_graph_of(stance_sub, tmp_path / "det2.log")
        harness.publish(t_ns[half:], acc[half:])
        expected = _offline_touchdowns(t_ns[half:], acc[half:])
        assert harness.wait_for(lambda: len(stances) >= n_first + len(expected), 30)
        time.sleep(0.5)
    finally:
        _stop([proc])
    assert _stance_stamps(stances[n_first:]) == expected and len(expected) >= 8
    assert _stance_stamps(stances[n_first:])[0] > int(round(s.toeoffs_s[k] * 1e9))  # the cut stance is gone


@pytest.mark.slow
def test_stances_that_reached_no_subscriber_are_counted(harness: Harness, tmp_path: Path) -> None:
    """A detector whose stance topic nobody matched says so at exit (and in /diagnostics), stance by stance."""
    diags: list[DiagnosticArray] = []
    harness.node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 100)
    proc = _start(
        "running_load.nodes.stance_detector",
        "-p",
        "qos_reliability:=reliable",
        "-p",
        "diagnostics_period_s:=0.5",
        log=tmp_path / "det.log",
    )
    log = tmp_path / "det.log"
    try:
        assert harness.wait_for(lambda: harness.pub.get_subscription_count() >= 1, 30)
        t_ns, acc = _stream(4.0)
        harness.publish(t_ns, acc, rate_factor=2.0)
        assert harness.wait_for(lambda: "]: stance " in log.read_text(), 10)
        time.sleep(0.3)
    finally:
        codes = _stop([proc])
    assert codes == [0], log.read_text()[-2000:]
    exit_line = log.read_text().strip().splitlines()[-1]
    m = re.search(r"(\d+) stances published \((\d+) before any subscriber matched\)", exit_line)
    assert m and int(m.group(1)) == int(m.group(2)) >= 5, exit_line
    assert "subscriber(s) matched" not in log.read_text()
    # /diagnostics said it while it happened: WARN, the count, no subscriber
    warned = [
        d.status[0]
        for d in diags
        if d.status
        and d.status[0].name.startswith("stance_detector")
        and "no subscriber on /stance" in d.status[0].message
    ]
    assert warned and all(s.level == DiagnosticStatus.WARN for s in warned)
    values = _diag_values(diags, "stance_detector")
    assert (
        values["stance_subscribers"] == "0"
        and int(values["stances_published_unheard"]) == int(values["stances_published"]) >= 1
    )


def _bad_values(spec) -> list:
    d = spec.default
    if isinstance(d, bool):
        return ["yes", 1.5]
    if isinstance(d, (int, float)) and not isinstance(d, bool):
        vals = [float("nan"), "text"] if isinstance(d, float) else [1.5, "text"]
        if spec.low is not None:
            vals.append(type(d)(spec.low - (1 if isinstance(d, int) else abs(spec.low) * 0.5 + 1.0)))
        if spec.high is not None:
            vals.append(type(d)(spec.high * 2 + 1))
        return vals
    if isinstance(d, tuple):
        return [[float("nan")] * max(1, len(d)), "text"]
    if spec.choices:
        return ["not-a-choice", 3]
    return [3]  # free strings: only a wrong type is wrong


@pytest.mark.slow
def test_every_parameter_set_out_of_range_or_nan_is_rejected_and_changes_nothing(
    harness: Harness, tmp_path: Path
) -> None:
    procs = _start_pair(tmp_path, ["-p", "qos_reliability:=reliable"], ["-p", "body_mass_kg:=70.0"])
    tried = 0
    try:
        harness.wait_for_graph(tmp_path)
        for node, specs in NODE_DECLARED_PARAMS.items():
            names = [s.name for s in specs]
            before = harness.call(GetParameters, f"/{node}/get_parameters", GetParameters.Request(names=names)).values
            for spec in specs:
                for bad in _bad_values(spec):
                    res = harness.call(
                        SetParameters,
                        f"/{node}/set_parameters",
                        SetParameters.Request(parameters=[parameter_msg(spec.name, bad)]),
                    )
                    assert not res.results[0].successful, (node, spec.name, bad)
                    assert res.results[0].reason, (node, spec.name)
                    tried += 1
            # an inconsistent pair, each value valid alone
            pair = ("min_contact_s", "max_contact_s") if node == "stance_detector" else ("lam_min", "lam_max")
            res = harness.call(
                SetParameters,
                f"/{node}/set_parameters",
                SetParameters.Request(parameters=[parameter_msg(pair[0], 0.9 if node == "stance_detector" else 30.0)]),
            )
            assert not res.results[0].successful and pair[0] in res.results[0].reason
            after = harness.call(GetParameters, f"/{node}/get_parameters", GetParameters.Request(names=names)).values
            assert [str(v) for v in after] == [str(v) for v in before], node
        # and the nodes still work: steps flow
        t_ns, acc = _stream(6.0)
        harness.publish(t_ns, acc)
        assert harness.wait_for(lambda: len(harness.steps) >= 8, 30)
    finally:
        codes = _stop(procs)
    assert codes == [0, 0]
    assert tried >= 150
    assert not any(math.isinf(v) for m in harness.steps for v in m.position)  # NaN marks 'not available'; never Inf


@pytest.mark.slow
def test_a_node_started_with_invalid_parameters_says_why_and_exits_2(tmp_path: Path) -> None:
    import subprocess
    import sys

    res = subprocess.run(
        [sys.executable, "-m", "running_load.nodes.load_estimator", "--ros-args", "-p", "model:=linear_transfer"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 2 and "needs lt_coefficients" in res.stderr and "Traceback" not in res.stderr


@pytest.mark.slow
def test_an_irregular_rhythm_is_reported_live_and_clears(harness: Harness, tmp_path: Path) -> None:
    """/diagnostics says WARN "irregular rhythm" while the step times jump, and clears once they settle."""
    from helpers import stumbling_stream

    diags: list[DiagnosticArray] = []
    stances: list[JointTrajectory] = []
    harness.node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 100)
    stance_sub = harness.node.create_subscription(
        JointTrajectory, "stance", stances.append, QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    )
    pub = harness.node.create_publisher(Imu, "imu", QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE))
    proc = _start(
        "running_load.nodes.stance_detector",
        "-p",
        "qos_reliability:=reliable",
        "-p",
        "qos_depth:=10000",
        log=tmp_path / "det.log",
    )
    t0 = 1_700_000_000.0
    t_s, acc = stumbling_stream(n_steps=30, seed=1, start_s=t0)
    steady = running_stream(duration_s=12.0, start_s=float(t_s[-1]) + 0.002, seed=3)
    t_all = np.concatenate([t_s, steady.t_s])
    acc_all = np.concatenate([acc, steady.accel_mps2])
    t_ns = np.round(t_all * 1e9).astype(np.int64)
    det = StanceDetector(detector_settings({}))
    expected = det.push_many(t_ns * 1e-9, acc_all)
    try:
        assert harness.wait_for(
            lambda: pub.get_subscription_count() >= 1
            and stance_sub.get_publisher_count() >= 1
            and matched(tmp_path / "det.log", "/stance", "subscriber"),
            20,
        )
        time.sleep(0.5)
        n_stumble = len(t_s)
        _publish_paced(pub, _raw(t_ns[:n_stumble], acc_all[:n_stumble]), 1000.0)
        n_during = len(diags)
        _publish_paced(pub, _raw(t_ns[n_stumble:], acc_all[n_stumble:]), 1000.0)
        assert harness.wait_for(lambda: len(stances) >= len(expected), 30)
        n_diag = len(diags)
        assert harness.wait_for(lambda: len(diags) >= n_diag + 1, 10)
    finally:
        codes = _stop([proc])
        harness.node.destroy_publisher(pub)
    assert codes == [0], (tmp_path / "det.log").read_text()[-3000:]
    assert _stance_stamps(stances) == [int(round(d.stance.touchdown_s * 1e9)) for d in expected]  # none invented

    def streaming(batch: list[DiagnosticArray]) -> list:
        mine = [d.status[0] for d in batch if d.status and d.status[0].name.startswith("stance_detector")]
        return [st for st in mine if st.message != "no IMU data"]

    stumbling = streaming(diags[:n_during])[-1]  # the report at the end of the stumbling part
    assert stumbling.level == b"\x01" and "irregular rhythm" in stumbling.message, stumbling.message
    settled = streaming(diags[n_during:])[-1]  # the last report while the steady part streamed
    assert "irregular" not in settled.message and settled.level == b"\x00", settled.message
