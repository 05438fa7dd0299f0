"""The live ``session`` topic over DDS and reprocess_bag's ``session.json`` agree on the same bag."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from live_harness import Harness, RELIABLE, replay_with_sim_time  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from running_load.signal.synthetic import running_stream  # noqa: E402


@pytest.mark.slow
def test_live_session_topic_equals_session_json(harness: Harness, tmp_path: Path) -> None:
    from running_load.cli.reprocess_bag import main
    from running_load.io.bags import write_recording_bag

    s = running_stream(duration_s=8.0, start_s=1_700_000_000.0, seed=5)
    bag = tmp_path / "run"
    write_recording_bag(bag, np.round(s.t_s * 1e9)[:3000] * 1e-9, s.accel_mps2[:3000])
    params = tmp_path / "runner.yaml"
    params.write_text(
        "load_estimator:\n  ros__parameters:\n    body_mass_kg: 70.0\n    leg_length_m: 0.92\n"
        "    running_speed_mps: 3.5\n    session_period_s: 0.3\n"
    )
    sessions: list[JointState] = []
    harness.node.create_subscription(JointState, "session", sessions.append, RELIABLE)
    replay_with_sim_time(harness, tmp_path, bag, ["--params-file", str(params)], 8)
    assert main([str(bag), "-o", str(tmp_path / "out"), "--params-file", str(params), "--no-plots"]) == 0
    offline = json.loads((tmp_path / "out" / "session.json").read_text())["figures"]
    assert sessions, "no session message"
    last = dict(zip(sessions[-1].name, sessions[-1].position))
    assert last["steps"] + last["steps_not_running"] == len(harness.steps)
    assert list(last) == list(offline)
    for key, value in offline.items():
        if value is None:
            assert math.isnan(last[key]), key
        else:
            assert last[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key
    # with a speed and a leg length the leg stiffness is there, and the session has its figures
    assert offline["steps"] >= 8 and offline["speed_mps"] == pytest.approx(3.5)
    assert 3 < offline["mean.leg_stiffness_kn_per_m"] < 30 and offline["cumulative_impulse_bws"] > 0
    # stamped at the last step's touch-down (sensor time)
    stamp = sessions[-1].header.stamp
    assert (
        stamp.sec * 1_000_000_000 + stamp.nanosec == harness.steps[-1].header.stamp.sec * 1_000_000_000 + harness.steps[
            -1
        ].header.stamp.nanosec
    )
