"""A user's mistakes get one line and a non-zero exit, never a silent wrong result.

Unit mismatches at import, a misspelt ``ros__parameters``, a run whose every sample was refused,
a ``.bag``-named rosbag2 folder, unknown CSV columns, ``--reference-topic`` without a body mass,
one body-mass limit with one message, and the text reports free of dicts, None and nan.
"""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import numpy as np
import pytest

from running_load.cli import estimate_csv, import_csv, reprocess_bag
from running_load.pipeline.config import BODY_MASS_RANGE_KG, read_params_file
from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.errors import SettingsError
from running_load.io.bags import write_recording_bag
from running_load.io.csv_recording import read_csv_recording
from running_load.offline import report_plots

REPO = Path(__file__).resolve().parents[2]
SAMPLE = REPO / "data" / "sample" / "alcantara2022_trial03_3.33mps_0deg.csv"
MASS = 76.8


def _csv_in_g(path: Path, extra_column: bool = False) -> Path:
    rows = list(csv.reader(SAMPLE.open()))
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(rows[0] + (["temperature_c"] if extra_column else []))
        for r in rows[1:]:
            w.writerow([r[0], *(f"{float(v) / G:.6f}" for v in r[1:4]), r[4], *(["21.5"] if extra_column else [])])
    return path


def test_import_refuses_g_data_claimed_as_mps2(tmp_path: Path, capsys) -> None:
    rc = import_csv.main([str(_csv_in_g(tmp_path / "g.csv")), "-o", str(tmp_path / "bag")])
    err = capsys.readouterr().err
    assert rc == 3 and "in g" in err and "--accel-units g" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "bag").exists()
    # the same file, declared in g, is imported (and its values converted)
    assert import_csv.main([str(tmp_path / "g.csv"), "-o", str(tmp_path / "bag"), "--accel-units", "g"]) == 0


def test_import_refuses_mps2_data_claimed_as_g(tmp_path: Path, capsys) -> None:
    rc = import_csv.main([str(SAMPLE), "-o", str(tmp_path / "bag"), "--accel-units", "g"])
    err = capsys.readouterr().err
    assert rc == 3 and "m/s^2" in err and "--accel-units mps2" in err and not (tmp_path / "bag").exists()


def test_import_names_unknown_columns(tmp_path: Path, capsys) -> None:
    src = _csv_in_g(tmp_path / "extra.csv", extra_column=True)
    assert read_csv_recording(src).extra_columns == ("temperature_c",)
    assert import_csv.main([str(src), "-o", str(tmp_path / "bag"), "--accel-units", "g"]) == 0
    err = capsys.readouterr().err
    assert "warning:" in err and "temperature_c" in err
    assert read_csv_recording(SAMPLE).extra_columns == ()


def test_a_bag_named_dot_bag_is_opened(tmp_path: Path, capsys) -> None:
    assert import_csv.main([str(SAMPLE), "-o", str(tmp_path / "run.bag")]) == 0
    assert reprocess_bag.main([str(tmp_path / "run.bag"), "-o", str(tmp_path / "out"), "--no-plots"]) == 0
    assert "15 steps" in capsys.readouterr().out


