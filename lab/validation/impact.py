"""Validate the impact (transient presence, impact peak, average loading rate) on the shared recordings.

Writes the ``impact`` section of ``lab/results/validation.md``. The Alcantara runner's 21 trials (rearfoot,
transients in the force) score every model on force-defined and on end-to-end stances; whatever is
tuned (the impact models' touch-down velocity, impact width and trunk-transient threshold) is tuned
leaving one speed-and-slope condition out and reported on the condition left out (one runner: leaving
a runner out cannot apply within it). The tuning criterion is physical and does not look at the
figures reported: the force's RMSE over the first quarter of contact, where the impact lies. The
Hamner runners (virtual IMUs from 100-150 Hz markers, which cannot resolve a transient) are reported,
not fitted: how many of their force stances and of their trunk signals show one.

Usage::

    python -m lab.validation.impact --data ../shared/data --out lab/results/validation.md
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.evaluation import ReferenceStance, match_contacts, merge_scores, reference_stances, score_model
from running_load.evaluation.impact import ImpactAgreement
from running_load.evaluation.scoring import ModelScore
from running_load.features.loading import IMPACT_WINDOW, compute_features
from lab.datasets.alcantara import load_trials
from running_load.model import LoadModel, make_model
from running_load.model.base import StepEstimate
from running_load.model.impact_impulse import ImpactSettings
from running_load.segmentation import DetectorSettings
from running_load.signal.stance import Stance, prepare_stance
from lab.validation.grf import detected_stances
from lab.validation.report import replace_section, timings_path

#: the values tried for each tuned setting of the impact models
GRID: dict[str, tuple[float, ...]] = {
    "impact_velocity_mps": (0.5, 1.0, 2.0, 3.0, 4.0),
    "half_width_ratio": (0.5, 0.75, 1.0),
    "trunk_prominence_bw": (0.1, 0.3, 0.6),
}


@dataclass
class CachedModel:
    """A model whose estimates are kept per stance object (the impact models share one msd fit)."""

    model: LoadModel
    cache: dict[int, StepEstimate] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.model.name

    def estimate(self, stance: Stance) -> StepEstimate:
        key = id(stance)
        if key not in self.cache:
            self.cache[key] = self.model.estimate(stance)
        return self.cache[key]


def impact_window_rmse_bw(model: LoadModel, rs: ReferenceStance) -> float:
    """The estimate's RMSE (BW) against the force over the first quarter of the contact."""
    t_rel = rs.t_ref_s - rs.contact.touchdown_s
    sel = t_rel <= IMPACT_WINDOW[1] * rs.contact.contact_time_s
    try:
        est = model.estimate(rs.stance).evaluate(rs.t_ref_s[sel])
    except Exception:  # a failed estimate is scored as missing, never as a good fit
        return float("inf")
    return float(np.sqrt(np.mean((est - rs.force_ref_per_kg[sel]) ** 2)) / G)


def _impact_model(name: str, msd: CachedModel, combo: dict[str, float]) -> LoadModel:
    model = make_model(name, **combo)
    if name == "msd_impact":
        model.msd = msd  # type: ignore[attr-defined]
    return model


def held_out(
    name: str, groups: dict[Any, list[ReferenceStance]], msd: CachedModel, grid: dict[str, tuple[float, ...]]
) -> tuple[ModelScore, list[tuple[Any, dict[str, float]]]]:
    """Tune ``grid`` leaving one group out; score each group with what the others chose."""
    keys = list(grid)
    combos = [dict(zip(keys, values)) for values in itertools.product(*(grid[k] for k in keys))]
    order = list(groups)
    # criterion of every setting on every stance, computed once
    crit = {
        g: np.array([[impact_window_rmse_bw(_impact_model(name, msd, c), rs) for rs in groups[g]] for c in combos])
        for g in order
    }
    scores, chosen = [], []
    for g in order:
        train = np.concatenate([crit[h] for h in order if h != g], axis=1)
        best = combos[int(np.argmin(np.mean(np.minimum(train, 10.0), axis=1)))]
        chosen.append((g, best))
        scores.append(score_model(name, _impact_model(name, msd, best), groups[g]))
    return merge_scores(scores), chosen


def _row(label: str, score: ModelScore) -> dict[str, Any]:
    r = score.row()
    r["label"] = label
    return r


def _fmt(v: float, nd: int = 2, sign: bool = False) -> str:
    if not np.isfinite(v):
        return "n/a"
    return f"{v:+.{nd}f}" if sign else f"{v:.{nd}f}"


