"""The live nodes over real DDS (loopback only): same steps as the offline core, parameters.

The nodes run as their own processes (``python -m running_load.nodes.*``), as ``ros2 run`` starts
them; the test process publishes the IMU stream and listens to the outputs.
"""

from __future__ import annotations

import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from live_harness import (  # noqa: E402
    Harness,
    _start_pair,
    _stop,
    parameter_msg,
    replay_with_sim_time,
)
from rcl_interfaces.srv import GetParameters, SetParameters  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import Imu  # noqa: E402

from running_load.pipeline.config import detector_settings, load_model  # noqa: E402
from running_load.pipeline.steps import StepPipeline  # noqa: E402
from running_load.segmentation import StanceDetector  # noqa: E402
from running_load.signal.stance import StanceFlag  # noqa: E402
from running_load.signal.synthetic import running_stream  # noqa: E402


def _stream() -> tuple[np.ndarray, np.ndarray]:
    s = running_stream(duration_s=8.0, start_s=1_700_000_000.0, seed=5)
    t_ns = np.round(s.t_s * 1e9).astype(np.int64)
    return t_ns, s.accel_mps2


@pytest.mark.slow
def test_live_nodes_time_a_pitching_pelvis_at_its_centre(harness: Harness, tmp_path: Path) -> None:
    """With a gyro, live and offline both time a pelvis-worn sensor's events at the pelvis' centre: the same steps."""
    s = running_stream(duration_s=8.0, start_s=1_700_000_000.0, seed=5, noise_g=0.0)
    t_ns = np.round(s.t_s * 1e9).astype(np.int64)
    t = t_ns * 1e-9
    rel = s.t_s - s.t_s[0]
    gyro = np.zeros_like(s.accel_mps2)
    gyro[:, 1] = np.gradient(0.12 * np.sin(2 * np.pi * rel / 0.36 + 2.4), rel)  # pitch, once per step
    r = np.array([-0.08, 0.0, 0.0])  # the sensor 8 cm behind the centre
    acc = s.accel_mps2 + np.cross(np.gradient(gyro, rel, axis=0), r) + np.cross(gyro, np.cross(gyro, r))
    procs = _start_pair(tmp_path, ["-p", "qos_reliability:=reliable"], ["-p", "body_mass_kg:=70.0"])
    try:
        harness.wait_for_graph(tmp_path)
        harness.publish(t_ns, acc, rate_factor=2.0, gyro=gyro)
        offline = StepPipeline(StanceDetector(detector_settings({})), load_model({}), 70.0).push_many(t, acc, gyro=gyro)
        harness.wait_for(lambda: len(harness.steps) >= len(offline), 30)
        time.sleep(0.5)
    finally:
        codes = _stop(procs)
    assert codes == [0, 0], (tmp_path / "det.log").read_text()[-2000:]
    at_sensor = StepPipeline(StanceDetector(detector_settings({})), load_model({}), 70.0).push_many(t, acc)
    live = [(m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec) * 1e-9 for m in harness.steps]
    assert len(live) == len(offline) >= 16
    assert live == [o.stance.touchdown_s for o in offline]  # as the offline test: the same encoded stamps
    # the transfer is at work: the sensor's own toe-offs lie elsewhere
    assert len(at_sensor) == len(offline)
    assert np.mean(np.abs([a.stance.toeoff_s - o.stance.toeoff_s for a, o in zip(at_sensor, offline)])) > 5e-3


def _exit_lines(tmp_path: Path) -> str:
    """The nodes' last log lines (their exit lines: samples, stances and steps counted)."""
    return " | ".join((tmp_path / log).read_text().strip().splitlines()[-1] for log in ("det.log", "est.log"))


