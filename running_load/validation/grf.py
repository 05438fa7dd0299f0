"""Validate the load models against the treadmill force of the shared recordings.

Stances come from the measured force (20 N threshold), so this validates the models alone, not
the stance detector. Writes the ``grf`` section of ``docs/validation.md``.

Usage::

    python -m running_load.validation.grf --data ../shared/data/alcantara2022_sacral_accel_grf \
        --out docs/validation.md
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from running_load.errors import FitError, StanceInputError
from running_load.features import compute_features
from running_load.io.alcantara import Trial, load_trials
from running_load.metrics import bland_altman, mape, stance_agreement
from running_load.model import ConstraintWeights, ParameterPrior, make_model
from running_load.model.estimators import LoadModel
from running_load.matching import match_contacts
from running_load.reference import ReferenceContact, reference_contacts
from running_load.segmentation import DetectorSettings, StanceDetector
from running_load.stance import Stance
from running_load.validation.report import replace_section, timings_path

#: samples kept on each side of a contact, so the zero-phase filter settles before touch-down
WINDOW_PAD_S = 0.04


@dataclass
class ReferenceStance:
    """A stance built from the force, with the measured force to compare against."""

    trial: int
    contact: ReferenceContact
    stance: Stance
    t_ref_s: np.ndarray
    force_ref_per_kg: np.ndarray


def reference_stances(trial: Trial, step_time: str = "next") -> list[ReferenceStance]:
    """Stances of one trial from its force (20 N), with the step time for the impulse balance.

    Args:
        trial: the trial.
        step_time: ``"next"`` (this touch-down to the next, as in the issue; the last stance uses
            the previous step) or ``"previous"`` (the previous touch-down to this one, as a live
            detector knows it at toe-off; the first stance then has none).
    """
    contacts = reference_contacts(trial.t_s, trial.force_n, threshold_n=20.0)
    out = []
    for k, c in enumerate(contacts):
        prev = c.touchdown_s - contacts[k - 1].touchdown_s if k > 0 else None
        nxt = contacts[k + 1].touchdown_s - c.touchdown_s if k + 1 < len(contacts) else None
        step = (nxt if nxt is not None else prev) if step_time == "next" else prev
        m = (trial.t_s >= c.touchdown_s - WINDOW_PAD_S) & (trial.t_s <= c.toeoff_s + WINDOW_PAD_S)
        stance = Stance(trial.t_s[m], trial.vertical_mps2[m], c.touchdown_s, c.toeoff_s, step)
        sl = slice(c.start_index, c.stop_index)
        out.append(ReferenceStance(trial.index, c, stance, trial.t_s[sl], trial.force_n[sl] / trial.body_mass_kg))
    return out


@dataclass
class ModelScore:
    """Per-stance results of one model over the data set."""

    label: str
    rmse_bw: list[float] = field(default_factory=list)
    mse_nkg2: list[float] = field(default_factory=list)
    trunk_mse: list[float] = field(default_factory=list)
    fit_ms: list[float] = field(default_factory=list)
    est: dict[str, list[float]] = field(default_factory=lambda: {"impact": [], "active": [], "impulse": []})
    ref: dict[str, list[float]] = field(default_factory=lambda: {"impact": [], "active": [], "impulse": []})
    failures: list[str] = field(default_factory=list)

    def row(self) -> dict[str, Any]:
        r = np.asarray(self.rmse_bw)
        e = {k: np.asarray(v) for k, v in self.est.items()}
        f = {k: np.asarray(v) for k, v in self.ref.items()}
        return {
            "label": self.label,
            "n": len(r),
            "failed": len(self.failures),
            "rmse_median": float(np.median(r)) if r.size else float("nan"),
            "rmse_mean": float(np.mean(r)) if r.size else float("nan"),
            "active_mape": mape(e["active"], f["active"]),
            "impulse_mape": mape(e["impulse"], f["impulse"]),
            "impact_bias": float(np.mean(e["impact"] - f["impact"])) if r.size else float("nan"),
            "mse_nkg2": float(np.mean(self.mse_nkg2)) if r.size else float("nan"),
            "trunk_mse": float(np.nanmean(self.trunk_mse)) if np.any(np.isfinite(self.trunk_mse)) else float("nan"),
            "fit_ms_median": float(np.median(self.fit_ms)) if self.fit_ms else float("nan"),
            "ba": {k: bland_altman(e[k], f[k]) for k in e},
        }


def score_model(label: str, model: LoadModel, stances: Sequence[ReferenceStance]) -> ModelScore:
    """Run one model on every stance; failures are counted and named, never dropped."""
    score = ModelScore(label)
    for rs in stances:
        try:
            est = model.estimate(rs.stance)
        except (StanceInputError, FitError) as exc:
            score.failures.append(f"trial {rs.trial} @ {rs.contact.touchdown_s:.3f} s: {exc}")
            continue
        e = est.evaluate(rs.t_ref_s)
        score.rmse_bw.append(stance_agreement(e, rs.force_ref_per_kg).rmse_bw)
        score.mse_nkg2.append(stance_agreement(e, rs.force_ref_per_kg).mse_nkg2)
        score.trunk_mse.append(est.trunk_mse_mps2sq)
        score.fit_ms.append(est.fit_time_s * 1e3)
        tc = rs.contact.contact_time_s
        t_rel = rs.t_ref_s - rs.contact.touchdown_s
        fe = compute_features(t_rel, e, tc)
        fr = compute_features(t_rel, rs.force_ref_per_kg, tc)
        for key, attr in (("impact", "impact_peak_bw"), ("active", "active_peak_bw"), ("impulse", "impulse_bws")):
            score.est[key].append(getattr(fe, attr))
            score.ref[key].append(getattr(fr, attr))
    return score


def detected_stances(trial: Trial, settings: DetectorSettings) -> tuple[list[ReferenceStance], int]:
    """End to end: stances from the streaming detector, paired with the force's contacts (±20 ms).

    Returns the matched stances (the detector's events and signal, the reference's force over the
    reference contact) and the number of reference contacts.
    """
    contacts = reference_contacts(trial.t_s, trial.force_n, threshold_n=20.0)
    acc = np.c_[trial.ap_mps2, np.zeros_like(trial.ap_mps2), trial.vertical_mps2]
    det = StanceDetector(settings)
    found = det.push_many(trial.t_s, acc) + det.flush()
    out = []
    for i, j in match_contacts([d.stance.touchdown_s for d in found], contacts).pairs:
        c = contacts[j]
        sl = slice(c.start_index, c.stop_index)
        out.append(ReferenceStance(trial.index, c, found[i].stance, trial.t_s[sl], trial.force_n[sl] / trial.body_mass_kg))
    return out, len(contacts)


def model_table() -> list[tuple[str, LoadModel, str]]:
    """The models and variants compared: (label, model, which step time they get)."""
    default = make_model("msd")
    return [
        ("direct (10 Hz)", make_model("direct"), "next"),
        ("direct_balanced (10 Hz)", make_model("direct_balanced"), "next"),
        ("direct_balanced (6 Hz)", make_model("direct_balanced", cutoff_hz=6.0), "next"),
        ("spring_mass (Morin 2005)", make_model("spring_mass"), "next"),
        # the paper's objective converges slowly: given 40 evaluations, so that it is compared at its best
        ("msd seed (paper objective, 40 evaluations)", make_model("msd", objective="seed", prior=ParameterPrior(weight=0.0), max_nfev=40), "next"),
        ("msd seed + prior", make_model("msd", objective="seed"), "next"),
        ("msd constrained, no prior", make_model("msd", prior=ParameterPrior(weight=0.0)), "next"),
        ("**msd constrained (default)**", default, "next"),
        ("msd constrained, previous step time (live)", default, "previous"),
        ("msd constrained, prior weight 0.03", make_model("msd", prior=ParameterPrior(weight=0.03)), "next"),
        ("msd constrained, prior weight 0.3", make_model("msd", prior=ParameterPrior(weight=0.3)), "next"),
        ("msd constrained, 3 starts", make_model("msd", n_starts=3), "next"),
        ("msd constrained, 40 evaluations (default 12)", make_model("msd", max_nfev=40), "next"),
        ("msd constrained, 6 Hz", make_model("msd", cutoff_hz=6.0), "next"),
        ("msd constrained, 14 Hz", make_model("msd", cutoff_hz=14.0), "next"),
        (
            "msd constrained, no impulse term",
            make_model("msd", weights=ConstraintWeights(impulse=0.0)),
            "next",
        ),
    ]


def _fmt(v: float, nd: int = 3) -> str:
    return "n/a" if not np.isfinite(v) else f"{v:.{nd}f}"


def render(rows: list[dict[str, Any]], n_trials: int, n_stances: int, elapsed_s: float) -> str:
    lines = [
        "## Load models against the treadmill force",
        "",
        "Generated by `make validate` (`python -m running_load.validation.grf`; run and fit times in "
        "`validation_timings.md`, untracked). "
        f"Data: `alcantara2022_sacral_accel_grf`, {n_trials} trials, {n_stances} complete stances "
        "(treadmill force > 20 N, runs closer than 30 ms merged, stances touching a trial's ends "
        "left out). Input: the sensor's vertical axis as recorded (in g, 20 Hz low-passed and "
        "clipped at 0 by the authors, no tilt correction) times g; each stance window is padded "
        f"by {WINDOW_PAD_S * 1e3:.0f} ms for the zero-phase filter. Step time for the impulse "
        "balance: touch-down to next touch-down unless the row says otherwise; the end-to-end rows use "
        "the detector's events, its signal and its step time (from the previous touch-down, as live). Errors are over the "
        "stance samples of the 500 Hz force. MAPE in %, RMSE and bias in BW.",
        "",
        "| model | stances | failed | RMSE median | RMSE mean | active-peak MAPE | impulse MAPE "
        "| impact-peak bias | GRF MSE (N/kg)^2 | trunk MSE (m/s^2)^2 |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['label']} | {r['n']} | {r['failed']} | {_fmt(r['rmse_median'])} | {_fmt(r['rmse_mean'])} "
            f"| {_fmt(r['active_mape'], 1)} | {_fmt(r['impulse_mape'], 1)} | {_fmt(r['impact_bias'])} "
            f"| {_fmt(r['mse_nkg2'], 2)} | {_fmt(r['trunk_mse'], 2)} |"
        )
    lines += [
        "",
        "Bland-Altman (estimate - treadmill): bias [95 % limits of agreement]; impact and active "
        "peak in BW, impulse in BW s.",
        "",
        "| model | impact peak | active peak | impulse |",
        "|---|---|---|---|",
    ]
    for r in rows:
        cells = []
        for k in ("impact", "active", "impulse"):
            ba = r["ba"][k]
            nd = 4 if k == "impulse" else 3
            cells.append(f"{_fmt(ba.bias, nd)} [{_fmt(ba.loa_low, nd)}, {_fmt(ba.loa_high, nd)}]")
        lines.append(f"| {r['label']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("../shared/data/alcantara2022_sacral_accel_grf"))
    parser.add_argument("--out", type=Path, default=Path("docs/validation.md"))
    parser.add_argument("--every", type=int, default=1, help="use every k-th trial (quick look)")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    trials = load_trials(args.data)[:: args.every]
    by_step = {mode: [rs for tr in trials for rs in reference_stances(tr, mode)] for mode in ("next", "previous")}
    rows = []
    for label, model, mode in model_table():
        score = score_model(label, model, by_step[mode])
        row = score.row()
        rows.append(row)
        print(
            f"{label:45s} n={row['n']:3d} failed={row['failed']} median={row['rmse_median']:.3f} "
            f"mean={row['rmse_mean']:.3f} AP={row['active_mape']:.1f}% imp={row['impulse_mape']:.1f}% "
            f"fit={row['fit_ms_median']:.1f} ms",
            flush=True,
        )
        for f in score.failures[:5]:
            print(f"    failed: {f}")
    default = make_model("msd")
    for label, settings in [
        ("end to end: detector (any mounting) + msd", DetectorSettings()),
        ("end to end: detector (vertical_axis=z, ap_axis=x) + msd", DetectorSettings(vertical_axis="z", ap_axis="x")),
        ("end to end: detector (vertical_axis=z, ap_axis=x) + direct_balanced", DetectorSettings(vertical_axis="z", ap_axis="x")),
    ]:
        pairs: list[ReferenceStance] = []
        n_ref = 0
        for tr in trials:
            matched, n = detected_stances(tr, settings)
            pairs += matched
            n_ref += n
        model = make_model("direct_balanced") if "direct" in label else default
        row = score_model(label, model, pairs).row()
        row["label"] = f"{label} ({len(pairs)} of {n_ref} contacts detected)"
        rows.append(row)
        print(f"{row['label']:70s} median={row['rmse_median']:.3f} mean={row['rmse_mean']:.3f} AP={row['active_mape']:.1f}% imp={row['impulse_mape']:.1f}%")
    elapsed = time.perf_counter() - start
    text = render(rows, len(trials), len(by_step["next"]), elapsed)
    replace_section(args.out, "grf", text)
    replace_section(
        timings_path(args.out), "grf",
        f"grf: {elapsed:.0f} s\n\n" + "\n".join(f"- {r['label']}: fit {_fmt(r['fit_ms_median'], 1)} ms (median)" for r in rows),
    )
    print(f"wrote the grf section of {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())


__all__ = ["ReferenceStance", "main", "reference_stances", "score_model"]
