"""Every runner, speed and site: marker import, stance events, foot labels, event timing calibration."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from running_load.io.trc import read_trc, virtual_imu
from running_load.evaluation.matching import match_contacts
from running_load.segmentation import DetectorSettings, StanceDetector
from running_load.errors import SettingsError
from running_load.segmentation.foot import FootLabeller
from running_load.signal.synthetic import running_stream
from helpers import stumbling_stream

REPO = Path(__file__).resolve().parents[2]
SAMPLES = sorted((REPO / "data" / "sample").glob("*.csv"))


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
