"""Every runner, speed and site: marker import, stance events, foot labels, event timing calibration."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from running_load.calibration import CalibrationError, timing_from_differences
from running_load.cli import calibrate_athlete, import_csv, reprocess_bag
from running_load.segmentation import DetectorSettings, StanceDetector
from running_load.errors import SettingsError
from running_load.segmentation.settings import EDGE_LAG_REF_STEP_S
from running_load.signal.synthetic import running_stream

REPO = Path(__file__).resolve().parents[2]
SAMPLES = sorted((REPO / "data" / "sample").glob("*.csv"))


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


@pytest.fixture(scope="module")
def sample_bags(tmp_path_factory) -> list[Path]:
    root = tmp_path_factory.mktemp("bags")
    bags = []
    for csv in SAMPLES:
        assert import_csv.main([str(csv), "-o", str(root / csv.stem)]) == 0
        bags.append(root / csv.stem)
    return bags


@pytest.mark.slow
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


@pytest.mark.slow
def test_a_calibration_worse_than_none_is_not_written(sample_bags: list[Path], tmp_path: Path, capsys) -> None:
    """The README's own example: the model in the athlete file predicts the held-out stances no worse than none."""
    out = tmp_path / "athlete.yaml"
    args = [*map(str, sample_bags), "-o", str(out), "--reference-topic", "force_plate", "--body-mass-kg", "76.8"]
    assert calibrate_athlete.main(args) == 0
    est = yaml.safe_load(out.read_text())["load_estimator"]["ros__parameters"]
    record = json.loads(est["calibration_provenance"])
    cv = record["cross_validated"]
    uncal = cv["uncalibrated msd"]
    if record["kept_uncalibrated"]:
        assert est["model"] == "msd" and not any(k.startswith("prior_") for k in est)
        assert "keeps the uncalibrated model" in capsys.readouterr().err
    else:
        written = cv[est["model"]]
        assert written["rmse_bw_median"] < uncal["rmse_bw_median"]
        assert written["active_peak_mape"] <= uncal["active_peak_mape"]
