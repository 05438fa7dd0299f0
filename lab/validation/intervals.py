"""Per-step 95 % intervals: fitted on held-out step errors, their coverage held out by runner.

Every step of the shared recordings (the six Hamner & Delp (2013) runners at both sites, the
Alcantara et al. (2022) runner's real sacral sensor), detected with the population offsets of the
*other* runners (:func:`lab.validation.generalisation.held_out_settings`) and fitted by the MSD model,
is matched to its reference contact. Its error in contact time (s) and in the log of active peak,
impulse and average loading rate is what an interval must cover.

The interval model (:mod:`running_load.features.intervals`) gives each step a scale from what the
step shows (its predictors) and two quantiles of the error over that scale. Here it is fitted twice:

* leave one runner out: fitted on the other runners' steps, scored on the runner's own: the
  coverage per feature, site and speed in ``docs/accuracy.md``;
* on every runner: the constants the package ships, written to
  ``running_load/features/interval_constants.py``.

Usage::

    python -m lab.validation.intervals --hamner ../shared/data/hamner2013_running \
        --alcantara ../shared/data/alcantara2022_sacral_accel_grf --out lab/results/validation.md \
        --constants running_load/features/interval_constants.py
"""

from __future__ import annotations

import argparse
import collections
import math
import pickle
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lab.validation.generalisation import (
    MAX_REFERENCE_CONTACT_S,
    Recording,
    alcantara_recordings,
    detect,
    hamner_recordings,
    held_out_settings,
    runner_lags,
)
from lab.validation.report import replace_section
from running_load.constants import MATCH_TOLERANCE_S, MERGED_REFERENCE_CONTACT_S
from running_load.evaluation.matching import match_contacts
from running_load.features import intervals as iv
from running_load.features.loading import compute_features
from running_load.model import make_model
from running_load.pipeline.steps import estimate_step
from running_load.segmentation import DetectorSettings
from running_load.signal.stance import StanceFlag

#: the site names of the tables
SITE_LABEL = {"sacrum": "pelvis (markers)", "c7": "upper back (markers)", "alcantara": "pelvis (real sensor)"}
#: coverage a feature's intervals must reach on held-out runners, per site (issue: 90-98 %)
COVERAGE_RANGE = (90.0, 98.0)


@dataclass(frozen=True)
class StepError:
    """One matched step: what it shows, its estimate and its reference.

    Attributes:
        runner / site / speed_mps: where it comes from (site ``sacrum``, ``c7``; the Alcantara runner's
            ``sacrum`` as ``alcantara`` in the tables).
        label: the recording's.
        predictors: :func:`running_load.features.intervals.predictors` of the step.
        estimate / reference: per feature of :data:`running_load.features.intervals.FEATURES`.
    """

    runner: str
    site: str
    speed_mps: float
    label: str
    predictors: np.ndarray
    estimate: dict[str, float]
    reference: dict[str, float]

    @property
    def group(self) -> str:
        """The site row of the tables."""
        return "alcantara" if self.runner == "alcantara" else self.site


def collect(recs: Sequence[Recording], base: DetectorSettings, log: Any = print) -> list[StepError]:
    """Every matched, estimated, plausible step of the recordings, detected held out by runner."""
    lags = runner_lags(recs, base)
    msd = make_model("msd")
    out = []
    for rec in recs:
        found = detect(rec, held_out_settings(lags, rec.runner, base))
        refs = [c for c, *_ in rec.contacts]
        match = match_contacts(
            [d.stance.touchdown_s for d in found], refs, MATCH_TOLERANCE_S, MERGED_REFERENCE_CONTACT_S
        )
        n0 = len(out)
        for i, j in match.pairs:
            c, _, t_ref, f_ref = rec.contacts[j]
            if c.contact_time_s > MAX_REFERENCE_CONTACT_S:
                continue
            step = estimate_step(found[i].stance, msd, rec.body_mass_kg)
            if step.features is None or step.estimate is None or step.flags & StanceFlag.IMPLAUSIBLE:
                continue
            ref = compute_features(t_ref - c.touchdown_s, f_ref, c.contact_time_s)
            out.append(
                StepError(
                    rec.runner,
                    rec.site,
                    rec.speed_mps,
                    rec.label,
                    iv.predictors(step.stance, step.flags, step.estimate.trunk_rmse_mps2, step.features),
                    {k: float(getattr(step.features, k)) for k in iv.FEATURES},
                    {k: float(getattr(ref, k)) for k in iv.FEATURES},
                )
            )
        log(f"{rec.label}: {len(out) - n0} steps")
    return out