def _table(rows: list[dict[str, Any]]) -> list[str]:
    lines = [
        (
            "| model | stances | RMSE median | active-peak MAPE | impulse MAPE | transient precision / recall /"
            " agreement | impact peak: pairs, bias [95 % LoA] (BW) | avg loading rate MAPE, bias (BW/s) | LR pairs to"
            " different peaks |"
        ),
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ia = r["impact_agreement"]
        lines.append(
            f"| {r['label']} | {r['n']} | {_fmt(r['rmse_median'], 3)} | {_fmt(r['active_mape'], 1)} |"
            f" {_fmt(r['impulse_mape'], 1)} | {_fmt(ia['transient_precision'])} / {_fmt(ia['transient_recall'])} /"
            f" {_fmt(ia['transient_agreement'])} | {ia['impact_peak_n_pairs']},"
            f" {_fmt(ia['impact_peak_bias_bw'], 2, True)} [{_fmt(ia['impact_peak_loa_low_bw'], 2, True)},"
            f" {_fmt(ia['impact_peak_loa_high_bw'], 2, True)}] | {_fmt(ia['loading_rate_avg_mape'], 1)} %,"
            f" {_fmt(ia['loading_rate_avg_bias_bwps'], 1, True)} | {ia['loading_rate_avg_basis_differs']} of"
            f" {ia['loading_rate_avg_n_pairs']} |"
        )
    return lines


def trunk_presence(stances: Sequence[ReferenceStance], prominence_bw: float) -> dict[str, float]:
    """Whether the trunk signal's transient (the impact models' input) agrees with the force's."""
    imp = ImpactSettings(trunk_prominence_bw=prominence_bw)
    est, ref = [], []
    for rs in stances:
        t_rel = rs.t_ref_s - rs.contact.touchdown_s
        ref.append(compute_features(t_rel, rs.force_ref_per_kg, rs.contact.contact_time_s).has_impact_transient)
        est.append(imp.impact_time(rs.stance, 250.0) is not None)
    e, r = np.array(est), np.array(ref)
    return {
        "n": len(e),
        "ref": int(r.sum()),
        "est": int(e.sum()),
        "precision": float((e & r).sum() / max(e.sum(), 1)),
        "recall": float((e & r).sum() / max(r.sum(), 1)),
        "agreement": float(np.mean(e == r)) if len(e) else float("nan"),
    }


def force_through_the_input_filter(trials: Sequence[Any], cutoff_hz: float = 20.0) -> dict[str, float]:
    """What the force's own impact keeps through the input's low-pass (the authors' 20 Hz on the trunk).

    The treadmill force low-passed as the accelerometer was (4th-order zero-phase Butterworth; the
    authors' order is not given) bounds what any model driven by that input can resolve: the
    transients that survive, how much their peak and the loading rate shrink, and the issue's three
    figures (transient agreement, impact-peak limits, average loading-rate MAPE) that a perfect
    trunk-to-force transfer of this input would score.
    """
    import scipy.signal

    from running_load.signal.filters import lowpass_sos

    kept, had, d_peak, lr_ratio = 0, 0, [], []
    scored = ImpactAgreement()  # the figures every model's row gets (evaluation.impact)
    for tr in trials:
        rate = 1.0 / float(np.median(np.diff(tr.t_s)))
        smooth = scipy.signal.sosfiltfilt(lowpass_sos(4, cutoff_hz, rate), tr.force_n) / tr.body_mass_kg
        for rs in reference_stances(tr, "next"):
            t_rel = rs.t_ref_s - rs.contact.touchdown_s
            tc = rs.contact.contact_time_s
            fr = compute_features(t_rel, rs.force_ref_per_kg, tc)
            fs = compute_features(t_rel, np.interp(rs.t_ref_s, tr.t_s, smooth), tc)
            scored.add(fs, fr)
            if fr.has_impact_transient:
                had += 1
                if fs.has_impact_transient:
                    kept += 1
                    d_peak.append(fs.impact_peak_bw - fr.impact_peak_bw)
                    lr_ratio.append(fs.loading_rate_avg_bwps / fr.loading_rate_avg_bwps)
    fig = scored.as_dict()
    return {
        "cutoff_hz": cutoff_hz,
        "with_transient": had,
        "kept": kept,
        "stances": scored.n,
        "peak_change_bw": float(np.median(d_peak)) if d_peak else float("nan"),
        "lr_ratio": float(np.median(lr_ratio)) if lr_ratio else float("nan"),
        "agreement": fig["transient_agreement"],
        "impact_loa_low_bw": fig["impact_peak_loa_low_bw"],
        "impact_loa_high_bw": fig["impact_peak_loa_high_bw"],
        "lr_mape": fig["loading_rate_avg_mape"],
    }


#: the input's own cut-off (the authors' 20 Hz), and wider bands: what a recording that validates the targets needs
ORACLE_CUTOFFS_HZ = (20.0, 30.0, 50.0)


def _first_band(filtered: Sequence[dict[str, float]]) -> str:
    """The narrowest band at which the filtered force itself meets the three targets, as text."""
    for f in filtered:
        if (
            f["agreement"] >= 0.9
            and f["lr_mape"] <= 20.0
            and max(abs(f["impact_loa_low_bw"]), abs(f["impact_loa_high_bw"])) <= 0.3
        ):
            return f"at least {f['cutoff_hz']:g} Hz"
    return f"more than {filtered[-1]['cutoff_hz']:g} Hz"


def trunk_ceiling(stances: Sequence[ReferenceStance]) -> dict[str, float]:
    """How much of the force's impact the trunk signal's own features carry, fitted in-sample (a ceiling, not a model).

    The trunk's vertical specific force (as recorded) gets the force's feature definitions; then the
    force's impact peak is regressed on the trunk's impact and active peaks (least squares, the
    stances where both have a transient), and the force's loading rate on the trunk's by one scale
    (the median ratio) and by a log-log line. In-sample fits flatter: the held-out figures can only be worse.
    """
    rows = []
    for rs in stances:
        tc = rs.contact.contact_time_s
        fr = compute_features(rs.t_ref_s - rs.contact.touchdown_s, rs.force_ref_per_kg, tc)
        prep = prepare_stance(rs.stance, 1000.0, 250.0)  # no filter beyond the authors' 20 Hz
        ft = compute_features(prep.t_s, np.maximum(prep.f_vertical_mps2, 0.0), tc)
        rows.append((
            fr.impact_peak_bw,
            ft.impact_peak_bw,
            ft.active_peak_bw,
            fr.loading_rate_avg_bwps,
            ft.loading_rate_avg_bwps,
        ))
    a = np.array(rows, dtype=float)
    both = np.isfinite(a[:, 0]) & np.isfinite(a[:, 1])
    x = np.c_[np.ones(both.sum()), a[both, 1], a[both, 2]]
    coef, *_ = np.linalg.lstsq(x, a[both, 0], rcond=None)
    resid = a[both, 0] - x @ coef
    ok = np.isfinite(a[:, 3]) & np.isfinite(a[:, 4]) & (a[:, 4] > 0)
    lr_f, lr_t = a[ok, 3], a[ok, 4]
    scale = float(np.median(lr_f / lr_t))
    line = np.polyfit(np.log(lr_t), np.log(lr_f), 1)
    return {
        "impact_pairs": int(both.sum()),
        "impact_loa_half_bw": float(1.96 * np.std(resid, ddof=3)),
        "lr_pairs": int(ok.sum()),
        "lr_scale_mape": float(np.mean(np.abs(scale * lr_t - lr_f) / lr_f) * 100),
        "lr_loglog_mape": float(np.mean(np.abs(np.exp(np.polyval(line, np.log(lr_t))) - lr_f) / lr_f) * 100),
    }


def hamner_presence(folder: Path, log: Any = print) -> list[tuple[str, dict[str, float]]]:
    """Per site, transient presence in the force and in the virtual IMU's trunk signal (reported, not fitted)."""
    from lab.validation.generalisation import detect, hamner_recordings  # heavy: only when asked

    out: dict[str, list[ReferenceStance]] = {"sacrum": [], "c7": []}
    for rec in hamner_recordings(folder):
        found = detect(rec, DetectorSettings())
        match = match_contacts([d.stance.touchdown_s for d in found], [c for c, *_ in rec.contacts], 0.02)
        for i, j in match.pairs:
            c, _, t_ref, f_ref = rec.contacts[j]
            out[rec.site].append(ReferenceStance(0, c, found[i].stance, t_ref, f_ref))
        log(f"  {rec.label}: {len(match.pairs)} matched stances")
    return [(site, trunk_presence(st, ImpactSettings().trunk_prominence_bw)) for site, st in out.items()]


def run(data: Path, with_hamner: bool = True, log: Any = print) -> dict[str, Any]:
    """Every figure of the section."""
    trials = load_trials(data / "alcantara2022_sacral_accel_grf")
    cond = {tr.index: (tr.speed_mps, tr.slope_deg) for tr in trials}
    sets = {
        "force-defined": [rs for tr in trials for rs in reference_stances(tr, "next")],
        "end to end (detector, vertical_axis=z, ap_axis=x)": [
            rs for tr in trials for rs in detected_stances(tr, DetectorSettings(vertical_axis="z", ap_axis="x"))[0]
        ],
    }
    res: dict[str, Any] = {
        "tables": {},
        "chosen": {},
        "presence": {},
        "filtered": [force_through_the_input_filter(trials, fc) for fc in ORACLE_CUTOFFS_HZ],
    }
    for set_name, stances in sets.items():
        groups: dict[Any, list[ReferenceStance]] = {}
        for rs in stances:
            groups.setdefault(cond[rs.trial], []).append(rs)
        msd = CachedModel(make_model("msd"))
        rows = [_row("**msd (default)**", score_model("msd", msd, stances))]
        rows.append(
            _row("direct_balanced (baseline)", score_model("direct_balanced", make_model("direct_balanced"), stances))
        )
        rows.append(
            _row("three_mass (prior weight 0.1, as msd)", score_model("three_mass", make_model("three_mass"), stances))
        )
        rows.append(
            _row(
                "three_mass, prior weight 0.3",
                score_model("three_mass", make_model("three_mass", three_mass_prior_weight=0.3), stances),
            )
        )
        rows.append(_row("clark_impulse, defaults", score_model("clark_impulse", make_model("clark_impulse"), stances)))
        rows.append(
            _row("msd_impact, defaults", score_model("msd_impact", _impact_model("msd_impact", msd, {}), stances))
        )
        for name in ("clark_impulse", "msd_impact"):
            score, chosen = held_out(name, groups, msd, GRID)
            rows.append(_row(f"{name}, tuned leaving one condition out (held-out figures)", score))
            res["chosen"][set_name, name] = chosen
            log(f"{set_name}: {name} held out, chosen {chosen}")
        res["tables"][set_name] = rows
        for r in rows:
            ia = r["impact_agreement"]
            log(
                f"{set_name:20.20s} {r['label']:60.60s} rmse {r['rmse_median']:.3f} AP {r['active_mape']:.1f} agree"
                f" {ia['transient_agreement']:.2f} LoA"
                f" {ia['impact_peak_loa_low_bw']:+.2f}/{ia['impact_peak_loa_high_bw']:+.2f} LR"
                f" {ia['loading_rate_avg_mape']:.1f} %",
                flush=True,
            )
        res["presence"][set_name] = [(p, trunk_presence(stances, p)) for p in GRID["trunk_prominence_bw"]]
        res.setdefault("ceiling", {})[set_name] = trunk_ceiling(stances)
    if with_hamner and (data / "hamner2013_running").exists():
        res["hamner"] = hamner_presence(data / "hamner2013_running", log)
    return res


def render(res: dict[str, Any]) -> str:
    lines = [
        "## Impact peak, loading rate and transient presence",
        "",
        (
            "Generated by `python -m lab.validation.impact` (`make validate`). Alcantara trials (21, one rearfoot"
            " runner, sacral accelerometer low-passed at 20 Hz by the authors). A curve has an impact transient when a"
            " peak in its first quarter of contact has a prominence of at least 0.02 BW"
            " (`running_load.features.loading`); the impact peak is compared where both curves have one, the average"
            " loading rate (20-80 % of the impact peak, or of the active peak without a transient) where both have one,"
            " each curve by its own definition (what a user of either reads). The tuned rows choose"
            " `impact_velocity_mps`, `half_width_ratio` and `trunk_prominence_bw` on the other speed-and-slope"
            " conditions (by the force's RMSE over the first quarter of contact) and are scored on the condition left"
            " out."
        ),
        "",
    ]
    fl, *wider = res["filtered"]
    lines += [
        f"What the input's {fl['cutoff_hz']:g} Hz low-pass limits: the treadmill force itself, low-passed the same way "
        f"(4th-order zero-phase Butterworth), keeps {fl['kept']} of its {fl['with_transient']} transients, their peak "
        f"changes by {_fmt(fl['peak_change_bw'], 2, True)} BW and their average loading rate by a factor "
        f"{_fmt(fl['lr_ratio'], 2)} (medians). So even a perfect transfer from this trunk signal could not give the "
        "force's unfiltered transients and loading rate: for most of the force's transients the input carries none to "
        "follow, and whether a stance has one would have to come from elsewhere (the strike pattern, the slope). "
        "Scored as a model would be, that filtered force (a perfect transfer of this input) reaches: "
        + "; ".join(
            f"{f['cutoff_hz']:g} Hz: transient agreement {f['agreement']:.2f}, impact peak"
            f" [{_fmt(f['impact_loa_low_bw'], 2, True)}, {_fmt(f['impact_loa_high_bw'], 2, True)}] BW ({f['kept']}"
            f" pairs), average loading-rate MAPE {f['lr_mape']:.1f} %"
            for f in (fl, *wider)
        )
        + f" ({fl['stances']} stances; the targets: agreement >= 0.90, limits within +-0.3 BW, MAPE <= 20 %). At the"
        f" input's {fl['cutoff_hz']:g} Hz two of the three targets are out of reach of any model driven by it; a"
        f" force-paired trunk recording with {_first_band(res['filtered'])} of bandwidth is what could validate"
        " them.",
        "",
    ]
    for set_name, rows in res["tables"].items():
        lines += [f"### {set_name[0].upper() + set_name[1:]} stances", ""] + _table(rows) + [""]
        for name in ("clark_impulse", "msd_impact"):
            chosen = res["chosen"][set_name, name]
            text = "; ".join(
                f"{s:.2f} m/s {sl:+.0f} deg: " + ", ".join(f"{k} {v:g}" for k, v in c.items()) for (s, sl), c in chosen
            )
            lines += [f"Chosen for each held-out condition ({name}): {text}.", ""]
        ce = res["ceiling"][set_name]
        lines += [
            (
                "What the trunk signal's own features carry, fitted in-sample (a ceiling, not a model): the force's"
                f" impact peak regressed on the trunk's impact and active peaks leaves ±{ce['impact_loa_half_bw']:.2f}"
                f" BW 95 % limits ({ce['impact_pairs']} stances); the force's average loading rate from the trunk's by"
                f" one scale has a MAPE of {ce['lr_scale_mape']:.0f} %, by a log-log line {ce['lr_loglog_mape']:.0f} %"
                f" ({ce['lr_pairs']} stances)."
            ),
            "",
        ]
        pres = res["presence"][set_name]
        lines += [
            "The trunk signal's own transient (the impact models' input) against the force's, by threshold (g): "
            + "; ".join(
                f"{p:g}: {d['est']} of {d['n']} stances (force {d['ref']}), precision {d['precision']:.2f}, recall "
                f"{d['recall']:.2f}, agreement {d['agreement']:.2f}"
                for p, d in pres
            )
            + ".",
            "",
        ]
    if "hamner" in res:
        lines += [
            "### Hamner runners (reported, not fitted)",
            "",
            (
                "Virtual IMUs from 100-150 Hz marker trajectories low-passed at 12 Hz: a transient of 30-50 ms does not"
                " survive them. Stances detected by the default detector, paired with the belts' contacts (20 N, ±20"
                " ms):"
            ),
            "",
            (
                "| site | stances | force with a transient | trunk signal with a transient"
                f" ({ImpactSettings().trunk_prominence_bw:g} g) | agreement |"
            ),
            "|---|---|---|---|---|",
        ]
        for site, d in res["hamner"]:
            lines.append(f"| {site} | {d['n']} | {d['ref']} | {d['est']} | {d['agreement']:.2f} |")
        lines.append("")
    return "\n".join(lines) + "\n"


def figures(res: dict[str, Any]) -> dict[str, Any]:
    """The section's figures: each stance set's rows (load, transient agreement, impact peak, loading rate)."""
    keys = (
        "transient_precision",
        "transient_recall",
        "transient_agreement",
        "impact_peak_n_pairs",
        "impact_peak_bias_bw",
        "impact_peak_loa_low_bw",
        "impact_peak_loa_high_bw",
        "loading_rate_avg_mape",
        "loading_rate_avg_bias_bwps",
    )
    out: dict[str, Any] = {}
    for set_name, rows in res["tables"].items():
        out[set_name] = {
            str(r["label"]).strip("*"): (
                {k: r[k] for k in ("n", "rmse_median", "active_mape", "impulse_mape")}
                | {k: r["impact_agreement"][k] for k in keys}
            )
            for r in rows
        }
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("../shared/data"))
    parser.add_argument("--out", type=Path, default=Path("lab/results/validation.md"))
    parser.add_argument("--no-hamner", action="store_true", help="leave the Hamner runners out (quick look)")
    args = parser.parse_args(argv)
    if not (args.data / "alcantara2022_sacral_accel_grf").is_dir():
        print(f"error: no alcantara2022_sacral_accel_grf under {args.data}", file=sys.stderr)
        return 2
    start = time.perf_counter()
    res = run(args.data, not args.no_hamner)
    replace_section(args.out, "impact", render(res), figures(res))
    replace_section(timings_path(args.out), "impact", f"impact: {time.perf_counter() - start:.0f} s")
    print(f"wrote the impact section of {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())


__all__ = ["GRID", "CachedModel", "held_out", "impact_window_rmse_bw", "main", "render", "run", "trunk_presence"]
