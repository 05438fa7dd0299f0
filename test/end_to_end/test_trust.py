"""The mistakes that gave a silent wrong result: each now says what is wrong, and every output says how it was made.

One test per mistake of the trust issue's list (the numbers in the docstrings); each failed before
its fix.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from running_load.cli import estimate_csv, import_csv, import_trc, reprocess_bag
from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.io.bags import ForceSeries, write_lab_bag, write_recording_bag

REPO = Path(__file__).resolve().parents[2]
SAMPLE = REPO / "data" / "sample" / "alcantara2022_trial03_3.33mps_0deg.csv"


def _strict(text: str):
    """JSON as a strict parser reads it: NaN and Infinity refused."""

    def refuse(name: str):
        raise ValueError(f"not JSON: {name}")

    return json.loads(text, parse_constant=refuse)


@pytest.fixture(scope="module")
def sample_bag(tmp_path_factory) -> Path:
    bag = tmp_path_factory.mktemp("trust") / "sample"
    assert import_csv.main([str(SAMPLE), "-o", str(bag)]) == 0
    return bag


@pytest.mark.parametrize(("axis", "reads"), [("y", "+0.00 g"), ("-z", "-1.")])
def test_1_a_wrong_vertical_axis_is_named_and_exits_3(
    axis: str, reads: str, sample_bag: Path, tmp_path: Path, capsys
) -> None:
    """1. A declared vertical axis that is not the sensor's: no step, and the line says which axis gravity is on."""
    assert estimate_csv.main([str(SAMPLE), "--vertical-axis", axis]) == 3
    err = capsys.readouterr().err
    assert f"vertical_axis is {axis}, which reads {reads}" in err and "gravity lies along z" in err, err
    assert reprocess_bag.main([str(sample_bag), "-o", str(tmp_path / "out"), "--vertical-axis", axis]) == 3
    err = capsys.readouterr().err
    assert "no running step" in err and "set vertical_axis to z or auto" in err, err
    assert (tmp_path / "out" / "report" / "summary.md").is_file()  # the report of what was seen is kept


def test_1_a_stream_without_running_exits_3_naming_what_to_check(tmp_path: Path, capsys) -> None:
    """1. Standing still: no step is an error of the input, with what to check, not "0 steps" and exit 0."""
    from running_load.signal.synthetic import standing_stream

    s = standing_stream(duration_s=5.0)
    write_recording_bag(tmp_path / "standing", s.t_s + 1.0, s.accel_mps2)
    assert reprocess_bag.main([str(tmp_path / "standing"), "-o", str(tmp_path / "out")]) == 3
    err = capsys.readouterr().err
    assert "no running step" in err and "min_range_g" in err, err


def test_2_a_stream_in_g_says_it_was_converted(tmp_path: Path, capsys) -> None:
    """2. g converted silently: reprocess_bag now warns, and summary.md says so."""
    from running_load.signal.synthetic import running_stream

    s = running_stream(duration_s=8.0, seed=2)
    write_recording_bag(tmp_path / "in_g", s.t_s + 1.0, s.accel_mps2 / G)
    assert reprocess_bag.main([str(tmp_path / "in_g"), "-o", str(tmp_path / "out"), "--no-plots"]) == 0
    err = capsys.readouterr().err
    assert "the IMU stream is in g" in err and "converted to m/s^2" in err, err
    assert "**Units**: the IMU stream is in g" in (tmp_path / "out" / "report" / "summary.md").read_text()


def test_3_a_negative_axis_is_taken_as_typed(capsys) -> None:
    """3. ``--ap-axis -x`` was refused ("expected one argument"): the tools take it, spaced or joined."""
    for args in (["--vertical-axis", "z", "--ap-axis", "-x"], ["--vertical-axis=z", "--ap-axis=-x"]):
        assert estimate_csv.main([str(SAMPLE), *args]) == 0, capsys.readouterr().err
        assert "steps" in capsys.readouterr().out


def test_7_and_9_every_json_is_strict_and_the_output_says_how_it_was_made(sample_bag: Path, tmp_path: Path) -> None:
    """7. metrics.json held bare NaN; 9. no output said which version, parameters and input made it."""
    params = tmp_path / "p.yaml"
    params.write_text("stance_detector:\n  ros__parameters:\n    sensor_site: pelvis\n")
    out = tmp_path / "out"
    args = [str(sample_bag), "-o", str(out), "--reference-topic", "force_plate", "--params-file", str(params)]
    assert reprocess_bag.main(args) == 0
    metrics = _strict((out / "metrics.json").read_text())
    assert any(v is None for v in metrics.values())  # a figure this recording cannot give: null, not NaN
    _strict((out / "session.json").read_text())
    record = _strict((out / "provenance.json").read_text())
    assert record["version"] and record["model"].startswith("msd")
    assert record["parameters_not_default"] == {"stance_detector": {"sensor_site": "pelvis"}}
    assert record["input"]["path"] == str(sample_bag.resolve()) and record["input"]["size_bytes"] > 100_000
    assert record["input"]["imu_topic"] == "imu" and record["body_mass_source"].startswith("body mass")
    summary = (out / "report" / "summary.md").read_text()
    assert "## How this was made" in summary and "`sensor_site` pelvis" in summary