@pytest.mark.slow
def test_live_nodes_give_the_offline_steps(harness: Harness, tmp_path: Path) -> None:
    procs = _start_pair(tmp_path, ["-p", "qos_reliability:=reliable"], ["-p", "body_mass_kg:=70.0"])
    try:
        harness.wait_for_graph(tmp_path)
        t_ns, acc = _stream()
        harness.publish(t_ns, acc, rate_factor=2.0)
        # offline: the same samples (the stamps as the node sees them), no end-of-stream flush
        pipe = StepPipeline(StanceDetector(detector_settings({})), load_model({}), 70.0)
        offline = pipe.push_many(t_ns * 1e-9, acc)
        harness.wait_for(lambda: len(harness.steps) >= len(offline), 30)
        time.sleep(0.5)
    finally:
        codes = _stop(procs)
    assert codes == [0, 0], (tmp_path / "det.log").read_text()[-2000:] + (tmp_path / "est.log").read_text()[-2000:]
    live = harness.steps
    # on a shortfall, the nodes' exit lines say which link lost them (samples, stances, steps)
    assert len(live) == len(offline) >= 16, _exit_lines(tmp_path)
    for msg, off in zip(live, offline):
        td_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        # the offline stance went through the same encoding: its stamp is this one, in seconds
        assert td_ns * 1e-9 == off.stance.touchdown_s
        d = dict(zip(msg.name, msg.position))
        for key, value in off.features.as_dict().items():
            if key in ("touchdown_s", "toeoff_s"):
                continue
            if math.isnan(value):
                assert math.isnan(d[key]), key
            else:
                assert d[key] == pytest.approx(value, rel=1e-9, abs=1e-9), key
    # an impact peak only for the steps whose estimate has a transient (flag 32 on the others), at its time
    with_transient = [o for o in offline if o.features.has_impact_transient]
    assert len(harness.impact_peaks) == len(with_transient)
    for msg, off in zip(harness.impact_peaks, with_transient):
        stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        assert stamp_ns == int(round((off.stance.touchdown_s + off.features.impact_peak_time_s) * 1e9))
    assert all(o.flags & StanceFlag.NO_IMPACT_TRANSIENT for o in offline if not o.features.has_impact_transient)
    # one grf message per model sample, in newtons, stamped in sensor time
    n_samples = sum(len(o.estimate.t_s) for o in offline)
    assert len(harness.grf) == n_samples
    g0 = harness.grf[0]
    assert g0.header.stamp.sec * 1_000_000_000 + g0.header.stamp.nanosec == int(round(offline[0].estimate.t_s[0] * 1e9))
    assert g0.wrench.force.z == pytest.approx(offline[0].estimate.grf_per_kg[0] * 70.0, rel=1e-9, abs=1e-6)


@pytest.mark.slow
def test_params_file_is_applied_and_live_changes_take_effect(harness: Harness, tmp_path: Path) -> None:
    params = tmp_path / "params.yaml"
    params.write_text(
        "stance_detector:\n  ros__parameters:\n    qos_reliability: reliable\n    min_step_s: 0.25\n   "
        " not_a_parameter: 3\nload_estimator:\n  ros__parameters:\n    body_mass_kg: 60.0\n    model: direct_balanced\n"
    )
    procs = _start_pair(tmp_path, ["--params-file", str(params)], ["--params-file", str(params)])
    try:
        harness.wait_for_graph(tmp_path)
        got = harness.call(
            GetParameters, "/stance_detector/get_parameters", GetParameters.Request(names=["min_step_s"])
        )
        assert got.values[0].double_value == pytest.approx(0.25)
        got = harness.call(
            GetParameters, "/load_estimator/get_parameters", GetParameters.Request(names=["model", "body_mass_kg"])
        )
        assert got.values[0].string_value == "direct_balanced" and got.values[1].double_value == 60.0
        # invalid changes are rejected with a reason and change nothing
        res = harness.call(
            SetParameters,
            "/stance_detector/set_parameters",
            SetParameters.Request(parameters=[parameter_msg("min_contact_s", 0.6)]),
        )
        assert not res.results[0].successful and "min_contact_s" in res.results[0].reason
        res = harness.call(
            SetParameters,
            "/load_estimator/set_parameters",
            SetParameters.Request(parameters=[parameter_msg("body_mass_kg", float("nan"))]),
        )
        assert not res.results[0].successful
        res = harness.call(
            SetParameters,
            "/load_estimator/set_parameters",
            SetParameters.Request(parameters=[parameter_msg("model", "knee")]),
        )
        assert not res.results[0].successful
        got = harness.call(
            GetParameters, "/load_estimator/get_parameters", GetParameters.Request(names=["body_mass_kg", "model"])
        )
        assert got.values[0].double_value == 60.0 and got.values[1].string_value == "direct_balanced"
        # first half of the stream at 60 kg, then a live change to 80 kg
        t_ns, acc = _stream()
        half = len(t_ns) // 2
        harness.publish(t_ns[:half], acc[:half])
        assert harness.wait_for(lambda: len(harness.steps) >= 5)
        n_before = len(harness.steps)
        res = harness.call(
            SetParameters,
            "/load_estimator/set_parameters",
            SetParameters.Request(parameters=[parameter_msg("body_mass_kg", 80.0)]),
        )
        assert res.results[0].successful
        harness.publish(t_ns[half:], acc[half:])
        assert harness.wait_for(lambda: len(harness.steps) >= n_before + 5)
        time.sleep(0.5)
    finally:
        _stop(procs)
    masses = [dict(zip(m.name, m.position))["body_mass_kg"] for m in harness.steps]
    assert set(masses[:n_before]) == {60.0} and masses[-1] == 80.0
    d = dict(zip(harness.steps[-1].name, harness.steps[-1].position))
    assert d["active_peak_n"] == pytest.approx(d["active_peak_per_kg"] * 80.0)
    assert not any(k.startswith("param.lam") for k in d)  # direct_balanced from the file, not msd
    assert "not_a_parameter" in (tmp_path / "det.log").read_text()  # unknown key reported


