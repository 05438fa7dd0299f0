"""Per-athlete calibration: recovery on synthetic stances, the athlete file, its use, its errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from running_load.calibration import (
    CalibrationError,
    CalibrationSettings,
    calibrate,
    calibrate_msd,
    paired_differences,
    refine_fit_settings,
    stances_from_bag,
)
from running_load.cli import calibrate_athlete, import_csv, reprocess_bag
from running_load.pipeline.config import (
    calibration_warnings,
    detector_settings,
    load_model,
    read_params_file,
)
from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.errors import SettingsError
from running_load.io.bags import (
    IMU_TYPE,
    TYPESTORE,
    WRENCH_TYPE,
    atomic_bag_writer,
    imu_message,
    wrench_message,
)
from running_load.io.csv_recording import read_csv_recording
from running_load.model.linear_transfer import n_coefficients
from running_load.model.msd import MsdParameters, simulate
from running_load.offline.reprocess import reprocess
from running_load.evaluation.reference import ReferenceContact
from running_load.signal.stance import Stance
from running_load.evaluation import ReferenceStance

REPO = Path(__file__).resolve().parents[2]
SAMPLES = sorted((REPO / "data" / "sample").glob("alcantara2022_trial*.csv"))
MASS = 76.8


def _synthetic_stances(theta: tuple[float, float, float, float], n: int, seed: int = 0) -> list[ReferenceStance]:
    """Stances simulated by the MSD model itself from varied touch-down states (500 Hz)."""
    rng = np.random.default_rng(seed)
    params = MsdParameters(*theta)
    out = []
    t0 = 100.0
    for k in range(n):
        v = rng.uniform(0.5, 1.0)
        x0 = np.array([rng.uniform(-0.004, 0.004), v, 0.0, v * rng.uniform(0.8, 1.2)])
        t = np.arange(0, 0.5, 0.002)
        r = simulate(params, x0, t)
        after = np.flatnonzero((t > 0.08) & (r.grf_per_kg <= 0))
        stop = int(after[0]) if after.size else len(t) - 1
        tc = float(t[stop])
        t_abs = t0 + t[: stop + 1]
        stance = Stance(t_abs, r.trunk_specific_force_mps2[: stop + 1], t0, t0 + tc, step_time_s=tc * 2.2)
        contact = ReferenceContact(t0, t0 + tc, 0, stop + 1)
        out.append(ReferenceStance(k, contact, stance, t_abs, np.maximum(r.grf_per_kg[: stop + 1], 0.0)))
        t0 += 1.0
    return out


@pytest.mark.slow
def test_fixed_dynamics_calibration_recovers_known_parameters() -> None:
    truth = (4.0, 700.0, 5000.0, 0.35)
    stances = _synthetic_stances(truth, 24)
    # the paper's trunk-only objective: at the true dynamics the per-step fit reproduces the force
    base = {"objective": "seed", "cutoff_hz": 100.0}
    values = calibrate_msd(
        stances, base, CalibrationSettings(msd_mode="fixed", max_evaluations=400, max_msd_stances=24)
    )
    got = [values[k] for k in ("prior_lam", "prior_w1_sq", "prior_w2_sq", "prior_zeta")]
    assert values["fixed_dynamics"] is True
    for name, g, t in zip(("lam", "w1_sq", "w2_sq", "zeta"), got, truth):
        assert g == pytest.approx(t, rel=0.15), (name, got)
    # and the calibrated model predicts the force it was not shown
    from running_load.calibration import summarise

    fresh = _synthetic_stances(truth, 10, seed=1)
    assert summarise(fresh, values)["rmse_bw_median"] < 0.03
    assert summarise(fresh, dict(base, model="msd"))["rmse_bw_median"] > 0.05  # the uncalibrated fit does not


def test_too_few_stances_is_a_calibration_error() -> None:
    with pytest.raises(CalibrationError, match="12 stances .* at least 20"):
        calibrate(_synthetic_stances((4.0, 700.0, 5000.0, 0.35), 12))


@pytest.fixture(scope="module")
def sample_bags(tmp_path_factory) -> list[Path]:
    root = tmp_path_factory.mktemp("bags")
    bags = []
    for csv in SAMPLES:
        bag = root / csv.stem
        assert import_csv.main([str(csv), "-o", str(bag)]) == 0
        bags.append(bag)
    return bags


@pytest.fixture(scope="module")
def athlete_file(sample_bags: list[Path], tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("athlete") / "athlete.yaml"
    rc = calibrate_athlete.main([
        *map(str, sample_bags),
        "-o",
        str(out),
        "--reference-topic",
        "force_plate",
        "--body-mass-kg",
        str(MASS),
        "--cv-folds",
        "2",
        "--max-evaluations",
        "8",
        "--max-msd-stances",
        "10",
    ])
    assert rc == 0
    return out


@pytest.mark.slow
def test_athlete_file_holds_models_and_provenance(athlete_file: Path, sample_bags: list[Path]) -> None:
    data = yaml.safe_load(athlete_file.read_text())
    p = data["load_estimator"]["ros__parameters"]
    assert p["model"] in ("msd", "linear_transfer")
    assert p["body_mass_kg"] == p["calibration_body_mass_kg"] == MASS
    record = json.loads(p["calibration_provenance"])
    cv = record["cross_validated"]
    if record["kept_uncalibrated"]:
        # no calibrated model beat none on the held-out stances: the file keeps the uncalibrated msd
        assert p["model"] == "msd" and "lt_coefficients" not in p
        assert not any(
            row["rmse_bw_median"] < cv["uncalibrated msd"]["rmse_bw_median"]
            and row["active_peak_mape"] <= cv["uncalibrated msd"]["active_peak_mape"]
            for name, row in cv.items()
            if name != "uncalibrated msd"
        )
    else:
        assert len(p["lt_coefficients"]) == 2 * p["lt_half_taps"] + 1 + 2 * p["lt_harmonics"] + 1
        assert all(isinstance(c, float) for c in p["lt_coefficients"])  # a DOUBLE_ARRAY for rclpy
        assert p["fixed_dynamics"] is False and p["prior_weight"] > 0
    assert [i["bag"] for i in record["inputs"]] == [str(b) for b in sample_bags]
    assert record["n_stances"] >= 28 and record["created_utc"].startswith("20")
    for key, value in record["fit_settings_refined"].items():  # what the refinement changed is in the file
        assert p[key] == value
    if record["fit_settings_refined"]:
        assert "# msd fit settings changed by the calibration: " in athlete_file.read_text()
    assert set(cv) == {"msd", "linear_transfer", "uncalibrated msd"}
    for row in cv.values():
        assert row["n"] >= 28 and 0.05 < row["rmse_bw_median"] < 0.5
    # the file is a valid parameter file for both tools
    values = read_params_file(athlete_file)["load_estimator"]
    assert load_model(values).name.startswith(p["model"])
    if not record["kept_uncalibrated"]:
        assert load_model(dict(values, model="linear_transfer")).name == "linear_transfer"
    assert calibration_warnings(values) == []


@pytest.mark.slow
def test_reprocess_with_athlete_file_equals_the_core(
    athlete_file: Path, sample_bags: list[Path], tmp_path: Path
) -> None:
    out = tmp_path / "out"
    rc = reprocess_bag.main(
        [str(sample_bags[0]), "-o", str(out), "--params-file", str(athlete_file), "--reference-topic", "force_plate"]
    )
    assert rc == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["grf_rmse_bw_median"] < 0.3
    values = read_params_file(athlete_file)["load_estimator"]
    core = reprocess(sample_bags[0], None, detector_settings({}), load_model(values), MASS).steps
    rows = (out / "steps.csv").read_text().strip().splitlines()
    assert len(rows) - 1 == sum(1 for s in core if s.features is not None) >= 14


def test_other_body_mass_at_use_is_warned(athlete_file: Path, sample_bags: list[Path], tmp_path: Path, capsys) -> None:
    values = read_params_file(athlete_file)["load_estimator"]
    (warning,) = calibration_warnings(dict(values, body_mass_kg=82.0))
    assert "82.0 kg differs from the calibration's 76.8 kg" in warning
    rc = reprocess_bag.main(
        [str(sample_bags[0]), "-o", str(tmp_path / "o"), "--params-file", str(athlete_file), "--body-mass-kg", "82"]
    )
    assert rc == 0
    assert "differs from the calibration's 76.8 kg" in capsys.readouterr().err
    with pytest.raises(SettingsError, match="calibration_body_mass_kg"):
        calibration_warnings(dict(values, calibration_body_mass_kg=0.0))


def _bag(path: Path, csv: Path, force_shift_s: float = 0.0, force_scale: float = 1.0) -> Path:
    rec = read_csv_recording(csv)
    with atomic_bag_writer(path) as w:
        ci = w.add_connection("imu", IMU_TYPE, typestore=TYPESTORE)
        cf = w.add_connection("force_plate", WRENCH_TYPE, typestore=TYPESTORE)
        for t, a, f in zip(rec.t_s + 1.0, rec.accel_mps2, rec.force_n):
            ns = int(round(t * 1e9))
            w.write(ci, ns, TYPESTORE.serialize_cdr(imu_message(ns, tuple(a), "imu"), IMU_TYPE))
            fs = int(round((t + force_shift_s) * 1e9))
            w.write(cf, fs, TYPESTORE.serialize_cdr(wrench_message(fs, f * force_scale, "plate"), WRENCH_TYPE))
    return path


@pytest.mark.parametrize(
    ("kind", "message"),
    [
        ("no_overlap", "no overlap between the IMU stances"),
        ("no_contacts", "no contact above 20 N"),
        ("missing_topic", "no reference topic 'plate'"),
        ("too_few", "15 stances have both the trunk signal and the reference force; at least 20"),
    ],
)
def test_calibration_inputs_that_cannot_calibrate(kind: str, message: str, tmp_path: Path, capsys) -> None:
    csv = SAMPLES[0]
    bag = _bag(
        tmp_path / "b",
        csv,
        force_shift_s=100.0 if kind == "no_overlap" else 0.0,
        force_scale=0.01 if kind == "no_contacts" else 1.0,
    )
    topic = "plate" if kind == "missing_topic" else "force_plate"
    out = tmp_path / "a.yaml"
    rc = calibrate_athlete.main(
        [str(bag), "-o", str(out), "--reference-topic", topic, "--body-mass-kg", "76.8", "--cv-folds", "0"]
    )
    err = capsys.readouterr().err
    assert rc == 3 and message in err, err
    assert not out.exists()


def test_existing_output_is_refused(athlete_file: Path, sample_bags: list[Path]) -> None:
    before = athlete_file.read_bytes()
    rc = calibrate_athlete.main(
        [str(sample_bags[0]), "-o", str(athlete_file), "--reference-topic", "force_plate", "--body-mass-kg", "70"]
    )
    assert rc == 4 and athlete_file.read_bytes() == before


def test_stances_from_bag_pairs_detector_and_force(sample_bags: list[Path]) -> None:
    stances, summary = stances_from_bag(sample_bags[0], "force_plate", MASS, detector_settings({}))
    assert summary["force_contacts"] == 15 and summary["matched_stances"] == len(stances) >= 14
    for s in stances:
        assert abs(s.stance.touchdown_s - s.contact.touchdown_s) <= 0.02
        assert 1.5 < s.force_ref_per_kg.max() / G < 4.0  # an active peak in body weights


@pytest.mark.slow
def test_refinement_keeps_only_the_changes_that_pay(sample_bags: list[Path]) -> None:
    """The fit's cut-off and constraint weights change only when the force error drops by the margin on both trials."""
    stances = [s for b in sample_bags for s in stances_from_bag(b, "force_plate", MASS, detector_settings({}))[0]]
    # a parameter file with a cut-off that smears the impact (4 Hz): the refinement repairs it
    values, record = refine_fit_settings({"model": "msd", "cutoff_hz": 4.0}, stances, 0.02)
    assert 6.0 <= record["changed"]["cutoff_hz"] <= 20.0, record
    assert len(record["cost_after"]) == 2  # the two trials of the sample are the two halves
    assert all(a < 0.98 * b for a, b in zip(record["cost_after"], record["cost_before"]))
    assert {k: v for k, v in values.items() if k != "model"} == record["changed"]
    # the default settings: whatever moves paid on both trials by the margin, and nothing else moves
    same, default = refine_fit_settings({"model": "msd"}, stances, 0.02)
    assert {k: v for k, v in same.items() if k != "model"} == default["changed"]
    if default["changed"]:
        assert all(a < 0.98 * b for a, b in zip(default["cost_after"], default["cost_before"])), default
    else:
        assert default["cost_after"] == default["cost_before"]
    unchanged, none = refine_fit_settings({"model": "msd", "cutoff_hz": 4.0}, stances, 0.9)
    assert none["changed"] == {} and unchanged == {"model": "msd", "cutoff_hz": 4.0}
    assert none["cost_after"] == none["cost_before"] == pytest.approx(record["cost_before"])


