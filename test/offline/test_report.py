"""The streamed report: the same metrics as a batch computation, and memory bounded by time."""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from running_load.cli import import_csv
from running_load.pipeline.config import detector_settings, load_model
from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.features.loading import compute_features
from running_load.io.bags import write_recording_bag
from running_load.evaluation.matching import match_contacts
from running_load.evaluation.metrics import stance_agreement
from running_load.offline.reprocess import ReprocessOptions, reprocess
from running_load.evaluation.reference import reference_contacts
from running_load.evaluation.streaming import ContactStream, ReferenceScorer
from running_load.signal.synthetic import running_stream

MASS = 76.8
SAMPLE = Path(__file__).resolve().parents[2] / "data" / "sample" / "alcantara2022_trial03_3.33mps_0deg.csv"


@pytest.fixture(scope="module")
def sample_bag(tmp_path_factory) -> Path:
    bag = tmp_path_factory.mktemp("bags") / "trial03"
    assert import_csv.main([str(SAMPLE), "-o", str(bag)]) == 0
    return bag


def _oracle(steps, t_ref: np.ndarray, f_ref: np.ndarray, mass: float) -> dict[str, float]:
    """The metrics over whole arrays, written plainly (the batch definition)."""
    refs = reference_contacts(t_ref, f_ref, threshold_n=20.0)
    ok = [s for s in steps if s.estimate is not None]
    match = match_contacts([s.stance.touchdown_s for s in ok], refs)
    tp = len(match.pairs)
    prec, rec = tp / max(tp + match.false_positives, 1), tp / max(tp + match.false_negatives, 1)
    rmse, td, active_e, active_r = [], [], [], []
    for i, j in match.pairs:
        s, r = ok[i], refs[j]
        sl = slice(r.start_index, r.stop_index)
        est = s.estimate.evaluate(t_ref[sl])
        rmse.append(stance_agreement(est, f_ref[sl] / mass).rmse_bw)
        td.append(abs(s.stance.touchdown_s - r.touchdown_s) * 1e3)
        t_rel = t_ref[sl] - r.touchdown_s
        active_e.append(compute_features(t_rel, est, r.contact_time_s).active_peak_bw)
        active_r.append(compute_features(t_rel, f_ref[sl] / mass, r.contact_time_s).active_peak_bw)
    lo, hi = ok[0].stance.t_s[0], ok[-1].stance.t_s[-1]
    inside = (t_ref >= lo) & (t_ref <= hi)
    tt, whole = t_ref[inside], np.zeros(int(inside.sum()))
    for s in ok:
        m = (tt >= s.stance.touchdown_s) & (tt <= s.stance.toeoff_s)
        whole[m] = s.estimate.evaluate(tt[m])
    return {
        "n_reference_stances": len(refs),
        "stance_f1": 2 * prec * rec / max(prec + rec, 1e-12),
        "grf_rmse_bw_median": float(np.median(rmse)),
        "grf_rmse_bw_mean": float(np.mean(rmse)),
        "touchdown_error_ms_median": float(np.median(td)),
        "whole_trial_rmse_bw": float(np.sqrt(np.mean((whole - f_ref[inside] / mass) ** 2)) / G),
        "active_peak_mape": float(np.mean(np.abs(np.subtract(active_e, active_r)) / np.abs(active_r)) * 100),
    }


