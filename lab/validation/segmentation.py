"""Validate stance detection against the treadmill force of the shared recordings.

Writes the ``segmentation`` section of ``lab/results/validation.md``. Reference contacts: force > 20 N.
A detection matches a reference when their touch-downs are within 20 ms (one-to-one, nearest first).

Usage::

    python -m lab.validation.segmentation --data ../shared/data/alcantara2022_sacral_accel_grf
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lab.datasets.alcantara import Trial, load_trials
from running_load.constants import CONTACT_THRESHOLD_N, MATCH_TOLERANCE_S, MERGED_REFERENCE_CONTACT_S
from running_load.evaluation import match_reference
from running_load.evaluation.matching import EventTally
from running_load.segmentation import DetectorSettings, StanceDetector
from lab.validation.baseline import baseline_events
from running_load.signal.synthetic import rotation_matrix
from lab.validation.report import replace_section, row_figures, timings_path


@dataclass
class EventScore(EventTally):
    """Matched events of one method over the data set, and the detection latency."""

    latency: list[float] = field(default_factory=list)

    def add_trial(self, trial: Trial, events: list[tuple[float, float, float]]) -> None:
        """Score ``(touchdown, toeoff, declared_at)`` detections of one trial."""
        matched = match_reference(
            [e[0] for e in events],
            trial.t_s,
            trial.force_n,
            trial.body_mass_kg,
            merged_longer_than_s=MERGED_REFERENCE_CONTACT_S,
        )
        # a merged double contact (no flight between two steps on the one plate) cannot time events
        self.add_pairs(
            matched.match,
            [(td, to) for td, to, _ in events],
            matched.contacts,
            timed=lambda c: c.contact_time_s <= MERGED_REFERENCE_CONTACT_S,
        )
        for i, j in matched.match.pairs:
            if np.isfinite(events[i][2]):
                self.latency.append(events[i][2] - matched.contacts[j].toeoff_s)

    def row(self) -> dict[str, float]:
        p, r = self.precision, self.recall
        td = np.asarray(self.td_err) * 1e3
        to = np.asarray(self.to_err) * 1e3
        lat = np.asarray(self.latency) * 1e3
        return {
            "label": self.label,
            "tp": self.tp,
            "fp": self.fp,
            "fn": self.fn,
            "precision": p,
            "recall": r,
            "f1": self.f1,
            "td_medabs": float(np.median(np.abs(td))),
            "td_bias": float(np.mean(td)),
            "td_loa": 1.96 * float(np.std(td, ddof=1)),
            "to_medabs": float(np.median(np.abs(to))),
            "to_bias": float(np.mean(to)),
            "to_loa": 1.96 * float(np.std(to, ddof=1)),
            "ct_mape": float(np.mean(self.ct_ape)),
            "latency_median": float(np.median(lat)) if lat.size else float("nan"),
            "latency_max": float(np.max(lat)) if lat.size else float("nan"),
        }


def detect(trial: Trial, settings: DetectorSettings) -> list[tuple[float, float, float]]:
    """Stream one trial through the detector, sample by sample (biaxial: y = 0)."""
    acc = np.c_[trial.ap_mps2, np.zeros_like(trial.ap_mps2), trial.vertical_mps2]
    det = StanceDetector(settings)
    out = det.push_many(trial.t_s, acc) + det.flush()
    return [(d.stance.touchdown_s, d.stance.toeoff_s, d.declared_at_s) for d in out]


def raw_sample_check(path: Path) -> list[str]:
    """Cadence, contact times and rotation invariance on the raw 512 Hz recording (no force)."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    t = np.array([float(r["System_Timestamp_Plot_Zeroed"]) for r in rows]) / 1e3
    acc = np.array([[float(r["Accel_LN_X"]), float(r["Accel_LN_Y"]), float(r["Accel_LN_Z"])] for r in rows])
    lines = []
    ref = None
    for name, rot in [
        ("as recorded", np.eye(3)),
        ("rotated 30 deg about y", rotation_matrix("y", 30.0)),
        ("flipped (180 deg about x, then z)", rotation_matrix("z", 180.0) @ rotation_matrix("x", 180.0)),
    ]:
        det = StanceDetector()
        out = det.push_many(t, acc @ rot.T) + det.flush()
        td = np.array([d.stance.touchdown_s for d in out])
        ct = np.array([d.stance.contact_time_s for d in out]) * 1e3
        cadence = 60.0 / float(np.median(np.diff(td))) if len(td) > 1 else float("nan")
        if ref is None:
            ref = td
            diff = "reference"
        else:
            same = len(td) == len(ref)
            diff = f"max touch-down difference {np.max(np.abs(td - ref)) * 1e3:.2f} ms" if same else "different count"
        lines.append(
            f"| {name} | {len(out)} | {cadence:.0f} | {np.median(ct):.0f} [{ct.min():.0f}-{ct.max():.0f}] "
            f"| {det.status.tilt_deg:.1f} | {diff} |"
        )
    return lines


