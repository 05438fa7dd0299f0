"""The offline report: per-step CSV, PNG plots, a coach's summary and, with a reference, metrics.json.

``metrics.json`` keys (reference contacts: reference force > 20 N; a detection matches a reference
when their touch-downs are within 20 ms):

* ``n_reference_stances``, ``n_detected_stances``: counts; ``stance_f1``: detection F1.
* ``touchdown_error_ms_median``, ``toeoff_error_ms_median``: median absolute event error (ms) of the
  matched stances; ``contact_time_mape``: mean absolute percentage error of contact time (%).
* ``grf_rmse_bw_median``, ``grf_rmse_bw_mean``: per matched stance, RMSE (BW) of the estimate against
  the reference over the reference contact; ``grf_mse_nkg2_mean``: the same as MSE in (N/kg)^2.
* ``whole_trial_rmse_bw``: RMSE (BW) over every reference sample within the IMU recording, the
  estimate being zero outside detected stances.
* ``active_peak_mape`` (%), ``impulse_mape`` (%), ``impact_peak_bias_bw`` (BW): features of the
  estimate against the reference's, on the matched stances.
* ``trunk_mse_mps2_mean``: mean squared trunk-acceleration residual of the fit ((m/s^2)^2).
* ``bland_altman``: per feature (``impact_peak_bw``, ``active_peak_bw``, ``impulse_bws``,
  ``contact_time_s``): ``n``, ``bias``, ``loa_low``, ``loa_high`` (estimate - reference).
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.encoding import SUMMARY_FIELDS, summary_fields
from running_load.features import compute_features
from running_load.matching import match_contacts
from running_load.metrics import bland_altman, mape, stance_agreement
from running_load.offline import ReprocessResult
from running_load.reference import reference_contacts


def write_steps_csv(result: ReprocessResult, path: Path) -> None:
    """One row per step: touch-down stamp, then every summary field (failed fits: the error)."""
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["step", "touchdown_s", *SUMMARY_FIELDS, "error"])
        for k, s in enumerate(result.steps, start=1):
            if s.features is None or s.estimate is None:
                w.writerow([k, f"{s.stance.touchdown_s:.6f}", *([""] * len(SUMMARY_FIELDS)), s.error])
                continue
            names, values = summary_fields(s.features, s.estimate, s.flags, s.stance)
            row = dict(zip(names, values))
            w.writerow([k, f"{s.stance.touchdown_s:.6f}", *(_fmt(row[n]) for n in SUMMARY_FIELDS), ""])


def _fmt(v: float) -> str:
    return "" if not math.isfinite(v) else f"{v:.6g}"


def compute_metrics(result: ReprocessResult, body_mass_kg: float) -> dict[str, Any]:
    """metrics.json against the reference force (see the module docstring)."""
    return _metrics_and_pairs(result, body_mass_kg)[0]


def _metrics_and_pairs(result: ReprocessResult, body_mass_kg: float) -> tuple[dict[str, Any], dict, dict, list]:
    """The metrics, and the paired features and contact pairs the reference plots draw."""
    assert result.reference_t_s is not None and result.reference_force_n is not None
    t_ref, f_ref = result.reference_t_s, result.reference_force_n
    refs = reference_contacts(t_ref, f_ref, threshold_n=20.0)
    ok = [s for s in result.steps if s.estimate is not None]
    match = match_contacts([s.stance.touchdown_s for s in ok], refs)
    tp = len(match.pairs)
    prec = tp / max(tp + match.false_positives, 1)
    rec = tp / max(tp + match.false_negatives, 1)
    td_err, to_err, ct_ape, rmse, mse, trunk = [], [], [], [], [], []
    est_f: dict[str, list[float]] = {"impact_peak_bw": [], "active_peak_bw": [], "impulse_bws": [], "contact_time_s": []}
    ref_f: dict[str, list[float]] = {k: [] for k in est_f}
    for i, j in match.pairs:
        s, r = ok[i], refs[j]
        td_err.append(abs(s.stance.touchdown_s - r.touchdown_s) * 1e3)
        to_err.append(abs(s.stance.toeoff_s - r.toeoff_s) * 1e3)
        ct_ape.append(abs(s.stance.contact_time_s - r.contact_time_s) / r.contact_time_s * 100)
        sl = slice(r.start_index, r.stop_index)
        est = s.estimate.evaluate(t_ref[sl])
        refk = f_ref[sl] / body_mass_kg
        agree = stance_agreement(est, refk)
        rmse.append(agree.rmse_bw)
        mse.append(agree.mse_nkg2)
        trunk.append(s.estimate.trunk_mse_mps2sq)
        t_rel = t_ref[sl] - r.touchdown_s
        if len(t_rel) >= 4:
            fe = compute_features(t_rel, est, r.contact_time_s)
            fr = compute_features(t_rel, refk, r.contact_time_s)
            for key in ("impact_peak_bw", "active_peak_bw", "impulse_bws"):
                est_f[key].append(getattr(fe, key))
                ref_f[key].append(getattr(fr, key))
            est_f["contact_time_s"].append(s.stance.contact_time_s)
            ref_f["contact_time_s"].append(r.contact_time_s)
    # whole trial: the estimate over every reference sample within the IMU recording
    if ok:
        lo = min(s.stance.t_s[0] for s in ok)
        hi = max(s.stance.t_s[-1] for s in ok)
        inside = (t_ref >= lo) & (t_ref <= hi)
        whole = np.zeros(int(inside.sum()))
        tt = t_ref[inside]
        for s in ok:
            m = (tt >= s.stance.touchdown_s) & (tt <= s.stance.toeoff_s)
            whole[m] = s.estimate.evaluate(tt[m])
        whole_rmse = float(np.sqrt(np.mean((whole - f_ref[inside] / body_mass_kg) ** 2)) / G) if inside.any() else math.nan
    else:
        whole_rmse = math.nan

    def med(x: list[float]) -> float:
        return float(np.median(x)) if x else math.nan

    def mean(x: list[float]) -> float:
        return float(np.mean(x)) if x else math.nan

    ba = {}
    for key in est_f:
        b = bland_altman(est_f[key], ref_f[key])
        ba[key] = {"n": b.n, "bias": b.bias, "loa_low": b.loa_low, "loa_high": b.loa_high}
    out = {
        "n_reference_stances": len(refs),
        "n_detected_stances": len(ok),
        "stance_f1": 2 * prec * rec / max(prec + rec, 1e-12),
        "touchdown_error_ms_median": med(td_err),
        "toeoff_error_ms_median": med(to_err),
        "contact_time_mape": mean(ct_ape),
        "grf_rmse_bw_median": med(rmse),
        "grf_rmse_bw_mean": mean(rmse),
        "whole_trial_rmse_bw": whole_rmse,
        "active_peak_mape": mape(est_f["active_peak_bw"], ref_f["active_peak_bw"]),
        "impact_peak_bias_bw": float(np.mean(np.subtract(est_f["impact_peak_bw"], ref_f["impact_peak_bw"]))) if est_f["impact_peak_bw"] else math.nan,
        "impulse_mape": mape(est_f["impulse_bws"], ref_f["impulse_bws"]),
        "grf_mse_nkg2_mean": mean(mse),
        "trunk_mse_mps2_mean": float(np.nanmean(trunk)) if trunk and np.any(np.isfinite(trunk)) else math.nan,
        "bland_altman": ba,
    }
    return out, est_f, ref_f, match.pairs


def write_report(
    result: ReprocessResult, folder: Path, body_mass_kg: float | None, model_name: str, source: str, plots: bool = True
) -> dict[str, Any] | None:
    """Write steps.csv, report/*.png (unless ``plots`` is False), report/summary.md and (with a
    reference and a mass) metrics.json."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    rep = folder / "report"
    rep.mkdir(exist_ok=True)
    write_steps_csv(result, folder / "steps.csv")
    ok = [s for s in result.steps if s.features is not None and s.estimate is not None]
    t0 = ok[0].stance.touchdown_s if ok else 0.0
    if plots:
        # each step's force over the session
        fig, ax = plt.subplots(figsize=(8, 4.5))
        cmap = plt.get_cmap("viridis")
        for k, s in enumerate(ok):
            ax.plot((s.estimate.t_s - s.stance.touchdown_s) * 1e3, s.estimate.grf_bw, color=cmap(k / max(len(ok) - 1, 1)), lw=0.8, alpha=0.6)
        ax.set(xlabel="time from touch-down (ms)", ylabel="vertical GRF (BW)", title=f"every step's estimated force ({len(ok)} steps; early dark, late light)")
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(rep / "grf_steps.png", dpi=110)
        plt.close(fig)
        if ok:
            t = np.array([s.stance.touchdown_s - t0 for s in ok])
            f = [s.features for s in ok]
            _two_panels(
                plt, rep / "loads_over_time.png", t,
                [("impact peak", [x.impact_peak_bw for x in f]), ("active peak", [x.active_peak_bw for x in f])], "peak (BW)",
                [("impulse", [x.impulse_bws for x in f])], "stance impulse (BW s)",
            )
            _two_panels(
                plt, rep / "contact_cadence.png", t,
                [("contact time", [x.contact_time_s * 1e3 for x in f])], "contact time (ms)",
                [("cadence", [60.0 * x.step_frequency_hz for x in f])], "cadence (steps/min)",
            )
    metrics = None
    if result.reference_t_s is not None and body_mass_kg is not None:
        metrics, est_f, ref_f, pairs = _metrics_and_pairs(result, body_mass_kg)
        (folder / "metrics.json").write_text(json.dumps(metrics, indent=2, allow_nan=True) + "\n")
        if plots:
            _reference_plots(result, pairs, est_f, ref_f, rep, body_mass_kg, plt)
    _summary_md(result, ok, rep / "summary.md", body_mass_kg, model_name, source, metrics)
    return metrics


def _two_panels(plt, path: Path, t: np.ndarray, top: list, top_label: str, bottom: list, bottom_label: str) -> None:
    """Two stacked per-step panels over session time; each series is (label, values)."""
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for a, series, label in ((ax[0], top, top_label), (ax[1], bottom, bottom_label)):
        for name, values in series:
            a.plot(t, values, ".", label=name)
        a.set(ylabel=label)
        a.grid(alpha=0.3)
        if len(series) > 1:
            a.legend()
    ax[1].set(xlabel="session time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _reference_plots(result: ReprocessResult, pairs, est_f, ref_f, rep: Path, mass: float, plt) -> None:
    ok = [s for s in result.steps if s.estimate is not None]
    refs = reference_contacts(result.reference_t_s, result.reference_force_n, threshold_n=20.0)
    show = pairs[:: max(1, len(pairs) // 6)][:6]
    if show:
        fig, axes = plt.subplots(1, len(show), figsize=(3 * len(show), 3), sharey=True, squeeze=False)
        for ax, (i, j) in zip(axes[0], show):
            r = refs[j]
            sl = slice(r.start_index, r.stop_index)
            tt = result.reference_t_s[sl]
            ax.plot((tt - r.touchdown_s) * 1e3, result.reference_force_n[sl] / (mass * G), "k", label="measured")
            ax.plot((tt - r.touchdown_s) * 1e3, ok[i].estimate.evaluate(tt) / G, "C3", label="estimated")
            ax.set(xlabel="ms from touch-down")
            ax.grid(alpha=0.3)
        axes[0][0].set(ylabel="GRF (BW)")
        axes[0][0].legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(rep / "overlay.png", dpi=110)
        plt.close(fig)
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.5))
    for ax, key, unit in zip(axes, ("impact_peak_bw", "active_peak_bw", "impulse_bws"), ("BW", "BW", "BW s")):
        e, r = np.asarray(est_f[key]), np.asarray(ref_f[key])
        if len(e) < 2:
            continue
        mean, diff = (e + r) / 2, e - r
        b = bland_altman(e, r)
        ax.plot(mean, diff, ".")
        for y, ls in ((b.bias, "-"), (b.loa_low, "--"), (b.loa_high, "--")):
            ax.axhline(y, color="k", ls=ls, lw=0.8)
        ax.set(title=key, xlabel=f"mean of the two ({unit})", ylabel=f"estimate - measured ({unit})")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(rep / "bland_altman.png", dpi=110)
    plt.close(fig)


def _summary_md(result, ok, path: Path, mass, model_name: str, source: str, metrics) -> None:
    lines = [f"# Running load: {source}", ""]
    if not ok:
        lines += ["No running step was found in this recording.", ""]
    else:
        f = [s.features for s in ok]
        dur = ok[-1].stance.toeoff_s - ok[0].stance.touchdown_s
        step_f = [x.step_frequency_hz for x in f if math.isfinite(x.step_frequency_hz)]
        third = max(1, len(f) // 3)

        def m(attr: str, part: list) -> float:
            return float(np.mean([getattr(x, attr) for x in part]))

        lines += [
            f"{len(ok)} steps over {dur / 60:.1f} min, model `{model_name}`"
            + (f", body mass {mass:.1f} kg." if mass else " (no body mass: loads in body weights only)."),
            "",
            "| | whole session | first third | last third |",
            "|---|---|---|---|",
            f"| cadence (steps/min) | {60 * np.median(step_f):.0f} | | |" if step_f else "| cadence | n/a | | |",
            f"| contact time (ms) | {m('contact_time_s', f) * 1e3:.0f} | {m('contact_time_s', f[:third]) * 1e3:.0f} | {m('contact_time_s', f[-third:]) * 1e3:.0f} |",
            f"| active peak (BW) | {m('active_peak_bw', f):.2f} | {m('active_peak_bw', f[:third]):.2f} | {m('active_peak_bw', f[-third:]):.2f} |",
            f"| impact peak (BW) | {m('impact_peak_bw', f):.2f} | {m('impact_peak_bw', f[:third]):.2f} | {m('impact_peak_bw', f[-third:]):.2f} |",
            f"| impulse per step (BW s) | {m('impulse_bws', f):.3f} | {m('impulse_bws', f[:third]):.3f} | {m('impulse_bws', f[-third:]):.3f} |",
            f"| average loading rate (BW/s) | {np.nanmean([x.loading_rate_avg_bwps for x in f]):.0f} | | |",
        ]
        if mass:
            lines.append(f"| active peak (N) | {m('active_peak_n', f):.0f} | | |")
        lines += [
            "",
            f"Cumulative vertical impulse: {sum(x.impulse_bws for x in f):.1f} BW s over {len(ok)} steps.",
            "",
            "Plots: `grf_steps.png` (every step's force), `loads_over_time.png`, `contact_cadence.png`"
            + (", `overlay.png` and `bland_altman.png` (against the reference)." if metrics else "."),
        ]
    c = result.counters
    dropped = {k: v for k, v in c.items() if v and (k.startswith(("dropped", "rejected", "stances_r", "stances_a", "undecodable")) or k in ("gaps", "time_resets"))}
    failed = sum(1 for s in result.steps if s.estimate is None)
    lines += ["", "## Data quality", "", f"- IMU messages: {c.get('imu_messages', 0)} on `{result.imu_topic}`; fits failed: {failed}.",
              f"- Dropped or rejected: {dropped or 'nothing'}."]
    if c.get("salvaged_truncated_bag"):
        lines.append("- The bag was truncated (no MCAP footer: the recorder stopped abruptly); its complete chunks were salvaged.")
    if c.get("read_errors"):
        lines.append("- The bag is damaged past some record: what came before it was processed, the rest could not be read.")
    if metrics:
        lines += ["", "## Against the reference force", "",
                  f"- {metrics['n_detected_stances']} stances detected, {metrics['n_reference_stances']} in the reference (F1 {metrics['stance_f1']:.3f}).",
                  f"- Stance force RMSE: median {metrics['grf_rmse_bw_median']:.3f} BW; active-peak error {metrics['active_peak_mape']:.1f} %; impulse error {metrics['impulse_mape']:.1f} %."]
    path.write_text("\n".join(lines) + "\n")