def test_8_damaged_bags_and_a_concurrent_output_get_their_line(sample_bag: Path, tmp_path: Path, capsys,
                                                               monkeypatch) -> None:
    """8. A truncated MCAP points to --keep-going; an unknown reference topic lists the topics; a concurrent output."""
    import shutil

    cut = tmp_path / "cut"
    shutil.copytree(sample_bag, cut)
    (cut / "metadata.yaml").unlink()
    mcap = next(cut.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    assert reprocess_bag.main([str(cut), "-o", str(tmp_path / "o1")]) == 3
    assert "--keep-going salvages" in capsys.readouterr().err
    assert reprocess_bag.main([str(sample_bag), "-o", str(tmp_path / "o2"), "--reference-topic", "nosuch"]) == 3
    err = capsys.readouterr().err
    assert "topics: " in err and "force_plate (geometry_msgs/msg/WrenchStamped)" in err, err
    # another run creates the same output while this one writes: one line and exit 4, no traceback
    from running_load.offline import report as report_module

    finish = report_module.SessionReport.finish

    def finish_then_collide(self, *a, **k):
        out = finish(self, *a, **k)
        (tmp_path / "o3" / "other").mkdir(parents=True)
        return out

    monkeypatch.setattr(report_module.SessionReport, "finish", finish_then_collide)
    assert reprocess_bag.main([str(sample_bag), "-o", str(tmp_path / "o3"), "--no-plots"]) == 4
    assert "appeared while this run wrote it" in capsys.readouterr().err


def test_10_the_summary_says_what_is_validated_and_what_flag_16_means(sample_bag: Path, tmp_path: Path) -> None:
    """10. Loading rates to two different peaks were averaged into one; "fits failed" read as a failure."""
    out = tmp_path / "out"
    assert reprocess_bag.main([str(sample_bag), "-o", str(out), "--no-plots", "--body-mass-kg", "76.8"]) == 0
    summary = (out / "report" / "summary.md").read_text()
    assert "the impact peak and the loading rate are not" in summary
    row = next(line for line in summary.splitlines() if line.startswith("| average loading rate"))
    assert "steps measured to the active peak" in row or "steps measured to the impact peak" in row, row
    assert "fits failed" not in summary and ("flag 16 on" in summary or "every fit converged" in summary)


def test_11_a_reference_on_one_belt_scores_no_foot_labels(tmp_path: Path) -> None:
    """11. Every contact on the right belt gave ``foot_label_accuracy`` 0.48: a figure about the reference."""
    from running_load.signal.synthetic import running_stream

    s = running_stream(duration_s=10.0, seed=3)
    t = s.t_s + 1.0
    force = np.clip(s.accel_mps2[:, 2] * 70.0, 0.0, None)
    gyro = np.c_[np.zeros_like(t), np.zeros_like(t), 0.5 * np.sin(np.pi * (t - t[0]) / 0.36)]
    write_lab_bag(tmp_path / "one_belt", t, s.accel_mps2, gyro, None,
                  [ForceSeries("force_plate", t, force), ForceSeries("force_plate/left", t, 0.0 * force),
                   ForceSeries("force_plate/right", t, force)])
    out = tmp_path / "out"
    assert reprocess_bag.main([str(tmp_path / "one_belt"), "-o", str(out), "--reference-topic", "force_plate",
                               "--no-plots", "--body-mass-kg", "70"]) == 0
    metrics = _strict((out / "metrics.json").read_text())
    assert metrics["foot_label_accuracy"] is None and "right" in metrics["foot_reference_note"]
    assert metrics["foot_reference_contacts_left"] == 0 and metrics["foot_reference_contacts_right"] > 10
    assert "Foot labels: not scored" in (out / "report" / "summary.md").read_text()


def test_12_plots_say_what_they_show(tmp_path: Path, monkeypatch) -> None:
    """12. One colour per series across panels, minutes on every time axis, no trend line without a trend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from running_load.offline import report_plots

    kept = []
    monkeypatch.setattr(plt, "close", lambda fig: kept.append(fig))
    t = np.linspace(0.0, 2.0, 20)
    report_plots.two_panels(plt, tmp_path / "x.png", t, [("impact peak", t), ("active peak", t)], "peak (BW)",
                            [("impulse", t)], "impulse (BW s)")
    fig = kept[-1]
    colours = [line.get_color() for ax in fig.axes for line in ax.lines]
    assert len(set(colours)) == 3 and fig.axes[1].get_xlabel() == "session time (min)"


def _undescribed_options(help_text: str) -> list[str]:
    """The options of an argparse help that carry no text (their own line, and no indented line after it)."""
    lines = help_text.split("options:", 1)[1].splitlines()
    out = []
    for k, line in enumerate(lines):
        stripped = line.strip()
        if not stripped.startswith("-") or stripped.startswith("-h"):
            continue
        own_text = "  " in stripped  # argparse puts the text two spaces after the option
        following = lines[k + 1] if k + 1 < len(lines) else ""
        next_text = following.startswith(" " * 10) and not following.strip().startswith("-")
        if not (own_text or next_text):
            out.append(stripped)
    return out


def test_12_help_names_what_each_option_takes() -> None:
    """12. import_csv's help names its columns; every option of replay_bag and live_demo says what it does."""
    res = subprocess.run(
        [sys.executable, "-m", "running_load.cli.import_csv", "--help"], capture_output=True, text=True
    )
    assert "time_s, acc_x, acc_y, acc_z" in res.stdout
    for module in ("running_load.nodes.replay_bag", "running_load.cli.live_demo"):
        res = subprocess.run([sys.executable, "-m", module, "--help"], capture_output=True, text=True)
        assert res.returncode == 0 and _undescribed_options(res.stdout) == [], (module, res.stdout)


def test_12_import_trc_takes_the_body_mass_from_the_force(hamner: Path, tmp_path: Path, capsys) -> None:
    """12. import_trc required --body-mass-kg where reprocess_bag estimates it from the force."""
    run = hamner / "subject01"
    assert import_trc.main([str(run / "Run_4.trc"), str(run / "Run_4_grf.mot"), "-o", str(tmp_path / "b")]) == 0
    err = capsys.readouterr().err
    assert "from the force's mean" in err
    mass = float(err.split("body mass ")[1].split(" kg")[0])
    assert math.isclose(mass, 72.8, rel_tol=0.08)  # the runner's (subjects.csv), within the check's tolerance


def test_3_reprocess_bag_takes_the_mounting_options(sample_bag: Path, tmp_path: Path) -> None:
    """3. reprocess_bag took no axis at all; now the axes as the parameter file's, a negative one included."""
    out = tmp_path / "out"
    args = [str(sample_bag), "-o", str(out), "--no-plots", "--vertical-axis", "z", "--ap-axis", "-x"]
    assert reprocess_bag.main(args) == 0
    record = _strict((out / "provenance.json").read_text())
    assert record["parameters_not_default"]["stance_detector"] == {"vertical_axis": "z", "ap_axis": "-x"}


def test_every_step_has_its_interval_and_with_a_reference_its_reference(sample_bag: Path, tmp_path: Path) -> None:
    """steps.csv: each step's 95 % intervals, and the matched reference contact's figures, step by step."""
    import csv

    out = tmp_path / "out"
    args = [str(sample_bag), "-o", str(out), "--no-plots", "--reference-topic", "force_plate", "--sensor-site",
            "pelvis"]
    assert reprocess_bag.main(args) == 0
    rows = list(csv.DictReader(open(out / "steps.csv", newline="")))
    assert len(rows) == 15
    inside = {"contact_time_s": 0, "active_peak_bw": 0, "impulse_bws": 0}
    for r in rows:
        assert abs(float(r["ref_touchdown_s"]) - float(r["touchdown_s"])) < 0.02
        assert float(r["ref_toeoff_s"]) - float(r["ref_touchdown_s"]) == pytest.approx(
            float(r["ref_contact_time_s"]), abs=2e-6)
        for feature in inside:
            lo, est, hi = (float(r[k]) for k in (f"{feature}_ci95_lo", feature, f"{feature}_ci95_hi"))
            assert lo < est < hi
            inside[feature] += lo <= float(r[f"ref_{feature}"]) <= hi
        assert 0.0 < float(r["confidence"]) < 1.0
    assert all(n >= 13 for n in inside.values()), inside  # 95 % intervals: 14 of 15 expected
    # without a reference the columns are not there; the summary gives the intervals' widths
    out2 = tmp_path / "out2"
    assert reprocess_bag.main([str(sample_bag), "-o", str(out2), "--no-plots"]) == 0
    header = (out2 / "steps.csv").read_text().splitlines()[0].split(",")
    assert "ref_touchdown_s" not in header and "active_peak_bw_ci95_lo" in header
    assert "Each step carries its 95 % interval" in (out2 / "report" / "summary.md").read_text()


def test_a_reader_that_goes_away_ends_the_tool_without_a_traceback() -> None:
    """``estimate_csv ... | head -1`` gave a BrokenPipeError traceback."""
    proc = subprocess.Popen([sys.executable, "-m", "running_load.cli.estimate_csv", str(SAMPLE)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, bufsize=0)
    assert proc.stdout is not None and proc.stderr is not None
    assert proc.stdout.readline().startswith(str(SAMPLE).encode())
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) != 0 and "Traceback" not in err and "Exception ignored" not in err, err