@pytest.mark.slow
def test_without_body_mass_no_newtons(harness: Harness, tmp_path: Path) -> None:
    procs = _start_pair(tmp_path, ["-p", "qos_reliability:=reliable"], ["-p", "model:=direct"])
    try:
        harness.wait_for_graph(tmp_path)
        t_ns, acc = _stream()
        harness.publish(t_ns[:2500], acc[:2500])
        assert harness.wait_for(lambda: len(harness.steps) >= 4)
        time.sleep(0.5)
    finally:
        _stop(procs)
    assert harness.grf == []
    d = dict(zip(harness.steps[0].name, harness.steps[0].position))
    assert math.isnan(d["active_peak_n"]) and d["active_peak_bw"] > 1.0
    assert "body_mass_kg is not set" in (tmp_path / "est.log").read_text()


@pytest.mark.slow
def test_bag_replay_with_sim_time(harness: Harness, tmp_path: Path) -> None:
    """Replay_bag --clock drives nodes run with use_sim_time.

    Outputs stay in sensor time and equal reprocess_bag's on the same bag; /diagnostics follows /clock.
    """
    from diagnostic_msgs.msg import DiagnosticArray

    from running_load.io.bags import write_recording_bag

    t_ns, acc = _stream()
    bag = tmp_path / "run"
    write_recording_bag(bag, t_ns[:2500] * 1e-9, acc[:2500])
    diags: list[DiagnosticArray] = []
    harness.node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 10)
    replay_with_sim_time(harness, tmp_path, bag, ["-p", "body_mass_kg:=70.0"], 5)
    # the same bag through reprocess_bag's pipeline: the same steps (it also completes, at the end of
    # the recording, a stance that the live detector still waits on)
    from running_load.offline.reprocess import reprocess

    offline = reprocess(bag, None, detector_settings({}), load_model({}), 70.0).steps
    assert 0 <= len(offline) - len(harness.steps) <= 1 and len(harness.steps) >= 5
    for msg, off in zip(harness.steps, offline):
        assert (msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec) * 1e-9 == off.stance.touchdown_s
        d = dict(zip(msg.name, msg.position))
        for key, value in off.features.as_dict().items():
            if key not in ("touchdown_s", "toeoff_s") and not math.isnan(value):
                assert d[key] == pytest.approx(value, rel=1e-9, abs=1e-9), key
    # diagnostics stamped by the node clock = /clock = the bag's time (2023), not the wall clock
    sim_stamps = [d.header.stamp.sec for d in diags if d.status and d.status[0].name.startswith("stance_detector")]
    assert sim_stamps and all(abs(s - 1_700_000_000) < 60 for s in sim_stamps[-2:])