def render(rows: list[dict[str, float]], raw_lines: list[str], n_trials: int, elapsed: float) -> str:
    out = [
        "## Stance detection against the treadmill force",
        "",
        (
            f"Generated by `python -m lab.validation.segmentation`. {n_trials} trials streamed sample by sample through"
            " the detector from their first sample (no warm-up data from elsewhere). Reference: force >"
            f" {CONTACT_THRESHOLD_N:.0f} N; a detection matches when touch-downs are within"
            f" ±{MATCH_TOLERANCE_S * 1e3:.0f} ms; a reference contact longer than"
            f" {MERGED_REFERENCE_CONTACT_S:.2f} s is"
            " two steps with no flight between on the one plate: a detection inside it counts as its second contact,"
            " and it times no event. Errors: detected minus reference, in ms; 95 % LoA half-width = 1.96 SD. Latency:"
            " sensor time from the reference toe-off to the sample that completed the stance."
        ),
        "",
        (
            "| method | TP | FP | FN | precision | recall | F1 | TD median abs | TD bias ± LoA | TO median abs "
            "| TO bias ± LoA | contact-time MAPE % | latency median / max |"
        ),
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        out.append(
            f"| {r['label']} | {r['tp']} | {r['fp']} | {r['fn']} | {r['precision']:.3f} | {r['recall']:.3f} "
            f"| {r['f1']:.3f} | {r['td_medabs']:.1f} | {r['td_bias']:+.1f} ± {r['td_loa']:.1f} "
            f"| {r['to_medabs']:.1f} | {r['to_bias']:+.1f} ± {r['to_loa']:.1f} | {r['ct_mape']:.1f} "
            f"| {r['latency_median']:.0f} / {r['latency_max']:.0f} |"
        )
    out += [
        "",
        (
            "Raw lower-back recording (`Sample_test_data.csv`, 512 Hz, m/s^2, unfiltered and unclipped, no "
            "force; the runner stands for about 1 s first):"
        ),
        "",
        "| signal | stances | cadence (steps/min) | contact ms median [range] | tilt found (deg) | vs as recorded |",
        "|---|---|---|---|---|---|",
        *raw_lines,
    ]
    return "\n".join(out) + "\n"


#: the figures of a method's row that go to the results file
FIGURE_KEYS = (
    "tp",
    "fp",
    "fn",
    "precision",
    "recall",
    "f1",
    "td_medabs",
    "td_bias",
    "td_loa",
    "to_medabs",
    "to_bias",
    "to_loa",
    "ct_mape",
    "latency_median",
    "latency_max",
)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("../shared/data/alcantara2022_sacral_accel_grf"))
    parser.add_argument("--out", type=Path, default=Path("lab/results/validation.md"))
    args = parser.parse_args(argv)
    start = time.perf_counter()
    trials = load_trials(args.data)
    methods = [
        ("**streaming detector (default: any mounting)**", DetectorSettings()),
        ("streaming detector, ap_axis=x (mounting known)", DetectorSettings(ap_axis="x")),
        (
            "streaming detector, vertical_axis=z, ap_axis=x (mounting known)",
            DetectorSettings(vertical_axis="z", ap_axis="x"),
        ),
        ("streaming detector, vertical_levels", DetectorSettings(event_method="vertical_levels")),
    ]
    rows = []
    for label, settings in methods:
        score = EventScore(label)
        for tr in trials:
            score.add_trial(tr, detect(tr, settings))
        rows.append(score.row())
    base = EventScore("baseline: offline AP extrema on sensor axes (Auvinet/Lee-style)")
    for tr in trials:
        base.add_trial(tr, [(a, b, float("nan")) for a, b in baseline_events(tr.t_s, tr.vertical_mps2, tr.ap_mps2)])
    rows.append(base.row())
    for r in rows:
        print(
            f"{r['label'][:60]:60s} F1={r['f1']:.3f} TD={r['td_medabs']:.1f} TO={r['to_medabs']:.1f} "
            f"CT={r['ct_mape']:.1f}% lat={r['latency_median']:.0f}/{r['latency_max']:.0f} ms"
        )
    raw = raw_sample_check(args.data / "Sample_test_data.csv")
    print("\n".join(raw))
    elapsed = time.perf_counter() - start
    replace_section(args.out, "segmentation", render(rows, raw, len(trials), elapsed), row_figures(rows, FIGURE_KEYS))
    replace_section(timings_path(args.out), "segmentation", f"segmentation: {elapsed:.0f} s")
    print(f"wrote the segmentation section of {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
