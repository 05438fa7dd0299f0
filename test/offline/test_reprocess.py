"""reprocess_bag and import_csv on real bags in tmp_path."""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

import numpy as np
import pytest
from helpers import tree_digest

from running_load.cli import import_csv, reprocess_bag
from running_load.io.bags import bag_topics, write_recording_bag

REPO = Path(__file__).resolve().parents[2]
SAMPLE = REPO / "data" / "sample" / "alcantara2022_trial03_3.33mps_0deg.csv"
METRIC_KEYS = {
    "n_reference_stances",
    "n_detected_stances",
    "stance_f1",
    "touchdown_error_ms_median",
    "toeoff_error_ms_median",
    "contact_time_mape",
    "grf_rmse_bw_median",
    "grf_rmse_bw_mean",
    "whole_trial_rmse_bw",
    "active_peak_mape",
    "impact_peak_bias_bw",
    "impulse_mape",
    "grf_mse_nkg2_mean",
    "trunk_mse_mps2_mean",
    "bland_altman",
}


@pytest.fixture(scope="module")
def sample_bag(tmp_path_factory) -> Path:
    bag = tmp_path_factory.mktemp("in") / "session"
    assert import_csv.main([str(SAMPLE), "-o", str(bag)]) == 0
    return bag


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_reprocess_writes_bag_csv_report_and_metrics(tmp_path: Path, storage: str) -> None:
    bag = tmp_path / "in"
    assert import_csv.main([str(SAMPLE), "-o", str(bag), "--storage", storage]) == 0
    before = tree_digest(bag)
    out = tmp_path / "out"
    rc = reprocess_bag.main(
        [str(bag), "-o", str(out), "--reference-topic", "force_plate", "--body-mass-kg", "76.8", "--storage", storage]
    )
    assert rc == 0
    assert tree_digest(bag) == before  # the input is only read
    topics = {t.name: t for t in bag_topics(out / "bag")}
    assert topics["imu"].count == 2480 and topics["imu"].msgtype == "sensor_msgs/msg/Imu"
    assert topics["stance"].msgtype == "trajectory_msgs/msg/JointTrajectory"
    assert topics["step"].msgtype == "sensor_msgs/msg/JointState"
    assert topics["grf/active_peak"].count == topics["step"].count == topics["stance"].count >= 14
    rows = (out / "steps.csv").read_text().strip().splitlines()
    assert len(rows) == topics["step"].count + 1
    metrics = json.loads((out / "metrics.json").read_text())
    assert METRIC_KEYS <= set(metrics)
    assert metrics["n_reference_stances"] == 15 and metrics["stance_f1"] > 0.9
    assert metrics["grf_rmse_bw_median"] < 0.35 and metrics["impulse_mape"] < 8
    assert all(math.isfinite(metrics["bland_altman"][k]["bias"]) for k in ("active_peak_bw", "impulse_bws"))
    # the impact: the treadmill force of trial 3 has a transient in every stance (features/loading.py)
    assert metrics["n_transient_reference"] == 15
    recall = metrics["transient_recall"]
    assert 0.0 <= recall <= 1.0 and round(recall * 15) <= metrics["n_transient_estimate"]
    assert metrics["loading_rate_avg_n_pairs"] >= 14 and math.isfinite(metrics["loading_rate_avg_mape"])
    # steps.csv and the impact-peak topic say which steps have a transient: no impact peak without one
    table = list(csv.DictReader(io.StringIO((out / "steps.csv").read_text())))
    with_transient = [r for r in table if r["has_impact_transient"] not in ("", "0", "0.0")]
    assert all(r["impact_peak_bw"] in ("", "nan") for r in table if r not in with_transient)
    assert topics.get("grf/impact_peak") is None or topics["grf/impact_peak"].count == len(with_transient)
    for png in ("grf_steps", "loads_over_time", "contact_cadence", "overlay", "bland_altman"):
        assert (out / "report" / f"{png}.png").stat().st_size > 10_000
    assert "steps over" in (out / "report" / "summary.md").read_text()
    assert not list(tmp_path.glob(".*partial*"))


