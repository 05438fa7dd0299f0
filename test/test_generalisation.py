"""Every runner, speed and site: marker import, stance events, foot labels, event timing calibration."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from running_load.calibration import CalibrationError, timing_from_differences
from running_load.cli import calibrate_athlete, import_csv, import_trc, reprocess_bag
from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.io.bags import bag_topics
from running_load.io.trc import read_trc, virtual_imu
from running_load.evaluation.matching import match_contacts
from running_load.segmentation import DetectorSettings, StanceDetector
from running_load.errors import SettingsError
from running_load.segmentation.foot import FootLabeller
from running_load.segmentation.settings import EDGE_LAG_REF_STEP_S
from running_load.signal.synthetic import running_stream
from helpers import stumbling_stream

REPO = Path(__file__).resolve().parents[1]
SAMPLES = sorted((REPO / "data" / "sample").glob("*.csv"))


def _write_trc(path: Path, t: np.ndarray, markers: dict[str, np.ndarray]) -> None:
    """An OpenSim .trc (mm, lab X forward, Y up, Z right)."""
    names = list(markers)
    head = [
        "PathFileType\t4\t(X/Y/Z)\tsynthetic",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
        f"{1 / (t[1] - t[0]):.0f}\t{1 / (t[1] - t[0]):.0f}\t{len(t)}\t{len(names)}\tmm\t100\t1\t{len(t)}",
        "Frame#\tTime\t" + "\t\t\t".join(names),
        "\t\t" + "\t".join(f"X{i + 1}\tY{i + 1}\tZ{i + 1}" for i in range(len(names))),
    ]
    rows = []
    for k in range(len(t)):
        cells = [str(k + 1), f"{t[k]:.5f}"]
        for n in names:
            cells += ["" if not np.isfinite(v) else f"{v * 1e3:.4f}" for v in markers[n][k]]
        rows.append("\t".join(cells))
    path.write_text("\n".join(head + [""] + rows) + "\n")


def _pelvis(t: np.ndarray, bounce_m: float, freq_hz: float, yaw_radps: float) -> dict[str, np.ndarray]:
    """Four pelvis markers of a pelvis that bounces vertically and turns about the vertical at a constant rate."""
    yaw = yaw_radps * t
    centre = np.c_[np.zeros_like(t), 1.0 + bounce_m * np.sin(2 * np.pi * freq_hz * t), np.zeros_like(t)]
    local = {
        "RASI": (0.1, 0.0, 0.12),
        "LASI": (0.1, 0.0, -0.12),
        "RPSI": (-0.08, 0.02, 0.05),
        "LPSI": (-0.08, 0.02, -0.05),
    }
    out = {}
    for name, (x, y, z) in local.items():
        # yaw about lab Y (up): x' = x cos + z sin, z' = -x sin + z cos
        # (right-handed: +yaw turns X toward -Z, i.e. left)
        out[name] = (
            centre + np.c_[x * np.cos(yaw) + z * np.sin(yaw), np.full_like(t, y), -x * np.sin(yaw) + z * np.cos(yaw)]
        )
    return out


def test_virtual_imu_is_the_markers_physics(tmp_path: Path) -> None:
    """Specific force = g + the marker acceleration, in the pelvis frame; yaw rate from the frames."""
    t = np.arange(0, 4.0, 0.01)
    bounce, freq, yaw_rate = 0.04, 2.0, 0.5
    path = tmp_path / "p.trc"
    _write_trc(path, t, _pelvis(t, bounce, freq, yaw_rate))
    imu = virtual_imu(read_trc(path), "sacrum", cutoff_hz=12.0)
    inner = (imu.t_s > 0.5) & (imu.t_s < 3.5)  # away from the filter's edges
    expected_z = G - bounce * (2 * np.pi * freq) ** 2 * np.sin(2 * np.pi * freq * imu.t_s)
    # the pelvis frame is tilted by the PSIS being 2 cm above the ASIS: the vertical splits over x and z
    vertical = np.linalg.norm(imu.accel_mps2[inner][:, [0, 2]], axis=1) * np.sign(imu.accel_mps2[inner][:, 2])
    np.testing.assert_allclose(vertical, expected_z[inner], atol=0.05)
    assert np.max(np.abs(imu.accel_mps2[inner, 1])) < 0.05  # nothing sideways
    up = np.mean(imu.accel_mps2[inner], axis=0) / np.linalg.norm(np.mean(imu.accel_mps2[inner], axis=0))
    np.testing.assert_allclose(imu.gyro_radps[inner] @ up, yaw_rate, atol=1e-3)  # yaw rate about the vertical
    # the orientation maps the sensor's specific force to +g along world z
    from scipy.spatial.transform import Rotation

    world = Rotation.from_quat(imu.orientation_xyzw[inner]).apply(imu.accel_mps2[inner])
    np.testing.assert_allclose(world[:, 2], expected_z[inner], atol=0.05)


def test_marker_gaps_short_filled_long_reported(tmp_path: Path, capsys) -> None:
    t = np.arange(0, 4.0, 0.01)
    markers = _pelvis(t, 0.04, 2.0, 0.0)
    markers["RASI"][100:105] = np.nan  # 50 ms: filled
    markers["LPSI"][250:300] = np.nan  # 0.5 s: left out
    trc = tmp_path / "g.trc"
    _write_trc(trc, t, markers)
    imu = virtual_imu(read_trc(trc), "sacrum")
    assert (
        len(imu.gaps) == 1
        and imu.gaps[0][0] == pytest.approx(2.49, abs=0.011)
        and imu.gaps[0][1] == pytest.approx(3.0, abs=0.011)
    )
    assert np.any((imu.t_s > 1.0) & (imu.t_s < 1.05)) and not np.any((imu.t_s > 2.5) & (imu.t_s < 2.99))
    # the tool names a missing marker in one line and writes nothing
    del markers["LASI"]
    _write_trc(trc, t, markers)
    mot = tmp_path / "f.mot"
    mot.write_text("name x\nendheader\ntime\tR_ground_force_vy\tL_ground_force_vy\n0.0\t700\t0\n1.0\t0\t700\n")
    rc = import_trc.main([str(trc), str(mot), "-o", str(tmp_path / "bag"), "--body-mass-kg", "70"])
    err = capsys.readouterr().err
    assert rc == 3 and "needs markers LASI" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "bag").exists()
    # a cell that is no number: one line naming the line of the file
    lines = trc.read_text().splitlines()
    lines[20] = lines[20].replace("\t", "\tx", 1)
    trc.write_text("\n".join(lines) + "\n")
    rc = import_trc.main([str(trc), str(mot), "-o", str(tmp_path / "bag"), "--body-mass-kg", "70"])
    err = capsys.readouterr().err
    assert rc == 3 and "line 21 is not numeric" in err and len(err.strip().splitlines()) == 1
    with pytest.raises(SystemExit) as exc:
        import_trc.main([str(trc), str(mot), "-o", str(tmp_path / "bag"), "--body-mass-kg", "70", "--max-gap-s", "-1"])
    assert exc.value.code == 2 and "--max-gap-s must be >= 0" in capsys.readouterr().err


def test_other_labs_marker_names_are_recognised(tmp_path: Path, capsys) -> None:
    """R.ASIS-style and CAST names, with a Vicon ``Subject:`` prefix, give the same virtual IMU.

    Two candidates do not.
    """
    t = np.arange(0, 4.0, 0.01)
    markers = _pelvis(t, 0.04, 2.0, 0.3)
    std_trc, other_trc = tmp_path / "std.trc", tmp_path / "other.trc"
    _write_trc(std_trc, t, markers)
    renamed = {"RASI": "Runner:R.ASIS", "LASI": "Runner:L.ASIS", "RPSI": "Runner:RIPS", "LPSI": "Runner:L_PSIS"}
    _write_trc(other_trc, t, {renamed[k]: v for k, v in markers.items()})
    ref, other = virtual_imu(read_trc(std_trc), "sacrum"), virtual_imu(read_trc(other_trc), "sacrum")
    np.testing.assert_array_equal(ref.accel_mps2, other.accel_mps2)
    np.testing.assert_array_equal(ref.gyro_radps, other.gyro_radps)
    mot = tmp_path / "f.mot"
    rows = "".join(
        f"{k * 0.001:.3f}\t{700.0 if (k // 300) % 2 else 0.0}\t{0.0 if (k // 300) % 2 else 700.0}\n"
        for k in range(4000)
    )
    mot.write_text("name x\nendheader\ntime\tR_ground_force_vy\tL_ground_force_vy\n" + rows)
    rc = import_trc.main([str(other_trc), str(mot), "-o", str(tmp_path / "bag"), "--body-mass-kg", "70"])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "RASI = Runner:R.ASIS" in err and "RPSI = Runner:RIPS" in err and "LPSI = Runner:L_PSIS" in err
    # two of the file's markers could be the right ASIS: no guess, the marker is named missing
    markers2 = {renamed[k]: v for k, v in markers.items()}
    markers2["RASIS"] = markers["RASI"]
    _write_trc(other_trc, t, markers2)
    rc = import_trc.main([str(other_trc), str(mot), "-o", str(tmp_path / "bag2"), "--body-mass-kg", "70"])
    err = capsys.readouterr().err
    assert rc == 3 and "needs markers RASI" in err and not (tmp_path / "bag2").exists()


def test_import_trc_writes_imu_and_force_per_foot(hamner: Path, tmp_path: Path) -> None:
    bag = tmp_path / "run"
    rc = import_trc.main([
        str(hamner / "subject01" / "Run_4.trc"),
        str(hamner / "subject01" / "Run_4_grf.mot"),
        "-o",
        str(bag),
        "--site",
        "c7",
        "--body-mass-kg",
        "72.84",
    ])
    assert rc == 0
    topics = {t.name: t for t in bag_topics(bag)}
    assert set(topics) == {"imu", "force_plate", "force_plate/left", "force_plate/right"}
    assert topics["imu"].count > 400 and topics["force_plate"].count == topics["force_plate/left"].count > 4000
    out = tmp_path / "out"
    params = tmp_path / "site.yaml"
    params.write_text("stance_detector:\n  ros__parameters:\n    sensor_site: upper_back\n")
    assert (
        reprocess_bag.main([
            str(bag),
            "-o",
            str(out),
            "--reference-topic",
            "force_plate",
            "--body-mass-kg",
            "72.84",
            "--params-file",
            str(params),
        ])
        == 0
    )
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["stance_f1"] >= 0.95 and metrics["grf_rmse_bw_median"] < 0.2
    # the split plate's feet against the labels (the first two steps are never labelled)
    assert metrics["n_foot_reference_contacts"] >= 12 and metrics["foot_label_accuracy"] == 1.0
    assert metrics["foot_label_coverage"] >= 0.8
    feet = [row.split(",")[2] for row in (out / "steps.csv").read_text().splitlines()[1:]]
    assert feet[:2] == ["", ""] and set(feet[2:]) == {"L", "R"}


def _hamner_runs(hamner: Path):
    import csv

    masses = {
        r["subject"]: float(r["body_mass_kg_scaled_model"]) for r in csv.DictReader(open(hamner / "subjects.csv"))
    }
    from running_load.io.trc import read_mot_grf
    from running_load.evaluation.reference import reference_contacts

    for sub in sorted(masses):
        for speed in (2, 3, 4, 5):
            markers = read_trc(hamner / sub / f"Run_{speed}.trc")
            force = read_mot_grf(hamner / sub / f"Run_{speed}_grf.mot")
            refs = sorted(
                [(c, "L") for c in reference_contacts(force.t_s, force.left_n, 20.0)]
                + [(c, "R") for c in reference_contacts(force.t_s, force.right_n, 20.0)],
                key=lambda x: x[0].touchdown_s,
            )
            for site in ("sacrum", "c7"):
                yield sub, speed, site, virtual_imu(markers, site), refs


def test_events_and_feet_hold_for_every_hamner_runner_speed_and_site(hamner: Path) -> None:
    """Regression guard at the measured level (lab/results/validation.md has the held-out table)."""
    worst_f1, td_err, feet = 1.0, {"sacrum": [], "c7": []}, [0, 0]
    to_err: dict[str, list[float]] = {"sacrum": [], "c7": []}
    ct_ape: dict[str, list[float]] = {"sacrum": [], "c7": []}
    for sub, speed, site, imu, refs in _hamner_runs(hamner):
        det = StanceDetector(DetectorSettings(sensor_site="pelvis" if site == "sacrum" else "upper_back"))
        found = det.push_many(imu.t_s, imu.accel_mps2, gyro=imu.gyro_radps) + det.flush()
        m = match_contacts([d.stance.touchdown_s for d in found], [c for c, _ in refs], 0.02)
        p = len(m.pairs) / max(len(m.pairs) + m.false_positives, 1)
        r = len(m.pairs) / max(len(m.pairs) + m.false_negatives, 1)
        f1 = 2 * p * r / max(p + r, 1e-12)
        if speed >= 3:
            worst_f1 = min(worst_f1, f1)
        for i, j in m.pairs:
            td_err[site].append(found[i].stance.touchdown_s - refs[j][0].touchdown_s)
            to_err[site].append(found[i].stance.toeoff_s - refs[j][0].toeoff_s)
            ct_ape[site].append(
                abs(found[i].stance.contact_time_s - refs[j][0].contact_time_s) / refs[j][0].contact_time_s * 100
            )
            if found[i].foot.foot is not None:
                feet[0] += found[i].foot.foot == refs[j][1]
                feet[1] += 1
    assert worst_f1 >= 0.75, worst_f1  # 0.76 measured (subject11 5 m/s sacrum); every other trial >= 0.94
    for site, e in td_err.items():
        assert abs(np.mean(e)) < 0.008 and 1.96 * np.std(e) < 0.02, site  # bias and 95 % spread of touch-down
    assert feet[0] / feet[1] >= 0.99 and feet[1] > 500  # labelled stances: measured 100 % of 570
    # toe-off and contact time (measured: sacrum 4.39 %, spread 27 ms; C7 4.77 %, 26 ms; before the free-fall
    # level cue and the first step's own rhythm the sacrum's were 5.28 % / 34 ms, before the pelvis' centre had
    # its own edge lag 5.72 % / 33 ms, with one lag for every rhythm 6.41 % / 38 ms and C7's 5.88 % / 30 ms)
    limits = {"sacrum": (4.8, 0.030), "c7": (5.3, 0.029)}
    for site, (mape_max, spread_max) in limits.items():
        assert np.mean(ct_ape[site]) < mape_max and 1.96 * np.std(to_err[site]) < spread_max, site


@pytest.mark.parametrize("site", ["sacrum", "c7"])
def test_a_sensor_mounted_any_way_round_times_the_same_events_and_feet(hamner: Path, site: str) -> None:
    """A real trial's virtual IMU turned backwards, upside down, on its side: the same stances, events and feet.

    The detector finds the vertical from gravity and the forward axis from the stream, and the
    pelvis' centre from the gyro and that axis, so the sensor's own axes must not matter (all
    the Hamner trials, rotated this way: the group figures equal to 0.1 ms).
    """
    from running_load.signal.synthetic import rotation_matrix

    markers = read_trc(hamner / "subject03" / "Run_4.trc")
    imu = virtual_imu(markers, site)
    settings = DetectorSettings(sensor_site="pelvis" if site == "sacrum" else "upper_back")

    def detect(rot: np.ndarray) -> list:
        det = StanceDetector(settings)
        # the sensor turned by rot: what it reads is rot^T of the segment-fixed reading
        return det.push_many(imu.t_s, imu.accel_mps2 @ rot, gyro=imu.gyro_radps @ rot) + det.flush()

    ref = detect(np.eye(3))
    assert len(ref) >= 14 and sum(d.foot.foot is not None for d in ref) >= 10
    for rot in (
        rotation_matrix("z", 180.0),
        rotation_matrix("x", 180.0),
        rotation_matrix("y", 90.0) @ rotation_matrix("z", -120.0),
    ):
        got = detect(rot)
        assert len(got) == len(ref)
        for a, b in zip(got, ref):
            assert (
                abs(a.stance.touchdown_s - b.stance.touchdown_s) < 5e-4
                and abs(a.stance.toeoff_s - b.stance.toeoff_s) < 5e-4
            )
            assert a.foot.foot == b.foot.foot


def test_the_athletes_timing_calibration_narrows_its_events(hamner: Path) -> None:
    """First halves of three runners' trials calibrate their timing; the second halves' events tighten.

    The validation's "events after the athlete's timing calibration" table, on a subset: the
    offsets between runners are what the population default cannot know.
    """
    from lab.validation import generalisation as gen

    recs = gen.hamner_recordings(hamner, subjects=["subject01", "subject03", "subject04"], speeds=[3.0, 4.0])
    lags = gen.runner_lags(recs, DetectorSettings())
    held = {r.label: gen.held_out_settings(lags, r.runner, DetectorSettings()) for r in recs}
    found = {r.label: gen.detect(r, held[r.label]) for r in recs}
    cal = gen.timing_calibrated_events(recs, held, found)
    assert sorted(cal["after"]) == ["c7 3", "c7 4", "sacrum 3", "sacrum 4"]
    with pytest.raises(CalibrationError, match="at least 10"):
        timing_from_differences(DetectorSettings(), [0.01] * 9, [0.0] * 9)

    def width_ms(err: list[float]) -> float:
        return float(2 * 1.96 * np.std(np.asarray(err) * 1e3, ddof=1))

    for label, after in cal["after"].items():
        before = cal["before"][label]
        assert len(after.ct_ape) >= 20 and len(before.ct_ape) >= 20, label  # the second halves: 21-23 timed pairs
        # touch-down limits' width, measured 24-30 ms before, 6-19 ms after (ratios 0.19-0.68)
        assert width_ms(after.td_err) < 0.75 * width_ms(before.td_err), label
    pooled = {k: [x for t in cal[k].values() for x in t.ct_ape] for k in ("before", "after")}
    to_err = {k: [x for t in cal[k].values() for x in t.to_err] for k in ("before", "after")}
    # pooled contact-time MAPE measured 5.04 -> 2.46 %; toe-off limits' width 44 -> 28 ms
    assert np.mean(pooled["after"]) < 0.7 * np.mean(pooled["before"])
    assert width_ms(to_err["after"]) < 0.8 * width_ms(to_err["before"])


def test_timing_calibration_fits_the_athletes_toeoff_slope_against_the_rhythm() -> None:
    """Pairs at several rhythms give a line (slope and value at the reference step); a narrow span gives one offset."""
    rng = np.random.default_rng(3)
    rhythm = rng.uniform(0.28, 0.40, 60)
    d_to = 0.012 - 0.35 * (rhythm - EDGE_LAG_REF_STEP_S) + rng.normal(0.0, 0.003, 60)
    d_td = np.full(60, 0.005)
    start = DetectorSettings(to_offset_step_gain=0.1)
    timing = timing_from_differences(start, list(d_td), list(d_to), list(rhythm))
    assert timing.to_gain_shift == pytest.approx(-0.35, abs=0.04)
    assert timing.to_offset_step_gain == pytest.approx(0.1 + timing.to_gain_shift)
    assert timing.to_shift_s == pytest.approx(0.012, abs=0.002) and timing.to_spread_s < 0.004
    assert timing.rhythm_range_s == (pytest.approx(rhythm.min()), pytest.approx(rhythm.max()))
    applied = timing.settings(start)
    assert applied.to_offset_step_gain == timing.to_offset_step_gain and applied.to_offset_s == timing.to_offset_s
    # rhythms within 30 ms (one speed): no slope, the median offset as before
    narrow = 0.33 + 0.03 * (rhythm - rhythm.min()) / np.ptp(rhythm)
    one = timing_from_differences(start, list(d_td), list(d_to), list(narrow))
    assert one.to_gain_shift == 0.0 and one.to_offset_step_gain == 0.1
    assert one.to_shift_s == pytest.approx(float(np.median(d_to)))
    assert timing_from_differences(start, list(d_td), list(d_to)).to_shift_s == one.to_shift_s  # no rhythms: the same
    with pytest.raises(CalibrationError):
        timing_from_differences(start, list(d_td), list(d_to), list(rhythm[:-1]))


def test_the_toeoff_gain_moves_each_toeoff_by_its_rhythm() -> None:
    """``to_offset_step_gain`` shifts every toe-off by gain x (the stance's rhythm - 0.35 s), touch-downs unchanged."""
    s = running_stream(duration_s=10.0, step_s=0.31)
    runs = []
    for gain in (0.0, 0.5):
        det = StanceDetector(DetectorSettings(to_offset_step_gain=gain))
        runs.append(det.push_many(s.t_s, s.accel_mps2) + det.flush())
    assert len(runs[0]) == len(runs[1]) >= 20
    rhythms = [d.stance.extra["rhythm_s"] for d in runs[0]]
    assert math.isnan(rhythms[0])  # before the first known step: unknown (the lags take the reference step's)
    assert all(abs(r - 0.31) < 0.01 for r in rhythms[3:])
    for a, b in zip(*runs):
        assert a.stance.touchdown_s == b.stance.touchdown_s
        r = a.stance.extra["rhythm_s"]
        shift = 0.5 * (r - EDGE_LAG_REF_STEP_S) if math.isfinite(r) else 0.0
        assert b.stance.toeoff_s - a.stance.toeoff_s == pytest.approx(shift, abs=1e-9)
    with pytest.raises(SettingsError, match="to_offset_step_gain"):
        DetectorSettings(to_offset_step_gain=1.5)


def test_timing_calibration_follows_a_runner_whose_toeoff_lag_falls_with_the_rhythm(hamner: Path) -> None:
    """subject10's toe-off lag falls with the step time where the population's rises: the athlete's line follows it.

    The first halves of the four speeds at C7 calibrate (population defaults as the start), the
    second halves are scored. Measured: the speeds' mean toe-off errors +31.1 / +21.2 / +11.8 /
    +3.0 ms (2-5 m/s) before, +12.8 / +3.7 / -4.2 / -3.4 ms after; contact-time MAPE 6.7 -> 4.3 %.
    """
    from lab.validation import generalisation as gen

    recs = [r for r in gen.hamner_recordings(hamner, subjects=["subject10"]) if r.site == "c7"]
    assert len(recs) == 4
    held = {r.label: DetectorSettings() for r in recs}
    found = {r.label: gen.detect(r, held[r.label]) for r in recs}
    cal = gen.timing_calibrated_events(recs, held, found)
    assert sorted(cal["after"]) == ["c7 2", "c7 3", "c7 4", "c7 5"]

    def spread_ms(which: str) -> float:
        means = [np.mean(t.to_err) * 1e3 for t in cal[which].values()]
        return float(max(means) - min(means))

    assert spread_ms("after") < 0.7 * spread_ms("before")  # measured 17.0 against 28.1 ms
    mape = {k: np.mean([x for t in cal[k].values() for x in t.ct_ape]) for k in ("before", "after")}
    assert mape["after"] < 0.75 * mape["before"], mape


def test_foot_labels_need_the_angular_velocity_and_agreement() -> None:
    lab = FootLabeller()
    # alternating right (positive roll and yaw at the pelvis) and left stances
    labels = [lab.label(0.35 * k, 0.3 * (-1) ** k, 0.5 * (-1) ** k, "pelvis") for k in range(8)]
    assert [x.foot for x in labels[:2]] == [None, None]  # three stances needed
    assert [x.foot for x in labels[2:]] == ["R", "L"] * 3 and all(x.confidence > 0.95 for x in labels[2:])
    # a missed step (one step time twice as long) keeps the parity
    after = lab.label(0.35 * 9, 0.3 * (-1) ** 9, 0.5 * (-1) ** 9, "pelvis")
    assert after.foot == "L"
    # auto: the pelvis rule (roll) and the upper-back rule (yaw) disagree -> no label
    auto = FootLabeller()
    assert all(auto.label(0.35 * k, -0.3 * (-1) ** k, 0.5 * (-1) ** k, "auto").foot is None for k in range(8))
    # no gyro: no label
    assert FootLabeller().label(0.0, math.nan, math.nan).foot is None
    s = running_stream(duration_s=6.0)
    det = StanceDetector()
    assert all(d.foot.foot is None for d in det.push_many(s.t_s, s.accel_mps2) + det.flush())
    # a gyro field of exact zeros (a driver without a gyro filling it) labels nothing either (it once read as all "L")
    for site in ("pelvis", "upper_back", "auto"):
        det = StanceDetector(DetectorSettings(sensor_site=site))
        found = det.push_many(s.t_s, s.accel_mps2, gyro=np.zeros_like(s.accel_mps2)) + det.flush()
        assert len(found) >= 10 and all(d.foot.foot is None and d.foot.confidence == 0.0 for d in found)
    assert FootLabeller().label(0.0, 0.0, 0.0).confidence == 0.0


def test_rhythm_is_trusted_only_when_steady() -> None:
    s = running_stream(duration_s=12.0)
    det = StanceDetector()
    out = det.push_many(s.t_s, s.accel_mps2) + det.flush()
    assert det.status.rhythm_trusted and det.status.rhythm_cv < 0.05
    assert out[-1].stance.extra["rhythm_trusted"] == 1.0
    # stumbling: step times of 0.25 or 0.6 s at random (coefficient of variation about 0.4)
    t, a = stumbling_stream()
    det = StanceDetector()
    found = det.push_many(t, a) + det.flush()
    assert found and not det.status.rhythm_trusted
    assert np.nanmean([d.stance.extra["rhythm_trusted"] for d in found]) < 0.5  # NaN: too few steps yet


@pytest.fixture(scope="module")
def sample_bags(tmp_path_factory) -> list[Path]:
    root = tmp_path_factory.mktemp("bags")
    bags = []
    for csv in SAMPLES:
        assert import_csv.main([str(csv), "-o", str(root / csv.stem)]) == 0
        bags.append(root / csv.stem)
    return bags


def test_calibration_learns_a_touchdown_40_ms_off(sample_bags: list[Path], tmp_path: Path, capsys) -> None:
    start = tmp_path / "shifted.yaml"
    shifted = DetectorSettings().td_offset_s - 0.040  # every touch-down 40 ms early
    start.write_text(f"stance_detector:\n  ros__parameters:\n    td_offset_s: {shifted}\n")
    common = [
        "--reference-topic",
        "force_plate",
        "--body-mass-kg",
        "76.8",
        "--params-file",
        str(start),
        "--cv-folds",
        "0",
        "--models",
        "msd",
        "--max-evaluations",
        "5",
        "--max-msd-stances",
        "10",
        "--refine-margin",
        "-1",
    ]
    out = tmp_path / "athlete.yaml"
    assert calibrate_athlete.main([*map(str, sample_bags), "-o", str(out), *common]) == 0
    det = yaml.safe_load(out.read_text())["stance_detector"]["ros__parameters"]
    assert det["td_offset_s"] == pytest.approx(shifted + 0.040, abs=0.01)
    record = json.loads(yaml.safe_load(out.read_text())["load_estimator"]["ros__parameters"]["calibration_provenance"])
    assert record["n_stances"] >= 28 and record["event_timing"]["td_shift_s"] == pytest.approx(0.040, abs=0.01)
    # the toe-off's slope against the rhythm is in the file with what it was fitted from (0 when the span is too narrow)
    timing = record["event_timing"]
    assert (
        det["to_offset_step_gain"] == pytest.approx(timing["to_gain_shift"]) and abs(det["to_offset_step_gain"]) <= 1.0
    )
    lo, hi = timing["rhythm_range_s"]
    assert 0.25 <= lo <= hi <= 0.45
    assert (timing["to_gain_shift"] == 0.0) == (hi - lo < 0.05)
    assert "toe-off slope against the rhythm: " in capsys.readouterr().err
    # without the timing step the same start cannot calibrate
    rc = calibrate_athlete.main([*map(str, sample_bags), "-o", str(tmp_path / "no.yaml"), *common, "--no-timing"])
    assert rc == 3 and "within 20 ms" in capsys.readouterr().err
    # the athlete file carries the timing into reprocessing
    res = tmp_path / "res"
    assert (
        reprocess_bag.main(
            [str(sample_bags[0]), "-o", str(res), "--params-file", str(out), "--reference-topic", "force_plate"]
        )
        == 0
    )
    assert json.loads((res / "metrics.json").read_text())["stance_f1"] >= 0.95


def test_import_csv_writes_each_foot_force(tmp_path: Path, capsys) -> None:
    s = running_stream(duration_s=6.0)
    left = np.where(np.arange(len(s.t_s)) % 2 == 0, s.grf_per_kg * 70.0, 0.0)
    rows = ["time_s,acc_x,acc_y,acc_z,force_z,force_left_z,force_right_z"]
    rows += [
        f"{t:.4f},{a[0]:.4f},{a[1]:.4f},{a[2]:.4f},{f * 70:.3f},{fl:.3f},{f * 70 - fl:.3f}"
        for t, a, f, fl in zip(s.t_s, s.accel_mps2, s.grf_per_kg, left)
    ]
    csv = tmp_path / "feet.csv"
    csv.write_text("\n".join(rows) + "\n")
    assert import_csv.main([str(csv), "-o", str(tmp_path / "bag")]) == 0
    topics = {t.name: t.count for t in bag_topics(tmp_path / "bag")}
    assert topics == {
        "imu": len(s.t_s),
        "force_plate": len(s.t_s),
        "force_plate/left": len(s.t_s),
        "force_plate/right": len(s.t_s),
    }
    assert "force_plate/left" in capsys.readouterr().out
    # one foot column alone is refused with the reason
    (tmp_path / "one.csv").write_text("time_s,acc_x,acc_y,acc_z,force_left_z\n0,0,0,9.8,0\n0.002,0,0,9.8,0\n")
    assert import_csv.main([str(tmp_path / "one.csv"), "-o", str(tmp_path / "b2")]) == 3
    assert "force_left_z without its pair" in capsys.readouterr().err


def test_a_foot_on_both_belts_is_one_contact_without_a_foot() -> None:
    from lab.validation.generalisation import _per_foot_contacts

    t = np.arange(0.0, 2.0, 0.001)

    def hump(t0: float, t1: float) -> np.ndarray:
        return np.where((t > t0) & (t < t1), 1500.0 * np.sin(np.pi * (t - t0) / (t1 - t0)), 0.0)

    left = hump(0.2, 0.45) + hump(1.25, 1.5) * 0.6  # the third contact straddles the split: 60 % left
    right = hump(0.75, 1.0) + hump(1.26, 1.49) * 0.4
    out = _per_foot_contacts(t, left, right, 75.0)
    assert [foot for _, foot, *_ in out] == ["L", "R", None]
    c, _, t_c, f_c = out[2]
    assert abs(c.touchdown_s - 1.25) < 0.01 and abs(c.toeoff_s - 1.5) < 0.01
    assert abs(f_c.max() - 1500.0 / 75.0) < 0.5  # both belts' force, per kg


def test_a_merged_double_contact_holds_a_second_step() -> None:
    from running_load.evaluation.reference import ReferenceContact

    refs = [ReferenceContact(0.0, 0.25, 0, 1), ReferenceContact(0.35, 0.95, 1, 2), ReferenceContact(1.05, 1.30, 2, 3)]
    found = [0.005, 0.352, 0.66, 1.04]  # the middle reference is two steps with no flight between
    plain = match_contacts(found, refs, 0.02)
    assert (plain.true_positives, plain.false_positives, plain.false_negatives) == (3, 1, 0)
    merged = match_contacts(found, refs, 0.02, merged_longer_than_s=0.45)
    assert (merged.true_positives, merged.false_positives, merged.false_negatives) == (4, 0, 0)
    assert merged.pairs == plain.pairs  # the second step has no reference time
    missed = match_contacts([0.005, 0.352, 1.04], refs, 0.02, merged_longer_than_s=0.45)
    assert (missed.true_positives, missed.false_positives, missed.false_negatives) == (3, 0, 1)


def _bag_arrays(bag: Path) -> dict[str, np.ndarray]:
    from running_load.io.bags import bag_reader

    out: dict[str, list] = {}
    with bag_reader(bag) as reader:
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "imu":
                a, w, q = msg.linear_acceleration, msg.angular_velocity, msg.orientation
                out.setdefault("imu", []).append([a.x, a.y, a.z, w.x, w.y, w.z, q.x, q.y, q.z, q.w])
            else:
                out.setdefault(conn.topic, []).append(msg.wrench.force.z)
    return {k: np.array(v) for k, v in out.items()}


def test_import_trc_reads_the_labs_axes_from_the_files(hamner: Path, tmp_path: Path, capsys) -> None:
    """A Z-up lab, a runner facing -X and a plate reporting the action: the same bag as OpenSim's axes give."""
    trc, mot = hamner / "subject01" / "Run_3.trc", hamner / "subject01" / "Run_3_grf.mot"
    # new lab (x', y', z') = (-x, z, y) of OpenSim's (a proper rotation: forward is -X', up is +Z')
    lines = trc.read_text().splitlines()
    rows = []
    for line in lines[5:]:
        cells = line.split("\t")
        for k in range(2, len(cells) - 2, 3):
            x, y, z = cells[k : k + 3]
            cells[k : k + 3] = [repr(-float(x)) if x.strip() else x, z, y]
        rows.append("\t".join(cells))
    (tmp_path / "z.trc").write_text("\n".join(lines[:5] + rows) + "\n")
    text = mot.read_text().splitlines()
    end = next(i for i, ln in enumerate(text) if ln.strip() == "endheader")
    cols = text[end + 1].split()
    data = np.loadtxt(text[end + 2 :], ndmin=2)
    new = data.copy()
    for i, c in enumerate(cols):
        if "ground_force_v" in c:
            base = c[:-1]
            # the new lab's axes, and the plate's sign turned (it reports the force on it)
            new[:, i] = -{
                "x": -data[:, cols.index(base + "x")],
                "y": data[:, cols.index(base + "z")],
                "z": data[:, cols.index(base + "y")],
            }[c[-1]]
    np.savetxt(
        tmp_path / "z.mot", new, delimiter="\t", header="\n".join(text[: end + 1]) + "\n" + "\t".join(cols), comments=""
    )
    args = ["--site", "sacrum", "--body-mass-kg", "72.84"]
    assert import_trc.main([str(trc), str(mot), "-o", str(tmp_path / "a"), *args]) == 0
    capsys.readouterr()
    assert import_trc.main([str(tmp_path / "z.trc"), str(tmp_path / "z.mot"), "-o", str(tmp_path / "b"), *args]) == 0
    err = capsys.readouterr().err
    assert "up is +Z and forward -X" in err and "its sign is turned" in err
    a, b = _bag_arrays(tmp_path / "a"), _bag_arrays(tmp_path / "b")
    assert set(a) == set(b) == {"imu", "force_plate", "force_plate/left", "force_plate/right"}
    np.testing.assert_allclose(b["imu"][:, :6], a["imu"][:, :6], atol=1e-6)  # the sensor sees the same body
    # the world frame (x forward, z up) is the same: the quaternions agree up to their sign
    assert np.min(np.abs(np.sum(a["imu"][:, 6:] * b["imu"][:, 6:], axis=1))) > 1 - 1e-9
    for topic in ("force_plate", "force_plate/left", "force_plate/right"):
        np.testing.assert_allclose(b[topic], a[topic], atol=1e-3)


def test_hamner_recordings_leave_out_what_they_cannot_read(hamner: Path, tmp_path: Path, capsys) -> None:
    """One odd trial does not stop a validation: a site without its markers is left out with a note."""
    from lab.validation.generalisation import hamner_recordings

    (tmp_path / "subject01").mkdir()
    lines = (hamner / "subjects.csv").read_text().splitlines()
    (tmp_path / "subjects.csv").write_text(
        "\n".join([lines[0]] + [ln for ln in lines[1:] if ln.startswith("subject01")]) + "\n"
    )
    for name in ("Run_4.trc", "Run_4_grf.mot", "Run_3_grf.mot"):
        (tmp_path / "subject01" / name).symlink_to(hamner / "subject01" / name)
    trc = (hamner / "subject01" / "Run_3.trc").read_text().splitlines()
    trc[3] = trc[3].replace("\tC7\t", "\tC7x\t")  # the upper-back marker renamed: no c7 site in this trial
    (tmp_path / "subject01" / "Run_3.trc").write_text("\n".join(trc) + "\n")
    recs = hamner_recordings(tmp_path)
    assert [r.label for r in recs] == ["subject01 3 m/s sacrum", "subject01 4 m/s sacrum", "subject01 4 m/s c7"]
    err = capsys.readouterr().err
    assert "subject01 3 m/s c7 left out" in err and "C7" in err
    assert all(len(r.contacts) >= 10 and {c[1] for c in r.contacts} == {"L", "R"} for r in recs)


def test_the_free_fall_level_narrows_the_pelvis_toeoffs_held_out(hamner: Path) -> None:
    """At the pelvis' centre the free-fall level cue narrows the toe-off limits, held out by runner.

    C7 keeps the edge.
    """
    from lab.validation import generalisation as gen

    recs = gen.hamner_recordings(hamner)
    spread: dict[float, dict[str, float]] = {}
    for level_g in (0.0, DetectorSettings().level_toeoff_g):
        base = DetectorSettings(level_toeoff_g=level_g)
        lags = gen.runner_lags(recs, base)
        errors: dict[tuple[str, float], list[float]] = {}
        cues: dict[str, set[str]] = {"sacrum": set(), "c7": set()}
        for rec in recs:
            found = gen.detect(rec, gen.held_out_settings(lags, rec.runner, base))
            refs = [c for c, *_ in rec.contacts]
            for i, j in match_contacts([d.stance.touchdown_s for d in found], refs, 0.02).pairs:
                errors.setdefault((rec.site, rec.speed_mps), []).append(found[i].stance.toeoff_s - refs[j].toeoff_s)
                cues[rec.site].add(found[i].toeoff_cue)
        assert cues["c7"] == {"edge"}
        assert ("free_fall_level" in cues["sacrum"]) == (level_g > 0)
        # the wider of the 95 % limits of agreement (bias +- 1.96 SD), ms
        spread[level_g] = {
            f"{site} {speed:g}": 1e3 * (abs(np.mean(e)) + 1.96 * np.std(e)) for (site, speed), e in errors.items()
        }
    without, with_level = spread[0.0], spread[DetectorSettings().level_toeoff_g]
    # measured (ms): sacrum 3/4/5 m/s 30.0/25.6/37.6 -> 24.8/17.4/30.0 (2 m/s 50.6 -> 48.3); C7 unchanged
    for group in ("sacrum 3", "sacrum 4", "sacrum 5"):
        assert with_level[group] < without[group] - 3.0, (group, without[group], with_level[group])
    assert with_level["sacrum 4"] < 20.0
    for group in ("c7 2", "c7 3", "c7 4", "c7 5"):
        assert with_level[group] == pytest.approx(without[group], abs=0.5), group


def _paced(recs: list, speeds: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, list]:
    """One runner's trials at ``speeds`` joined into one stream, each cut in the middle of its first and last flight.

    Returns the stamps, specific force, angular velocity and the reference contacts as
    (contact, trial's place in ``speeds``, the contact's place in its trial).
    """
    by_speed = {r.speed_mps: r for r in recs}
    ts, accs, gyros, contacts = [], [], [], []
    t_next = 0.0
    for place, speed in enumerate(speeds):
        rec = by_speed[speed]
        c = [x[0] for x in rec.contacts]
        keep = (rec.t_s >= 0.5 * (c[0].toeoff_s + c[1].touchdown_s)) & (
            rec.t_s < 0.5 * (c[-2].toeoff_s + c[-1].touchdown_s)
        )
        shift = t_next - rec.t_s[keep][0]
        ts.append(rec.t_s[keep] + shift)
        accs.append(rec.accel_mps2[keep])
        gyros.append(None if rec.gyro_radps is None else rec.gyro_radps[keep])
        contacts += [
            (dataclasses.replace(x, touchdown_s=x.touchdown_s + shift, toeoff_s=x.toeoff_s + shift), place, k)
            for k, x in enumerate(c[1:-1])
        ]
        t_next = ts[-1][-1] + float(np.median(np.diff(rec.t_s)))
    gyro = None if gyros[0] is None else np.concatenate(gyros)
    return np.concatenate(ts), np.concatenate(accs), gyro, contacts


def test_the_toeoff_lags_take_a_change_of_pace_within_three_stances(hamner: Path) -> None:
    """The lags' rhythm holds the stance's own step: after a change of pace the toe-offs take it within three stances.

    Each runner's trials at 2, 5, 3 and 4 m/s are joined in flight into one stream (a change of
    pace between steps, both sites). With the rhythm the median of the 8 steps before the stance,
    the toe-off ran late after a speed-up and early after a slow-down for 4-5 stances (the
    stale, longer or shorter rhythm); with the stance's own step among the last 4 the 3rd-5th
    stances keep under a third of that difference. Measured (mean toe-off error, ms, the 3rd-5th stances after a
    change, speed-ups minus slow-downs; population lags): sacrum +33.9 -> +9.7, C7 +16.7 -> -2.4
    (own step and the 8 before it -> own step and the 3 before it).
    """
    from lab.validation import generalisation as gen

    recs = gen.hamner_recordings(hamner)
    signature: dict[tuple[str, int], float] = {}
    speeds = (2.0, 5.0, 3.0, 4.0)
    for steps in (9, DetectorSettings().rhythm_steps):
        after: dict[tuple[str, str], list[float]] = {}
        for site in ("sacrum", "c7"):
            for runner in sorted({r.runner for r in recs}):
                t, acc, gyro, contacts = _paced([r for r in recs if r.runner == runner and r.site == site], speeds)
                settings = DetectorSettings(rhythm_steps=steps, sensor_site=gen.SITE_OF[site])
                det = StanceDetector(settings)
                found = det.push_many(t, acc, gyro=gyro) + det.flush()
                refs = [c for c, _, _ in contacts]
                for i, j in match_contacts([d.stance.touchdown_s for d in found], refs, 0.02).pairs:
                    _, place, k = contacts[j]
                    if place > 0 and 2 <= k <= 4:
                        change = "up" if speeds[place] > speeds[place - 1] else "down"
                        after.setdefault((site, change), []).append(found[i].stance.toeoff_s - refs[j].toeoff_s)
        for site in ("sacrum", "c7"):
            signature[site, steps] = 1e3 * (np.mean(after[site, "up"]) - np.mean(after[site, "down"]))
    for site in ("sacrum", "c7"):
        assert abs(signature[site, 4]) < 0.4 * abs(signature[site, 9]), (site, signature)
        assert abs(signature[site, 4]) < 12.0, (site, signature)


def test_the_rhythm_window_holds_the_longest_rhythm_steps() -> None:
    """``rhythm_steps`` reads the stance's own step and up to 8 kept ones.

    The detector keeps that many; others are refused.
    """
    from running_load.segmentation import detector, settings

    assert detector.RHYTHM_WINDOW >= settings.RHYTHM_STEPS_MAX - 1
    s = running_stream(duration_s=8.0, step_s=0.33)
    for steps in (1, settings.RHYTHM_STEPS_MAX):
        det = StanceDetector(DetectorSettings(rhythm_steps=steps))
        rhythms = [d.stance.extra["rhythm_s"] for d in det.push_many(s.t_s, s.accel_mps2) + det.flush()]
        assert len(rhythms) >= 18 and all(abs(r - 0.33) < 0.015 for r in rhythms[2:]), (steps, rhythms)
    for bad in (0, 10, 2.0, True):
        with pytest.raises(SettingsError, match="rhythm_steps"):
            DetectorSettings(rhythm_steps=bad)


def test_the_force_tail_runs_from_its_last_fall_through_the_level_to_the_toeoff() -> None:
    """A force falling linearly from 2.5 BW to zero over 100 ms.

    Its tail below 0.3 BW is 12 % of the fall, less what lies under 20 N.
    """
    from lab.validation import generalisation as gen

    t = np.arange(0.0, 0.2001, 0.001)
    f = np.where(t <= 0.1, 2.5 * G * t / 0.1, 2.5 * G * (0.2 - t) / 0.1)  # N/kg
    mass_kg = 70.0
    toeoff_s = 0.2 - 0.1 * (20.0 / mass_kg) / (2.5 * G)  # where it falls through 20 N
    assert gen.force_tail_s(t, f, toeoff_s) == pytest.approx((0.1 * 0.3 / 2.5) - (0.2 - toeoff_s), abs=1e-9)
    # a bump after the fall through the level starts the tail again from its own fall
    bumped = np.where((t > 0.19) & (t < 0.195), 0.5 * G, f)
    assert gen.force_tail_s(t, bumped, toeoff_s) < 0.006
    assert math.isnan(gen.force_tail_s(t, 0.2 * f / 2.5, toeoff_s))  # never above 0.3 BW: no tail


def test_at_2_mps_the_runners_force_tails_alone_fill_the_toeoff_limits(hamner: Path) -> None:
    """The force's tail below the trunk's cue differs between runners at 2 m/s by more than a +-25 ms limit can hold.

    The same detector on the force itself (a perfect centre-of-mass signal, lags held out by runner)
    is then outside +-25 ms at 2 m/s but well inside at 5 m/s, where the trunk signal's own motion
    is what widens the pelvis' limits.
    """
    from lab.validation import generalisation as gen

    recs = gen.hamner_recordings(hamner)
    tails = gen.force_tails(recs)
    # measured (ms): between-runner SD 12.6 / 5.6 / 6.2 / 4.3 at 2-5 m/s, within a trial 5.2 / 1.1 / 0.7 / 1.0
    assert tails["sacrum", "2"]["between_sd_s"] * 1.96 > 0.022
    for speed in ("3", "4", "5"):
        assert tails["sacrum", speed]["between_sd_s"] < 0.008, speed
        assert tails["sacrum", speed]["within_sd_s"] < 0.003, speed
    forced = gen.force_signal_events(recs, DetectorSettings())
    limits = {speed: gen._stats(forced["sacrum", speed].to_err)[1:] for speed in ("2", "5")}  # 95 % limits, ms
    # measured: -34 / +34 ms at 2 m/s, -11 / +7 at 5 m/s (the six runners; lab/results/validation.md, with the Alcantara
    # runner among the held-out lags: -37 / +32 and -12 / +7; the pelvis' trunk signal at 5 m/s: -27 / +22)
    assert max(-limits["2"][0], limits["2"][1]) > 28.0, limits
    assert max(-limits["5"][0], limits["5"][1]) < 15.0, limits
    assert all(f >= 0.98 for f in forced["sacrum", "5"].f1_trials)


def test_the_contact_time_spread_splits_each_runners_offset_from_the_rest() -> None:
    """Two runners 20 ms apart with 2 ms scatter.

    The split names both, and taking each one's mean off leaves the scatter.
    """
    from lab.validation import generalisation as gen

    rng = np.random.default_rng(5)
    trials = []
    for runner, offset_s in (("a", 0.010), ("b", -0.010)):
        for _ in range(2):
            err = offset_s + rng.normal(0.0, 0.002, 40)
            trials.append({"group": ("sacrum", "4"), "runner": runner, "ct_err_s": list(err), "ct_ref_s": [0.2] * 40})
    trials.append(
        {"group": ("c7", "4"), "runner": "a", "ct_err_s": [0.0, 0.001], "ct_ref_s": [0.2, 0.2]}
    )  # too few: no group
    spread = gen.contact_time_spread(trials)
    assert list(spread) == [("sacrum", "4")]
    sp = spread["sacrum", "4"]
    assert sp["runner_means_s"]["a"] == pytest.approx(0.010, abs=0.001) and sp["runner_means_s"]["b"] == pytest.approx(
        -0.010, abs=0.001
    )
    assert sp["between_sd_s"] == pytest.approx(0.0141, abs=0.001)  # two means 20 ms apart
    assert sp["within_sd_s"] == pytest.approx(0.002, abs=0.0005)
    assert sp["mape_pct"] == pytest.approx(5.0, abs=0.2)  # 10 ms of 200
    assert sp["offset_removed_mape_pct"] == pytest.approx(100 * 0.0016 / 0.2, abs=0.15)  # mean |N(0, 2 ms)| of 200 ms


def test_at_the_upper_back_the_contact_time_error_is_each_runners_own_offset(hamner: Path) -> None:
    """C7 at 4 m/s, lags held out by runner.

    The runners' mean contact-time errors spread far more than the stances within a trial.
    """
    from lab.validation import generalisation as gen

    recs = gen.hamner_recordings(hamner)
    lags = gen.runner_lags(recs, DetectorSettings())  # every speed: the lags' slope against the rhythm needs them
    trials = []
    for rec in [r for r in recs if r.speed_mps == 4.0]:
        row = gen.EventRow(rec.label)
        row.add(rec, gen.detect(rec, gen.held_out_settings(lags, rec.runner, DetectorSettings())))
        trials.append(
            {"group": (rec.site, "4"), "runner": rec.runner, "ct_ref_s": row.ct_ref_s, "ct_err_s": row.ct_err}
        )
    sp = gen.contact_time_spread(trials)
    c7, pelvis = sp["c7", "4"], sp["sacrum", "4"]
    # measured (ms): c7 runner SD 14.2, within a trial 3.9, MAPE 5.2 % -> 1.4 % less each runner's mean; the pelvis
    # 6.2 / 6.9 (lab/results/validation.md, with the Alcantara runner among the lags: c7 13.9 / 3.9, 5.1 -> 1.4 %)
    assert c7["between_sd_s"] > 2.5 * c7["within_sd_s"], c7
    assert c7["offset_removed_mape_pct"] < 0.5 * c7["mape_pct"], c7
    assert pelvis["between_sd_s"] < 0.6 * c7["between_sd_s"], (pelvis, c7)