def test_params_file_without_ros__parameters_is_refused(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "p.yaml"
    bad.write_text("load_estimator:\n  ros_parameters:\n    body_mass_kg: 70.0\n")
    with pytest.raises(SettingsError, match="ros__parameters"):
        read_params_file(bad)
    assert import_csv.main([str(SAMPLE), "-o", str(tmp_path / "bag")]) == 0
    rc = reprocess_bag.main([str(tmp_path / "bag"), "-o", str(tmp_path / "out"), "--params-file", str(bad)])
    err = capsys.readouterr().err
    assert rc == 2 and "ros_parameters" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_a_run_whose_every_sample_is_refused_exits_non_zero(tmp_path: Path, capsys) -> None:
    rec = read_csv_recording(SAMPLE)
    write_recording_bag(tmp_path / "g_bag", rec.t_s + 1.0, rec.accel_mps2 / G)  # a sensor in g
    params = tmp_path / "mps2.yaml"
    params.write_text("stance_detector:\n  ros__parameters:\n    accel_units: mps2\n")
    rc = reprocess_bag.main(
        [str(tmp_path / "g_bag"), "-o", str(tmp_path / "out"), "--params-file", str(params), "--no-plots"]
    )
    err = capsys.readouterr().err
    assert rc == 3 and "dropped_units_refused" in err and "in g while accel_units is mps2" in err
    assert len(err.strip().splitlines()) == 1
    # estimate_csv says the same of a CSV
    rows = np.column_stack([rec.t_s, rec.accel_mps2 / G])
    g_csv = tmp_path / "g.csv"
    np.savetxt(g_csv, rows, delimiter=",", header="time_s,acc_x,acc_y,acc_z", comments="")
    assert estimate_csv.main([str(g_csv), "--accel-units", "mps2"]) == 3
    assert "dropped_units_refused" in capsys.readouterr().err


def test_every_fit_failing_exits_non_zero(tmp_path: Path, capsys) -> None:
    rec = read_csv_recording(SAMPLE)
    write_recording_bag(tmp_path / "bag", rec.t_s + 1.0, rec.accel_mps2)
    params = tmp_path / "p.yaml"
    # a sensor range at 1 g: every stance clipped, every fit refused (SaturatedSignalError)
    params.write_text("stance_detector:\n  ros__parameters:\n    accel_range_g: 1.0\n")
    rc = reprocess_bag.main(
        [str(tmp_path / "bag"), "-o", str(tmp_path / "out"), "--params-file", str(params), "--no-plots"]
    )
    err = capsys.readouterr().err
    assert rc == 3 and "failed to give an estimate" in err, err


def test_reference_without_body_mass_estimates_it(tmp_path: Path, capsys) -> None:
    assert import_csv.main([str(SAMPLE), "-o", str(tmp_path / "bag")]) == 0
    capsys.readouterr()
    rc = reprocess_bag.main(
        [str(tmp_path / "bag"), "-o", str(tmp_path / "out"), "--reference-topic", "force_plate", "--no-plots"]
    )
    out = capsys.readouterr().out
    assert rc == 0 and "estimated from force_plate" in out and "M g" in out
    mass = float(out.split("body mass ")[1].split(" kg")[0])
    assert mass == pytest.approx(MASS, rel=0.02)  # the runner weighed 76.8 kg
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert metrics["stance_f1"] > 0.9
    assert "estimated from force_plate" in (tmp_path / "out" / "report" / "summary.md").read_text()


@pytest.mark.parametrize("value", ["-70", "5", "301", "nan"])
def test_one_body_mass_limit_one_message(tmp_path: Path, capsys, value: str) -> None:
    from running_load.cli import calibrate_athlete

    lo, hi = BODY_MASS_RANGE_KG
    runs = [
        estimate_csv.main([str(SAMPLE), "--body-mass-kg", value]),
        import_csv.main([str(SAMPLE), "-o", str(tmp_path / "b"), "--body-mass-kg", value]),
        reprocess_bag.main([str(tmp_path / "none"), "-o", str(tmp_path / "o"), "--body-mass-kg", value]),
        calibrate_athlete.main(
            [str(tmp_path / "none"), "-o", str(tmp_path / "a.yaml"), "--reference-topic", "f", "--body-mass-kg", value]
        ),
    ]
    from running_load.cli import live_demo

    runs.append(live_demo.main([str(SAMPLE), "--body-mass-kg", value]))
    from running_load.cli import import_trc

    runs.append(
        import_trc.main(
            [str(tmp_path / "m.trc"), str(tmp_path / "f.mot"), "-o", str(tmp_path / "t"), "--body-mass-kg", value]
        )
    )
    errors = capsys.readouterr().err.strip().splitlines()
    assert runs == [2, 2, 2, 2, 2, 2] and len(errors) == 6
    assert len({e for e in errors}) == 1, errors  # word for word the same line
    assert errors[0].startswith("error: --body-mass-kg: body_mass_kg")
    assert value == "nan" or f"[{lo}, {hi}]" in errors[0]
    assert "None" not in errors[0]


def test_text_reports_hold_no_dict_none_or_nan_and_compare_every_feature(tmp_path: Path, capsys) -> None:
    assert import_csv.main([str(SAMPLE), "-o", str(tmp_path / "bag")]) == 0
    rc = reprocess_bag.main([
        str(tmp_path / "bag"),
        "-o",
        str(tmp_path / "out"),
        "--reference-topic",
        "force_plate",
        "--body-mass-kg",
        "76.8",
    ])
    assert rc == 0
    summary = (tmp_path / "out" / "report" / "summary.md").read_text()
    for bad in ("{", "}", "None", "NaN"):
        assert bad not in summary, bad
    assert not re.search(r"\bnan\b", summary)
    against = summary.split("## Against the reference force")[1].splitlines()
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    for feature in ("impact peak", "active peak", "stance impulse", "contact time", "average loading rate"):
        row = next(line for line in against if line.startswith(f"| {feature} ("))
        assert row.count("|") == 6 and "n/a" not in row, row
        if feature == "impact peak" and metrics["impact_peak_n_pairs"] == 0:
            # the default draws no transient on this trial: the row says so instead of comparing
            assert f"a transient in {metrics['n_transient_reference']} stances" in row and "not comparable" in row
    assert "Impact transient: the reference has one in" in summary
    assert "mean" in summary and ("flag 16 on" in summary or "every fit converged" in summary)
    capsys.readouterr()
    assert estimate_csv.main([str(SAMPLE), "--body-mass-kg", "76.8"]) == 0
    printed = capsys.readouterr().out
    assert "{" not in printed and "None" not in printed and "nan" not in printed


def test_report_figures_have_their_colour_bar_titles_and_panels(tmp_path: Path, monkeypatch) -> None:
    """grf_steps.png has a colour bar.

    Overlay.png a title and more than 6 stances, the Bland-Altman panels names and labelled lines.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.figure

    saved: dict[str, matplotlib.figure.Figure] = {}
    original = matplotlib.figure.Figure.savefig

    def keep(fig, path, *args, **kwargs):
        saved[Path(path).name] = fig
        return original(fig, path, *args, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", keep)
    monkeypatch.setattr(report_plots, "PLOTS_ASIDE", False)  # every figure drawn here, where the test sees it
    assert import_csv.main([str(SAMPLE), "-o", str(tmp_path / "bag")]) == 0
    assert (
        reprocess_bag.main([
            str(tmp_path / "bag"),
            "-o",
            str(tmp_path / "out"),
            "--reference-topic",
            "force_plate",
            "--body-mass-kg",
            "76.8",
        ])
        == 0
    )
    grf = saved["grf_steps.png"]
    assert any(ax.get_ylabel().startswith("step number") for ax in grf.axes)  # the colour bar's axis
    overlay = saved["overlay.png"]
    shown = [ax for ax in overlay.axes if ax.get_visible() and ax.lines]
    assert len(shown) > 6 and overlay._suptitle is not None and "matched stances" in overlay._suptitle.get_text()
    ba = saved["bland_altman.png"]
    titles = {ax.get_title() for ax in ba.axes}
    # the impact peak has a panel only where at least two stances have a transient in both curves
    pairs = json.loads((tmp_path / "out" / "metrics.json").read_text())["impact_peak_n_pairs"]
    assert {"active peak", "stance impulse", "contact time", "average loading rate"} <= titles
    assert ("impact peak" in titles) == (pairs >= 2)
    for ax in ba.axes:
        labels = [t.get_text() for t in ax.get_legend().get_texts()]
        assert any(t.startswith("bias") for t in labels) and any("limits" in t for t in labels)


def test_the_csv_tools_refuse_a_missing_or_foreign_csv_in_one_line(tmp_path: Path, capsys) -> None:
    """Both tools that read a CSV: one line naming the file and exit code 3, no traceback, no node started."""
    from running_load.cli import live_demo

    foreign = tmp_path / "foreign.csv"
    foreign.write_text("a,b\n1,2\n")
    for path, said in ((tmp_path / "absent.csv", "cannot open"), (foreign, "missing column(s)")):
        runs = [estimate_csv.main([str(path)]), live_demo.main([str(path), "--body-mass-kg", "70"])]
        errors = capsys.readouterr().err.strip().splitlines()
        assert runs == [3, 3], (path, runs)
        assert len(errors) == 2 and all(
            e.startswith("error: ") and said in e and str(path) in e for e in errors
        ), errors
    assert live_demo.main([str(SAMPLE), "--body-mass-kg", "70", "--rate", "0"]) == 2
    assert capsys.readouterr().err.strip() == "error: --rate must be within (0, 1000), got 0.0"


def test_a_recording_shorter_than_the_warm_up_is_an_error_not_zero_steps(tmp_path: Path, capsys) -> None:
    """Half a second of running: no stance can be looked for before the warm-up ends; both tools say so and exit 3."""
    half = tmp_path / "half.csv"
    half.write_text("".join(SAMPLE.open().readlines()[:251]))  # the header and 0.5 s at 500 Hz
    assert estimate_csv.main([str(half)]) == 3
    out, err = capsys.readouterr()
    assert (
        "None" not in out
        and "nan" not in out
        and "not known: the stream ended within the detector's warm-up (1 s)" in out
    )
    assert (
        err.strip()
        == f"error: {half}: no step: the stream ended within the detector's warm-up (1 s of samples to learn the units,"
        " rate and gravity; 250 samples came)"
    )
    assert import_csv.main([str(half), "-o", str(tmp_path / "bag")]) == 0
    assert reprocess_bag.main([str(tmp_path / "bag"), "-o", str(tmp_path / "out"), "--no-plots"]) == 3
    assert "ended within the detector's warm-up" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()  # nothing was looked for: nothing is written
    # a whole recording of standing still (the warm-up done, nothing refused): no step, exit 3 with what to check
    from running_load.signal.synthetic import standing_stream

    s = standing_stream(duration_s=3.0)
    still = tmp_path / "still.csv"
    still.write_text(
        "time_s,acc_x,acc_y,acc_z\n"
        + "".join(f"{t:.4f},{a[0]:.5f},{a[1]:.5f},{a[2]:.5f}\n" for t, a in zip(s.t_s, s.accel_mps2))
    )
    assert estimate_csv.main([str(still)]) == 3
