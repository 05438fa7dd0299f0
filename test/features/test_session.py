"""The session's figures: known drift and asymmetry recovered, walking gives nothing, the step metrics."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from running_load.features.session import SessionSettings, SessionSummary
from running_load.constants import STANDARD_GRAVITY_MPS2
from running_load.segmentation.kernels import vertical_excursion
from running_load.features.step_metrics import morin_stiffness


def _session_steps(seed: int = 3) -> list[tuple[float, dict[str, float]]]:
    """30 min at 170 steps/min: contact time +5 % over the session, right active peak +8 %, 4 % noise."""
    rng = np.random.default_rng(seed)
    step_s = 60.0 / 170.0
    n = int(30 * 60 / step_s)
    out = []
    for k in range(n):
        t = k * step_s
        left = k % 2 == 0
        ct = 0.250 * (1 + 0.05 * t / 1800.0) * (1 + 0.04 * rng.standard_normal())
        peak = 2.4 * (1.0 if left else 1.08) * (1 + 0.04 * rng.standard_normal())
        out.append((
            1000.0 + t,
            {
                "contact_time_s": ct,
                "step_time_s": step_s if k else math.nan,
                "duty_factor": ct / (2 * step_s),
                "active_peak_bw": peak,
                "impact_peak_bw": 1.6,
                "impulse_bws": 0.36,
                "loading_rate_avg_bwps": 60.0,
                "vertical_stiffness_kn_per_m": 30.0 * (1 + 0.03 * rng.standard_normal()),
                "foot_left": 1.0 if left else 0.0,
                "flags": 0.0,
                "speed_mps": 3.5,
            },
        ))
    return out


def test_known_drift_and_asymmetry_are_recovered_within_their_intervals() -> None:
    s = SessionSummary(SessionSettings())
    for td, fields in _session_steps():
        assert s.add(td, fields)
    f = s.figures()
    assert f["steps"] == len(_session_steps()) and f["bouts"] == 1
    assert f["running_time_s"] == pytest.approx(1800.0, rel=0.01)
    assert f["cadence_spm"] == pytest.approx(170.0, rel=1e-6)
    assert f["distance_m"] == pytest.approx(3.5 * 1800.0, rel=0.01)
    # +5 % over 30 min relative to the start: +1.667 % per 10 min
    true_trend = 5.0 / 3.0
    assert abs(f["trend.contact_time_s_pct_per_10min"] - true_trend) <= f["trend.contact_time_s_ci95_pct_per_10min"]
    assert 0 < f["trend.contact_time_s_ci95_pct_per_10min"] < 0.5  # an interval that says something
    # no drift where there is none: zero inside the interval
    assert abs(f["trend.active_peak_bw_pct_per_10min"]) <= f["trend.active_peak_bw_ci95_pct_per_10min"]
    assert abs(f["trend.balance.active_peak_bw_pp_per_10min"]) <= f["trend.balance.active_peak_bw_ci95_pp_per_10min"]
    # right +8 %: (L - R) / mean = (1 - 1.08) / 1.04
    true_balance = 100 * (1 - 1.08) / 1.04
    assert abs(f["balance.active_peak_bw_pct"] - true_balance) <= f["balance.active_peak_bw_ci95_pct"] < 1.0
    assert abs(f["balance.contact_time_s_pct"]) <= f["balance.contact_time_s_ci95_pct"]
    assert f["balance.active_peak_bw_n_left"] + f["balance.active_peak_bw_n_right"] == f["steps"]
    # cumulative load: the impulses summed, the bone-loading index sum(peak^4)
    steps = _session_steps()
    assert f["cumulative_impulse_bws"] == pytest.approx(0.36 * len(steps))
    assert f["bone_loading_index"] == pytest.approx(sum(max(1.6, x["active_peak_bw"]) ** 4 for _, x in steps))


@pytest.mark.parametrize("with_transient", [(), (3, 7), tuple(range(0, 40, 2)) + tuple(range(1, 30, 2))])
def test_the_loading_rate_balance_compares_rates_to_the_same_peak(with_transient: tuple[int, ...]) -> None:
    """Left +10 % on both bases; the steps in ``with_transient`` are measured to the impact peak (3x the rate)."""
    s = SessionSummary(SessionSettings())
    for k in range(40):
        left = k % 2 == 0
        over_impact = k in with_transient
        rate = (66.0 if left else 60.0) * (3.0 if over_impact else 1.0)
        s.add(
            1000.0 + 0.35 * k,
            {
                "contact_time_s": 0.25,
                "step_time_s": 0.35,
                "active_peak_bw": 2.4,
                "impulse_bws": 0.36,
                "loading_rate_avg_bwps": rate * (1 + 0.01 * (k % 3 - 1)),
                "loading_rate_over_impact": float(over_impact),
                "foot_left": float(left),
                "flags": 0.0,
            },
        )
    f = s.figures()
    majority_impact = len(with_transient) > 20
    assert f["loading_rate_over_impact"] == float(majority_impact)
    assert f["balance.loading_rate_avg_bwps_pct"] == pytest.approx(
        100 * 6 / 63, abs=1.0
    )  # mixing the two: -8.6 % and +27.6 %
    n = len(with_transient) if majority_impact else 40 - len(with_transient)
    assert f["balance.loading_rate_avg_bwps_n_left"] + f["balance.loading_rate_avg_bwps_n_right"] == n
    assert f["mean.loading_rate_avg_bwps"] == pytest.approx(63.0 * (3.0 if majority_impact else 1.0), rel=0.02)


def test_bouts_split_after_the_running_timeout() -> None:
    s = SessionSummary(SessionSettings(running_timeout_s=5.0))
    steps = _session_steps()[:600]
    for td, fields in steps[:300]:
        s.add(td, fields)
    for td, fields in steps[300:]:
        s.add(td + 60.0, fields)  # a minute's rest
    f = s.figures()
    assert f["bouts"] == 2 and [b.steps for b in s.bouts] == [300, 300]
    assert f["running_time_s"] == pytest.approx(599 * 60 / 170, abs=1.0)
    assert sum(b.impulse_bws for b in s.bouts) == pytest.approx(f["cumulative_impulse_bws"])
    assert f["bout_steps"] == 300


def test_walking_steps_and_implausible_steps_are_not_running() -> None:
    s = SessionSummary()
    for k in range(200):
        # walking: contact 0.65 s at a 0.55 s step (double support), duty factor 0.59
        s.add(
            k * 0.55,
            {
                "contact_time_s": 0.65,
                "step_time_s": 0.55,
                "duty_factor": 0.59,
                "active_peak_bw": 1.2,
                "impulse_bws": 0.7,
                "flags": 0.0,
            },
        )
    s.add(
        200.0,
        {
            "contact_time_s": 0.25,
            "step_time_s": 0.35,
            "duty_factor": 0.36,
            "active_peak_bw": 6.0,
            "impulse_bws": 1.0,
            "flags": 64.0,
        },
    )
    f = s.figures()
    assert f["steps"] == 0 and f["steps_not_running"] == 201
    assert f["cumulative_impulse_bws"] == 0 and f["bone_loading_index"] == 0 and f["bouts"] == 0
    assert math.isnan(f["cadence_spm"])
    js = s.as_json()
    assert js["figures"]["steps"] == 0 and js["bouts"] == []
    json.dumps(js, allow_nan=False)  # NaN as null: strict JSON


def test_walking_recording_gives_a_session_of_zero(tmp_path: Path) -> None:
    from running_load.cli.reprocess_bag import main
    from running_load.io.bags import write_recording_bag
    from running_load.signal.synthetic import walking_stream

    w = walking_stream(duration_s=20.0)
    write_recording_bag(tmp_path / "walk", w.t_s + 1_700_000_000.0, w.accel_mps2)
    # a recording without running is a run that produced nothing: exit 3, and the session of zero is written
    assert main([str(tmp_path / "walk"), "-o", str(tmp_path / "out"), "--body-mass-kg", "70", "--no-plots"]) == 3
    session = json.loads((tmp_path / "out" / "session.json").read_text())
    assert session["figures"]["steps"] == 0
    assert session["figures"]["cumulative_impulse_bws"] == 0 and session["figures"]["bone_loading_index"] == 0
    assert "0 steps, 0 load" in (tmp_path / "out" / "report" / "summary.md").read_text()


def test_vertical_excursion_of_a_known_oscillation() -> None:
    # height 40 mm * cos: acceleration -A w^2 cos, excursion 2 A = 80 mm, with a 0.5 m/s^2 offset
    step = 0.36
    t = np.arange(0, step, 0.002)
    w = 2 * np.pi / step
    f = 9.80665 + 0.040 * w**2 * np.cos(w * t) + 0.5
    assert vertical_excursion(t, f, 0.0, step, STANDARD_GRAVITY_MPS2) == pytest.approx(0.080, abs=0.001)
    # samples that stop early: the rest is flight (zero specific force)
    assert math.isnan(vertical_excursion(t[10:], f[10:], 0.0, step, STANDARD_GRAVITY_MPS2))


def test_morin_stiffness_matches_the_paper_formula() -> None:
    # 70 kg, 2.5 kN peak, 0.2 s contact, 0.9 m leg, 4 m/s
    dy, k_vert, k_leg = morin_stiffness(2500.0, 0.2, 70.0, 0.9, 4.0)
    dy_expected = 2500 * 0.04 / (70 * math.pi**2) - 9.80665 * 0.04 / 8
    assert dy == pytest.approx(dy_expected)
    assert k_vert == pytest.approx(2.5 / dy_expected)
    dl = 0.9 - math.sqrt(0.81 - 0.4**2) + dy_expected
    assert k_leg == pytest.approx(2.5 / dl)
    assert 20 < k_vert < 40 and 5 < k_leg < 15  # Morin's running range
    assert math.isnan(morin_stiffness(2500.0, 0.2, 70.0, 0.0, 4.0)[2])  # no leg length: no leg stiffness


def test_a_speed_topic_in_the_bag_gives_speed_and_leg_stiffness(tmp_path: Path) -> None:
    from running_load.cli.reprocess_bag import main
    from running_load.io.bags import TYPESTORE, atomic_bag_writer, bag_reader, write_recording_bag
    from running_load.signal.synthetic import running_stream

    s = running_stream(duration_s=6.0, start_s=1_700_000_000.0, seed=2)
    write_recording_bag(tmp_path / "imu_only", s.t_s, s.accel_mps2)
    Twist = TYPESTORE.types["geometry_msgs/msg/TwistStamped"]
    Header = TYPESTORE.types["std_msgs/msg/Header"]
    Time = TYPESTORE.types["builtin_interfaces/msg/Time"]
    Vector3 = TYPESTORE.types["geometry_msgs/msg/Vector3"]
    TwistBody = TYPESTORE.types["geometry_msgs/msg/Twist"]
    reader = bag_reader(tmp_path / "imu_only")
    reader.open()
    with atomic_bag_writer(tmp_path / "with_speed") as w:
        imu = w.add_connection("imu", "sensor_msgs/msg/Imu", typestore=TYPESTORE)
        speed = w.add_connection("speed", "geometry_msgs/msg/TwistStamped", typestore=TYPESTORE)
        t0 = int(s.t_s[0] * 1e9)
        # a treadmill at 3 m/s forward and 1.5 m/s sideways in its own frame: 3.354 m/s
        msg = Twist(
            Header(Time(t0 // 10**9, t0 % 10**9), "belt"), TwistBody(Vector3(3.0, 1.5, 0.0), Vector3(0.0, 0.0, 0.0))
        )
        w.write(speed, t0, TYPESTORE.serialize_cdr(msg, "geometry_msgs/msg/TwistStamped"))
        for _conn, t_rec, raw in reader.messages():
            w.write(imu, t_rec, raw)
    reader.close()
    params = tmp_path / "p.yaml"
    params.write_text("load_estimator:\n  ros__parameters:\n    leg_length_m: 0.9\n    running_speed_mps: 5.0\n")
    assert (
        main([
            str(tmp_path / "with_speed"),
            "-o",
            str(tmp_path / "out"),
            "--params-file",
            str(params),
            "--body-mass-kg",
            "70",
            "--no-plots",
        ])
        == 0
    )
    fig = json.loads((tmp_path / "out" / "session.json").read_text())["figures"]
    assert fig["speed_mps"] == pytest.approx(np.hypot(3.0, 1.5))  # the topic, not the parameter's 5 m/s
    assert fig["steps"] >= 10 and 3 < fig["mean.leg_stiffness_kn_per_m"] < 30
    assert fig["distance_m"] == pytest.approx(fig["speed_mps"] * fig["running_time_s"], rel=0.15)