def _errors(steps: Sequence[StepError], feature: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Predictors, errors and the runner of each step whose feature both curves have."""
    x, e, who = [], [], []
    for s in steps:
        err = iv.error(feature, s.estimate[feature], s.reference[feature])
        if math.isfinite(err):
            x.append(s.predictors)
            e.append(err)
            who.append(s.runner)
    return np.asarray(x).reshape(len(x), -1), np.asarray(e), np.asarray(who)


def fit(steps: Sequence[StepError]) -> dict[str, iv.IntervalModel]:
    """The interval model of every feature, fitted on these steps."""
    models = {}
    for feature in iv.FEATURES:
        x, e, who = _errors(steps, feature)
        models[feature] = iv.fit_interval_model(feature, x, e, who)
    return models


def held_out_coverage(steps: Sequence[StepError], log: Any = print) -> dict[str, Any]:
    """Coverage and widths, each runner scored with the model fitted on the other runners."""
    runners = sorted({s.runner for s in steps})
    inside: dict[tuple[str, str, str], list[bool]] = collections.defaultdict(list)
    width: dict[tuple[str, str, str], list[float]] = collections.defaultdict(list)
    for runner in runners:
        models = fit([s for s in steps if s.runner != runner])
        for s in (s for s in steps if s.runner == runner):
            for feature in iv.FEATURES:
                est, ref = s.estimate[feature], s.reference[feature]
                if not math.isfinite(iv.error(feature, est, ref)):
                    continue
                lo, hi = models[feature].interval(s.predictors, est)
                ok = lo <= ref <= hi
                for key in ((feature, s.group, "all"), (feature, s.group, f"{s.speed_mps:g}"), (feature, "all", "all")):
                    inside[key].append(ok)
                    width[key].append(iv.relative_half_width(feature, est, lo, hi))
        log(f"held out {runner}: done")
    table = {}
    for key, ok in sorted(inside.items()):
        table["|".join(key)] = {
            "n": len(ok),
            "coverage_pct": 100.0 * float(np.mean(ok)),
            "half_width_median": float(np.median(width[key])),
        }
    return table


def constants_module(models: dict[str, iv.IntervalModel], n_steps: int, n_runners: int) -> str:
    """The generated constants module the package reads."""
    lines = [
        (
            '"""The per-step interval model\'s constants (generated by ``python -m lab.validation.intervals``; do not'
            " edit)."
        ),
        "",
        f"Source: {n_steps} held-out steps of {n_runners} runners, the Hamner & Delp (2013) treadmill runs (virtual",
        "IMUs at the pelvis and C7) and the Alcantara et al. (2022) real sacral sensor; each runner's steps",
        "detected with the other runners' population offsets. The coverage, held out by runner: docs/accuracy.md.",
        '"""',
        "",
        "#: per feature: the scale's coefficients over running_load.features.intervals.PREDICTORS, then the",
        "#: 2.5 % and 97.5 % quantiles of the error over its scale",
        "INTERVAL_CONSTANTS: dict[str, tuple[tuple[float, ...], float, float]] = {",
    ]
    for feature, m in models.items():
        coef = ", ".join(f"{c:.5g}" for c in m.coef)
        lines += [
            f'    "{feature}": (',
            f"        ({coef}),",
            f"        {m.q_lo:.5g},",
            f"        {m.q_hi:.5g},",
            "    ),",
        ]
    lines.append("}")
    return "\n".join(lines) + "\n"


def render(table: dict[str, Any], models: dict[str, iv.IntervalModel]) -> str:
    """The section of validation.md."""
    lines = [
        "Each step's 95 % interval, held out by runner (the model fitted on the other runners' steps):",
        "the share of steps whose reference lies inside, and the median half-width (contact time in ms, the",
        "others in % of the estimate).",
        "",
        "| feature | site | speed | steps | inside | median half-width |",
        "|---|---|---|---|---|---|",
    ]
    for key, row in table.items():
        feature, site, speed = key.split("|")
        hw = row["half_width_median"]
        hw_text = f"{hw * 1e3:.0f} ms" if feature == "contact_time_s" else f"{hw * 100:.1f} %"
        speed_text = "all" if speed == "all" else f"{speed} m/s"
        lines.append(
            f"| {feature} | {SITE_LABEL.get(site, site)} | {speed_text} | {row['n']} "
            f"| {row['coverage_pct']:.1f} % | {hw_text} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hamner", type=Path, required=True)
    parser.add_argument("--alcantara", type=Path, required=True)
    parser.add_argument("--out", type=Path, default=None, help="markdown file whose intervals section is replaced")
    parser.add_argument("--constants", type=Path, default=None, help="write the package's constants module here")
    parser.add_argument("--cache", type=Path, default=None, help="pickle of the collected steps (read if it exists)")
    args = parser.parse_args(argv)
    log = lambda m: print(m, file=sys.stderr)  # noqa: E731
    if args.cache is not None and args.cache.exists():
        steps = pickle.loads(args.cache.read_bytes())
    else:
        recs = hamner_recordings(args.hamner) + alcantara_recordings(args.alcantara)
        steps = collect(recs, DetectorSettings(), log)
        if args.cache is not None:
            args.cache.write_bytes(pickle.dumps(steps))
    table = held_out_coverage(steps, log)
    models = fit(steps)
    text = render(table, models)
    if args.constants is not None:
        args.constants.write_text(constants_module(models, len(steps), len({s.runner for s in steps})))
    if args.out:
        replace_section(args.out, "intervals", text, table)
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