@pytest.mark.slow
def test_replay_bag_refuses_what_it_cannot_replay(tmp_path: Path) -> None:
    from running_load.io.bags import write_recording_bag

    missing = subprocess.run(
        [sys.executable, "-m", "running_load.nodes.replay_bag", str(tmp_path / "nope")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert (
        missing.returncode == 3
        and missing.stderr.strip() == f"error: no such bag (file or folder): {tmp_path / 'nope'}"
    )
    bag = tmp_path / "b"
    write_recording_bag(bag, np.arange(10) * 0.002, np.zeros((10, 3)), imu_topic="imu_a")
    wrong = subprocess.run(
        [sys.executable, "-m", "running_load.nodes.replay_bag", str(bag), "--topic", "imu_b"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert wrong.returncode == 3 and "imu_a" in wrong.stderr  # lists what the bag holds
    bad_rate = subprocess.run(
        [sys.executable, "-m", "running_load.nodes.replay_bag", str(bag), "--rate", "0"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bad_rate.returncode == 2


@pytest.mark.slow
def test_incompatible_qos_is_logged_and_diagnostics_report_drops(harness: Harness, tmp_path: Path) -> None:
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

    diags: list[DiagnosticArray] = []
    harness.node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 10)
    # a best-effort publisher cannot serve a reliable subscription: the detector must say so
    best_effort = harness.node.create_publisher(
        Imu, "imu", QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
    )
    procs = _start_pair(tmp_path, ["-p", "qos_reliability:=reliable"], ["-p", "body_mass_kg:=70.0"])
    try:
        harness.wait_for_graph(tmp_path)
        assert harness.wait_for(lambda: "incompatible QoS" in (tmp_path / "det.log").read_text(), 20)
        t_ns, acc = _stream()
        acc = acc.copy()
        acc[1200:1210] = np.nan  # counted, not fatal
        harness.publish(t_ns[:3000], acc[:3000])
        assert harness.wait_for(lambda: len(harness.steps) >= 5)
        assert harness.wait_for(
            lambda: any(
                d.status
                and d.status[0].name.startswith("stance_detector")
                and dict((kv.key, kv.value) for kv in d.status[0].values).get("dropped_non_finite") == "10"
                for d in diags
            ),
            10,
        )
    finally:
        _stop(procs)
        harness.node.destroy_publisher(best_effort)
    det = [d.status[0] for d in diags if d.status and d.status[0].name.startswith("stance_detector")][-1]
    values = {kv.key: kv.value for kv in det.values}
    assert det.level == DiagnosticStatus.ERROR and "incompatible QoS" in det.message
    for key in (
        "input_rate_hz",
        "steps_per_minute",
        "dropped_duplicate",
        "gaps",
        "time_resets",
        "rejected_zero_stamp",
        "tilt_deg",
    ):
        assert key in values
    est = [d.status[0] for d in diags if d.status and d.status[0].name.startswith("load_estimator")][-1]
    est_values = {kv.key: kv.value for kv in est.values}
    assert int(est_values["steps"]) >= 5 and "fit_time_ms_median" in est_values and est_values["fit_failures"] == "0"


@pytest.mark.slow
def test_athlete_file_drives_the_live_nodes_like_reprocess(harness: Harness, tmp_path: Path) -> None:
    """An athlete file drives the live nodes as it drives reprocess_bag.

    calibrate_athlete's file, loaded with --params-file (its coefficient array included), gives the
    live nodes the steps that reprocess_bag's core computes from the same bag with the same file.
    """
    from running_load.cli import calibrate_athlete, import_csv
    from running_load.pipeline.config import read_params_file
    from running_load.offline.reprocess import reprocess

    bags = []
    for sample in sorted((Path(__file__).resolve().parents[2] / "data" / "sample").glob("*.csv")):
        bags.append(tmp_path / sample.stem)
        assert import_csv.main([str(sample), "-o", str(bags[-1])]) == 0
    bag = bags[0]
    athlete = tmp_path / "athlete.yaml"
    rc = calibrate_athlete.main([
        *map(str, bags),
        "-o",
        str(athlete),
        "--reference-topic",
        "force_plate",
        "--body-mass-kg",
        "76.8",
        "--models",
        "linear_transfer",
        "--cv-folds",
        "0",
    ])
    assert rc == 0
    replay_with_sim_time(harness, tmp_path, bag, ["--params-file", str(athlete)], 12)
    values = read_params_file(athlete)["load_estimator"]
    offline = reprocess(bag, None, detector_settings({}), load_model(values), 76.8).steps
    assert 0 <= len(offline) - len(harness.steps) <= 1 and len(harness.steps) >= 12
    for msg, off in zip(harness.steps, offline):
        assert (msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec) * 1e-9 == off.stance.touchdown_s
        d = dict(zip(msg.name, msg.position))
        assert "param.impulse_ratio" in d  # the linear_transfer model ran, not the default msd
        for key, value in off.features.as_dict().items():
            if key not in ("touchdown_s", "toeoff_s") and not math.isnan(value):
                assert d[key] == pytest.approx(value, rel=1e-9, abs=1e-9), key
    assert "calibration:" not in (tmp_path / "est.log").read_text()  # same body mass: no warning