def test_refuses_existing_output_and_the_input_itself(sample_bag: Path, tmp_path: Path) -> None:
    (tmp_path / "exists").mkdir()
    assert reprocess_bag.main([str(sample_bag), "-o", str(tmp_path / "exists")]) == 4
    assert reprocess_bag.main([str(sample_bag), "-o", str(sample_bag)]) == 4
    assert reprocess_bag.main([str(sample_bag), "-o", str(sample_bag / "inside")]) == 4


def test_topic_problems_name_the_topics(sample_bag: Path, tmp_path: Path, capsys) -> None:
    assert reprocess_bag.main([str(sample_bag), "-o", str(tmp_path / "o1"), "--imu-topic", "vest/imu"]) == 3
    err = capsys.readouterr().err
    assert "vest/imu" in err and "imu (sensor_msgs/msg/Imu)" in err and "force_plate" in err
    assert reprocess_bag.main([str(sample_bag), "-o", str(tmp_path / "o2"), "--imu-topic", "force_plate"]) == 3
    assert "not sensor_msgs/msg/Imu" in capsys.readouterr().err
    assert reprocess_bag.main([str(sample_bag), "-o", str(tmp_path / "o3"), "--reference-topic", "plate"]) == 3
    assert not (tmp_path / "o1").exists() and not (tmp_path / "o3").exists()


def test_no_imu_topic_empty_bag_and_not_a_bag(tmp_path: Path, capsys) -> None:
    from running_load.io.bags import TYPESTORE, WRENCH_TYPE, atomic_bag_writer

    only_force = tmp_path / "force_only"
    with atomic_bag_writer(only_force) as w:
        w.add_connection("force_plate", WRENCH_TYPE, typestore=TYPESTORE)
    assert reprocess_bag.main([str(only_force), "-o", str(tmp_path / "o")]) == 3
    assert "no sensor_msgs/msg/Imu topic" in capsys.readouterr().err
    empty = tmp_path / "empty"
    write_recording_bag(empty, np.array([]), np.zeros((0, 3)))
    assert reprocess_bag.main([str(empty), "-o", str(tmp_path / "o2")]) == 3
    assert "no message" in capsys.readouterr().err
    assert reprocess_bag.main([str(tmp_path / "typo"), "-o", str(tmp_path / "o3")]) == 3
    err = capsys.readouterr().err
    assert (
        err.strip().endswith(f"no such bag (file or folder): {tmp_path / 'typo'}")
        and len(err.strip().splitlines()) == 1
    )
    assert not (tmp_path / "o3").exists()
    # what a newcomer hands it instead of a bag: the export itself, or a folder that holds no bag
    export = tmp_path / "run.csv"
    export.write_text("time_s,acc_x,acc_y,acc_z\n0,0,0,9.8\n")
    folder = tmp_path / "folder"
    (folder / "sub").mkdir(parents=True)
    (folder / "notes.txt").write_text("x")
    for path, words in (
        (
            export,
            f"not a bag but a CSV export: {export} (`estimate_csv {export}` estimates it; `import_csv {export} -o BAG`",
        ),
        (folder, f"not a bag (a folder without metadata.yaml, .mcap or .db3 file): {folder}"),
    ):
        assert reprocess_bag.main([str(path), "-o", str(tmp_path / "o4")]) == 3
        err = capsys.readouterr().err.strip()
        assert words in err and len(err.splitlines()) == 1, err
        assert not (tmp_path / "o4").exists()