#: a linear transfer's coefficients for half_taps=10 and the default order
_LT_COEFFICIENTS = [0.0] * (n_coefficients(10, 6) - 1) + [G]


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda p: p.update(model="msd2"), "model must be one of"),
        # whichever model the calibration kept, the file then names a linear transfer with damaged coefficients
        (
            lambda p: p.update(lt_half_taps=11, lt_coefficients=_LT_COEFFICIENTS, model="linear_transfer"),
            "coefficients for half_taps=",
        ),
        (
            lambda p: p.update(
                lt_half_taps=10, lt_coefficients=[float("nan")] * len(_LT_COEFFICIENTS), model="linear_transfer"
            ),
            "must be a list of finite numbers",
        ),
        (lambda p: p.pop("calibration_body_mass_kg"), "no calibration_body_mass_kg"),
        (lambda p: p.update(prior_zeta=1e9), "prior_zeta=1000000000.0 is outside"),
        (lambda p: p.update(cutoff_hz="ten"), "cutoff_hz must be a number"),
    ],
    ids=["model", "coefficient-count", "nan-coefficient", "no-body-mass", "range", "type"],
)
def test_a_damaged_athlete_file_is_refused_with_its_reason(
    edit, message: str, athlete_file: Path, sample_bags: list[Path], tmp_path: Path, capsys
) -> None:
    data = yaml.safe_load(athlete_file.read_text())
    edit(data["load_estimator"]["ros__parameters"])
    damaged = tmp_path / "damaged.yaml"
    damaged.write_text(yaml.safe_dump(data))
    out = tmp_path / "out"
    rc = reprocess_bag.main([str(sample_bags[0]), "-o", str(out), "--params-file", str(damaged)])
    err = capsys.readouterr().err
    assert rc == 2 and message in err and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1 and not out.exists()


def test_a_merged_double_contact_times_no_offset() -> None:
    """A single plate's contact of two steps without flight (longer than 0.45 s) ends at the second step's toe-off."""
    contacts = [ReferenceContact(1.0, 1.25, 0, 10), ReferenceContact(1.6, 2.3, 10, 40)]
    d_td, d_to = paired_differences([(1.01, 1.22), (1.62, 1.9)], contacts, [(0, 0), (1, 1)])
    assert d_td == pytest.approx([-0.01]) and d_to == pytest.approx([0.03])