@pytest.mark.parametrize("order", ["reference_first", "steps_first", "interleaved"])
def test_streamed_metrics_equal_the_batch_definition(sample_bag: Path, order: str) -> None:
    res = reprocess(
        sample_bag,
        None,
        detector_settings({"vertical_axis": "z", "ap_axis": "x"}),
        load_model({}),
        MASS,
        ReprocessOptions(reference_topic="force_plate"),
    )
    assert res.reference_t_s is not None and len(res.steps) >= 12
    t_ref, f_ref = res.reference_t_s, res.reference_force_n
    scorer = ReferenceScorer(MASS)
    scorer.horizon_s = 0.6  # settle often: the sample is short
    if order == "reference_first":
        for t, f in zip(t_ref, f_ref):
            scorer.add_reference(float(t), float(f))
        for s in res.steps:
            scorer.add_step(s)
            scorer.progress(s.stance.t_s[-1])
    elif order == "steps_first":
        for s in res.steps:
            scorer.add_step(s)
            scorer.progress(s.stance.t_s[-1])
        for t, f in zip(t_ref, f_ref):
            scorer.add_reference(float(t), float(f))
    else:
        # as a bag yields them: reference samples up to each step's declaration, then the step
        k = 0
        for s in res.steps:
            while k < len(t_ref) and t_ref[k] <= s.stance.t_s[-1]:
                scorer.add_reference(float(t_ref[k]), float(f_ref[k]))
                k += 1
                if k % 97 == 0:
                    scorer._settle()  # force settling at many cuts  # noqa: SLF001
            scorer.add_step(s)
            scorer.progress(s.stance.t_s[-1])
        for j in range(k, len(t_ref)):
            scorer.add_reference(float(t_ref[j]), float(f_ref[j]))
    got = scorer.finish()
    want = _oracle(res.steps, t_ref, f_ref, MASS)
    assert want["n_reference_stances"] >= 12
    for key, value in want.items():
        assert got[key] == pytest.approx(value, rel=1e-12, abs=1e-12), key


def test_contact_stream_finds_the_batch_contacts_for_any_chunking() -> None:
    rng = np.random.default_rng(4)
    t = np.arange(20000) / 1000.0
    f = np.zeros_like(t)
    for td in np.arange(0.3, 19.5, 0.37):
        sel = (t >= td) & (t < td + rng.uniform(0.05, 0.3))
        f[sel] = 1500 * np.sin(np.pi * (t[sel] - td) / 0.3) + 30
    f += rng.normal(0, 8, len(t))  # noise around the 20 N threshold: runs to merge, runs too short
    f[:40] = 100.0  # a contact touching the first sample: left out, as the batch function does
    want = [(c.touchdown_s, c.toeoff_s) for c in reference_contacts(t, f)]
    assert len(want) >= 30
    for seed in range(5):
        cs = ContactStream()
        got = []
        k = 0
        chunk_rng = np.random.default_rng(seed)
        while k < len(t):
            n = int(chunk_rng.integers(1, 3000))
            got += [(c.contact.touchdown_s, c.contact.toeoff_s) for c in cs.push(t[k : k + n], f[k : k + n])]
            k += n
        got += [(c.contact.touchdown_s, c.contact.toeoff_s) for c in cs.push(np.empty(0), np.empty(0), final=True)]
        assert got == want