def test_truncated_bag_is_a_one_line_error_and_leaves_nothing(sample_bag: Path, tmp_path: Path, capsys) -> None:
    import shutil

    bad = tmp_path / "truncated"
    shutil.copytree(sample_bag, bad)
    data = next(bad.glob("*.mcap"))
    data.write_bytes(data.read_bytes()[: data.stat().st_size // 2])
    rc = reprocess_bag.main([str(bad), "-o", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert rc == 3 and err.startswith("error:") and len(err.splitlines()) == 1
    assert not (tmp_path / "out").exists() and not list(tmp_path.glob(".*partial*"))


def test_several_inputs_in_parallel(sample_bag: Path, tmp_path: Path) -> None:
    second = tmp_path / "second"
    assert import_csv.main([str(REPO / "data/sample/alcantara2022_trial13_4.17mps_-10deg.csv"), "-o", str(second)]) == 0
    out = tmp_path / "many"
    assert (
        reprocess_bag.main([str(sample_bag), str(second), "-o", str(out), "--jobs", "2", "--body-mass-kg", "76.8"]) == 0
    )
    assert (out / "session" / "steps.csv").exists() and (out / "second" / "steps.csv").exists()


def test_import_csv_reports_bad_rows_by_line(tmp_path: Path, capsys) -> None:
    csv = tmp_path / "x.csv"
    rows = ["time_s,acc_x,acc_y,acc_z"] + [f"{k * 0.002:.3f},0,0,9.8" for k in range(300)]
    rows[11] = "0.020,abc,0,9.8"
    rows[51] = "0.001,0,0,9.8"  # time going back
    csv.write_text("\n".join(rows) + "\n")
    assert import_csv.main([str(csv), "-o", str(tmp_path / "b")]) == 0
    err = capsys.readouterr().err
    assert "line 12" in err and "line 52" in err
    rows[100:200] = ["x,y,z,w"] * 100
    csv.write_text("\n".join(rows) + "\n")
    assert import_csv.main([str(csv), "-o", str(tmp_path / "b2")]) == 3


def test_params_file_reaches_the_offline_pipeline(sample_bag: Path, tmp_path: Path) -> None:
    p = tmp_path / "p.yaml"
    p.write_text("load_estimator:\n  ros__parameters:\n    model: spring_mass\n    body_mass_kg: 76.8\n")
    assert reprocess_bag.main([str(sample_bag), "-o", str(tmp_path / "o"), "--params-file", str(p)]) == 0
    header = (tmp_path / "o" / "steps.csv").read_text().splitlines()[0]
    assert "active_peak_n" in header
    p.write_text("load_estimator:\n  ros__parameters:\n    model: knee\n")
    assert reprocess_bag.main([str(sample_bag), "-o", str(tmp_path / "o2"), "--params-file", str(p)]) == 2


def test_progress_bar_knows_its_total(tmp_path: Path, capsys) -> None:
    """The bar's total is the bag's IMU message count (so tqdm shows an ETA), and it ends full."""
    # tqdm reads TQDM_* once, when it is first imported (another test may have imported it): the
    # bar's end must be drawn without them (reprocess_bag refreshes the full bar)
    from running_load.cli import import_csv
    from running_load.cli.reprocess_bag import _imu_message_count, _process_one

    sample = Path(__file__).resolve().parents[2] / "data" / "sample" / "alcantara2022_trial03_3.33mps_0deg.csv"
    assert import_csv.main([str(sample), "-o", str(tmp_path / "bag")]) == 0
    assert _imu_message_count(tmp_path / "bag", None) == 2480
    assert _imu_message_count(tmp_path / "bag", "imu") == 2480
    capsys.readouterr()
    job = {
        "input": str(tmp_path / "bag"),
        "output": str(tmp_path / "out"),
        "detector": {},
        "estimator": {"model": "direct"},
        "imu_topic": None,
        "reference_topic": None,
        "storage": "mcap",
        "keep_going": False,
        "progress": True,
        "plots": False,
    }
    _, rc, _ = _process_one(job)
    err = capsys.readouterr().err
    assert rc == 0 and "2.48k/2.48k" in err, err