def _peak_rss_kb(bag: Path, out: Path) -> int:
    # the synthetic trunk signal is the force itself: no trunk lag, so no population offsets
    params = out.parent / "zero_lag.yaml"
    params.write_text(
        "stance_detector:\n  ros__parameters:\n    td_offset_s: 0.0\n    edge_toeoff_lag_s: 0.0\n   "
        " edge_toeoff_lag_step_gain: 0.0\n"
    )
    # VmHWM: the peak RSS of this process's own memory since its exec. ru_maxrss is not: Linux carries
    # the parent's peak across fork and exec, so a pytest process grown past the child's size by
    # earlier tests (matplotlib, in-process runs) was measured instead of the child
    code = (
        f"import sys\nfrom running_load.cli.reprocess_bag import main\nrc = main([{str(bag)!r}, '-o', {str(out)!r},"
        " '--reference-topic', 'force_plate', '--body-mass-kg', '70', '--no-plots', '--params-file',"
        f" {str(params)!r}])\nprint(next(int(line.split()[1]) for line in open('/proc/self/status') if"
        " line.startswith('VmHWM:')))\nsys.exit(rc)\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600, env=dict(os.environ))
    assert p.returncode == 0, p.stderr[-2000:]
    return int(p.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_memory_does_not_grow_with_the_bag(tmp_path: Path) -> None:
    rss = {}
    for minutes in (1, 6):
        s = running_stream(duration_s=60.0 * minutes, start_s=1_700_000_000.0, seed=21)
        force = s.grf_per_kg * 70.0
        bag = tmp_path / f"run{minutes}"
        write_recording_bag(bag, s.t_s, s.accel_mps2, force_n=force)
        out = tmp_path / f"out{minutes}"
        rss[minutes] = _peak_rss_kb(bag, out)
        metrics = json.loads((out / "metrics.json").read_text())
        assert metrics["n_reference_stances"] > 100 * minutes and metrics["stance_f1"] > 0.9
        assert math.isfinite(metrics["whole_trial_rmse_bw"])
    growth_mb = (rss[6] - rss[1]) / 1024
    print(f"peak RSS: 1 min {rss[1] / 1024:.1f} MB, 6 min {rss[6] / 1024:.1f} MB, growth {growth_mb:.1f} MB")
    # held in memory before: every step's samples and curves and the whole force (~25 MB more for 6 min)
    assert growth_mb < 5.0


def test_a_reference_that_stops_does_not_hold_every_later_step(sample_bag: Path) -> None:
    res = reprocess(
        sample_bag,
        None,
        detector_settings({"vertical_axis": "z", "ap_axis": "x"}),
        load_model({}),
        MASS,
        ReprocessOptions(reference_topic="force_plate"),
    )
    scorer = ReferenceScorer(MASS, lag_limit_s=1.0)
    t_ref, f_ref = res.reference_t_s, res.reference_force_n
    stop = t_ref[0] + 2.0  # the force plate stops after two seconds
    for t, f in zip(t_ref, f_ref):
        if t < stop:
            scorer.add_reference(float(t), float(f))
    held = []
    for s in res.steps:
        scorer.add_step(s)
        scorer.progress(s.stance.t_s[-1])
        scorer._settle()  # noqa: SLF001
        held.append(len(scorer._steps))  # noqa: SLF001
    assert max(held) <= 8 and len(res.steps) >= 12  # bounded by the lag limit, not by the recording
    m = scorer.finish()
    assert 2 <= m["n_reference_stances"] <= 6 and m["stance_f1"] > 0.5


def test_cli_streamed_report_equals_the_report_of_a_kept_result(sample_bag: Path, tmp_path: Path) -> None:
    from running_load.cli import reprocess_bag
    from running_load.io import strict_json
    from running_load.offline.report import write_report

    out = tmp_path / "cli"
    assert (
        reprocess_bag.main([
            str(sample_bag),
            "-o",
            str(out),
            "--reference-topic",
            "force_plate",
            "--body-mass-kg",
            str(MASS),
            "--no-plots",
        ])
        == 0
    )
    res = reprocess(
        sample_bag, None, detector_settings({}), load_model({}), MASS, ReprocessOptions(reference_topic="force_plate")
    )
    kept = write_report(res, tmp_path / "kept", MASS, "msd", sample_bag.name, plots=False)
    streamed = json.loads((out / "metrics.json").read_text())
    assert kept is not None and kept["n_detected_stances"] >= 12
    assert json.dumps(streamed, sort_keys=True) == json.dumps(json.loads(strict_json.dumps(kept)), sort_keys=True)

    def rows(path: Path) -> list[dict[str, str]]:  # every column but the fit's wall time
        with open(path, newline="") as fh:
            return [{k: v for k, v in r.items() if k != "fit_time_s"} for r in csv.DictReader(fh)]

    assert rows(out / "steps.csv") == rows(tmp_path / "kept" / "steps.csv")


def test_evenly_spread_keeps_a_bounded_even_subset() -> None:
    from running_load.evaluation.streaming import EvenlySpread

    kept = EvenlySpread[int](12)
    built = []
    for i in range(10_000):
        kept.offer(lambda i=i: built.append(i) or i)
    items = kept.items
    assert 6 < len(items) <= 12 and items[0] == 0 and items[-1] > 5000
    steps = set(np.diff(items).tolist())
    assert len(steps) == 1  # evenly spread
    assert len(built) < 100  # built only when kept: 70 of 10 000 here
