"""The offline report's text: summary.md's steps, data quality, reference and session pages."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from running_load.features.session import BALANCE_FEATURES, BONE_LOADING_EXPONENT, SessionSummary
from running_load.pipeline.steps import PLAUSIBLE, fit_flag_text
from running_load.segmentation.settings import G_CONVERTED


def num(value: float, spec: str, unit: str = "") -> str:
    """A number for a text report: 'n/a' where it is not known (never nan or None)."""
    if value is None or not math.isfinite(value):
        return "n/a"
    return f"{value:{spec}}{unit}"


def half_width(col: dict[str, np.ndarray], feature: str, scale: float = 0.0, unit: str = " %") -> str:
    """The median half-width of a feature's intervals: ``scale`` times it in ``unit``, else in % of the value."""
    lo, hi = interval_columns(col, feature)
    half = (hi - lo) / 2.0 * scale if scale else (hi - lo) / 2.0 / col[feature] * 100.0
    half = half[np.isfinite(half)]
    return "+-" + num(float(np.median(half)), ".0f" if scale else ".1f", unit) if len(half) else "n/a"


def interval_columns(col: dict[str, np.ndarray], feature: str) -> tuple[np.ndarray, np.ndarray]:
    """A feature's 95 % interval columns (lo, hi) of the plausible steps."""
    return col[f"{feature}_ci95_lo"], col[f"{feature}_ci95_hi"]


#: the features' names in the reports, with their units
FEATURE_NAMES = {
    "impact_peak_bw": ("impact peak", "BW"),
    "active_peak_bw": ("active peak", "BW"),
    "impulse_bws": ("stance impulse", "BW s"),
    "contact_time_s": ("contact time", "s"),
    "loading_rate_avg_bwps": ("average loading rate", "BW/s"),
}


def summary_md(
    result: Any,
    col: dict[str, np.ndarray],
    report: Any,
    path: Path,
    model_name: str,
    source: str,
    metrics: dict[str, Any] | None,
) -> None:
    """Write summary.md's steps, data quality and reference pages.

    ``result``: the run's :class:`~running_load.offline.reprocess.ReprocessResult`; ``report``: the
    :class:`~running_load.offline.report.SessionReport` that gathered ``col`` (its per-step table).
    """
    mass = report.body_mass_kg
    lines = [f"# Running load: {source}", ""]
    n = len(col["touchdown_s"])
    mass_text = (
        f", {report.mass_note}."
        if report.mass_note and mass
        else f", body mass {mass:.1f} kg." if mass else " (no body mass: loads in body weights only)."
    )
    if report.n_implausible:
        limits = ", ".join(f"{FEATURE_NAMES.get(k, (k, ''))[0]} {lo:g}-{hi:g}" for k, (lo, hi) in PLAUSIBLE.items())
        implausible = (
            f"{report.n_implausible} step(s) flagged implausible (flag 64: a feature outside {limits}) are "
            "left out of every figure below (they are in steps.csv)."
        )
    else:
        implausible = ""
    if not n:
        lines += ["No running step was found in this recording." + (f" {implausible}" if implausible else ""), ""]
    else:
        dur = col["toeoff_s"][-1] - col["touchdown_s"][0]
        step_f = col["step_frequency_hz"][np.isfinite(col["step_frequency_hz"])]
        third = max(1, n // 3)

        def m(name: str, part: slice = slice(None), scale: float = 1.0, spec: str = ".2f") -> str:
            values = col[name][part]
            values = values[np.isfinite(values)]
            return num(float(np.mean(values)) * scale, spec) if len(values) else "n/a"

        first, last = slice(None, third), slice(n - third, None)
        n_transient = int(np.sum(np.isfinite(col["impact_peak_bw"])))  # NaN without a transient
        # one basis for the mean loading rate: a rate to the impact peak is several times one to the active
        # peak, so the steps measured to the basis most of them have (the session's own rule)
        to_impact = np.isfinite(col["impact_peak_bw"])
        majority = n_transient > n - n_transient
        lr_basis, lr_n = ("impact" if majority else "active"), int(np.sum(to_impact == majority))
        lr_name = "loading_rate_majority_bwps"
        col[lr_name] = np.where(to_impact == majority, col["loading_rate_avg_bwps"], np.nan)
        lines += [f"{n} steps over {dur / 60:.1f} min, model `{model_name}`" + mass_text, ""]
        if implausible:
            lines += [implausible, ""]
        if result.converted_from_g:
            lines += [f"**Units**: {G_CONVERTED}.", ""]
        lines += [
            (
                "The contact time, active peak and impulse are validated against force plates (docs/accuracy.md); the"
                " impact peak and the loading rate are not: read them as relative figures within a session."
            ),
            "",
            (
                "Each step carries its 95 % interval (steps.csv, `<feature>_ci95_lo` and `_hi`; held-out coverage in"
                f" docs/accuracy.md): median half-width {half_width(col, 'contact_time_s', 1e3, ' ms')} on the contact"
                f" time, {half_width(col, 'active_peak_bw')} on the active peak, {half_width(col, 'impulse_bws')} on"
                " the impulse."
            ),
            "",
        ]
        if report.n_rhythm_untrusted:
            lines += [
                (
                    f"**Irregular rhythm**: {report.n_rhythm_untrusted} step(s) came while the step times varied by"
                    " more than 25 % or many candidate contacts were rejected (walking, stumbling, a loose sensor):"
                    " read them with care (`rhythm_trusted` in the detector's status and /diagnostics)."
                ),
                "",
            ]
        feet = report.feet_count
        lines += [
            f"Feet: {feet['L']} left, {feet['R']} right, {feet['']} unlabelled"
            + (
                " (no angular velocity, or `sensor_site` auto where the pelvis and upper-back rules disagree)."
                if feet[""] > 2
                else "."
            ),
            "",
        ]
        lines += [
            "Every figure is the mean over the steps, except the cadence (median step frequency).",
            "",
            "| per step | whole session | first third | last third |",
            "|---|---|---|---|",
            (
                "| cadence (steps/min, median) |"
                f" {num(60 * float(np.median(step_f)), '.0f') if len(step_f) else 'n/a'} | | |"
            ),
            (
                f"| contact time (ms, mean) | {m('contact_time_s', scale=1e3, spec='.0f')} |"
                f" {m('contact_time_s', first, 1e3, '.0f')} | {m('contact_time_s', last, 1e3, '.0f')} |"
            ),
            (
                f"| impact peak (BW, mean over the {n_transient} of {n} steps with an impact transient) |"
                f" {m('impact_peak_bw')} | {m('impact_peak_bw', first)} | {m('impact_peak_bw', last)} |"
            ),
            (
                f"| active peak (BW, mean) | {m('active_peak_bw')} | {m('active_peak_bw', first)} |"
                f" {m('active_peak_bw', last)} |"
            ),
            (
                f"| stance impulse (BW s, mean) | {m('impulse_bws', spec='.3f')} |"
                f" {m('impulse_bws', first, spec='.3f')} | {m('impulse_bws', last, spec='.3f')} |"
            ),
            (
                f"| average loading rate (BW/s, mean over the {lr_n} steps measured to the {lr_basis} peak; not"
                f" validated) | {m(lr_name, spec='.0f')} | {m(lr_name, first, spec='.0f')} |"
                f" {m(lr_name, last, spec='.0f')} |"
            ),
        ]
        if mass:
            lines.append(
                f"| active peak (N, mean) | {m('active_peak_n', spec='.0f')} | {m('active_peak_n', first, spec='.0f')}"
                f" | {m('active_peak_n', last, spec='.0f')} |"
            )
        lines += [
            "",
            f"Cumulative vertical impulse: {float(np.sum(col['impulse_bws'])):.1f} BW s over {n} steps (the sum).",
            "",
            "Plots: `grf_steps.png` (every step's force), `loads_over_time.png`, `contact_cadence.png`"
            + (", `overlay.png` and `bland_altman.png` (against the reference)." if metrics else "."),
        ]
    c = result.counters
    dropped = {
        k: v
        for k, v in c.items()
        if v
        and (
            k.startswith(("dropped", "rejected", "stances_r", "stances_a", "undecodable", "reference_out"))
            or k in ("gaps", "time_resets")
        )
    }
    n_all = report.n_steps
    fits = fit_flag_text(n_all, report.n_fit_failed, report.n_failed)
    lines += [
        "",
        "## Data quality",
        "",
        f"- IMU messages: {c.get('imu_messages', 0)} on `{result.imu_topic}`; {fits}.",
        "- Dropped or rejected: " + (", ".join(f"{k} {v}" for k, v in dropped.items()) if dropped else "nothing") + ".",
    ]
    if c.get("stances_unfinished_at_end"):
        lines.append(
            f"- {c['stances_unfinished_at_end']} stance(s) cut off by the end of the recording: not estimated, as a"
            " live node would not see them end."
        )
    if c.get("salvaged_truncated_bag"):
        lines.append(
            "- The bag was truncated (no MCAP footer: the recorder stopped abruptly); its complete chunks were"
            " salvaged."
        )
    if c.get("read_errors"):
        lines.append(
            "- The bag is damaged past some record: what came before it was processed, the rest could not be read."
        )
    if metrics and report.scorer is not None:
        sc = report.scorer
        lines += [
            "",
            "## Against the reference force",
            "",
            (
                f"- {metrics['n_detected_stances']} stances detected, {metrics['n_reference_stances']} in the reference"
                f" (F1 {num(metrics['stance_f1'], '.3f')})."
            ),
            f"- Stance force RMSE: median {num(metrics['grf_rmse_bw_median'], '.3f')} BW over the matched stances.",
            *feet_lines(metrics),
            "",
            "Every feature on the matched stances (means; error = estimate - reference):",
            "",
            "| feature | estimate (mean) | reference (mean) | mean error | mean absolute error |",
            "|---|---|---|---|---|",
        ]
        for key, (name, unit) in FEATURE_NAMES.items():
            e, r = np.asarray(sc.est_features.get(key, ()), float), np.asarray(sc.ref_features.get(key, ()), float)
            scale, unit_shown, spec = (
                (1e3, "ms", ".0f")
                if unit == "s"
                else (1.0, unit, ".0f" if unit == "BW/s" else ".3f" if unit == "BW s" else ".2f")
            )
            if not len(e) and key == "impact_peak_bw":
                # no stance where both curves have a transient: nothing to compare, and the table says why
                lines.append(
                    f"| {name} ({unit_shown}) | a transient in {metrics['n_transient_estimate']} stances | "
                    f"a transient in {metrics['n_transient_reference']} stances | not comparable | not comparable |"
                )
                continue
            if not len(e):
                lines.append(f"| {name} ({unit_shown}) | n/a | n/a | n/a | n/a |")
                continue
            err = (e - r) * scale
            rel = np.abs(e - r) / np.abs(r) * 100 if np.all(r != 0) else np.full(len(r), np.nan)
            lines.append(
                f"| {name} ({unit_shown}) | {num(float(np.mean(e)) * scale, spec)} |"
                f" {num(float(np.mean(r)) * scale, spec)} | {num(float(np.mean(err)), '+' + spec)} |"
                f" {num(float(np.mean(np.abs(err))), spec)} ({num(float(np.mean(rel)), '.1f', ' %')}) |"
            )
        lines += [
            "",
            (
                f"Impact transient: the reference has one in {metrics['n_transient_reference']} of the matched stances,"
                f" the estimate in {metrics['n_transient_estimate']} (precision"
                f" {num(metrics['transient_precision'], '.2f')}, recall {num(metrics['transient_recall'], '.2f')},"
                f" agreement {num(metrics['transient_agreement'], '.2f')}); the impact peak is compared where both"
                f" have one ({metrics['impact_peak_n_pairs']} stances: 95 % limits"
                f" {num(metrics['impact_peak_loa_low_bw'], '+.2f')} /"
                f" {num(metrics['impact_peak_loa_high_bw'], '+.2f')} BW). Average loading rate: MAPE"
                f" {num(metrics['loading_rate_avg_mape'], '.1f', ' %')}, bias"
                f" {num(metrics['loading_rate_avg_bias_bwps'], '+.1f')} BW/s over"
                f" {metrics['loading_rate_avg_n_pairs']} stances, {metrics['loading_rate_avg_basis_differs']} of them"
                " measured to different peaks (one curve with a transient, the other without)."
            ),
            "",
            "Cadence has no reference figure (the force gives contacts, not which foot).",
        ]
    path.write_text("\n".join(lines) + "\n")


#: the balance features' names in the reports, with their units and display scale
BALANCE_NAMES = {
    "contact_time_s": ("contact time", "ms", 1e3, ".0f"),
    "active_peak_bw": ("active peak", "BW", 1.0, ".2f"),
    "impulse_bws": ("stance impulse", "BW s", 1.0, ".3f"),
    "loading_rate_avg_bwps": ("average loading rate", "BW/s", 1.0, ".0f"),
}

TREND_NAMES = {
    "contact_time_s": "contact time",
    "vertical_stiffness_kn_per_m": "vertical stiffness",
    "active_peak_bw": "active peak",
}


def feet_lines(metrics: dict[str, Any]) -> list[str]:
    """The foot labels against each foot's force, where the reference has it."""
    if "foot_label_accuracy" not in metrics:
        return []
    if metrics.get("foot_reference_note"):
        return [f"- Foot labels: {metrics['foot_reference_note']}."]
    return [
        f"- Foot labels: {num(100 * metrics['foot_label_accuracy'], '.0f', ' %')} right of the"
        f" {metrics['foot_labelled_steps']} labelled steps."
    ]


def plus_minus(value: float, spec: str, unit: str = "") -> str:
    """A half-interval: '±x unit', or 'n/a'."""
    text = num(value, spec, unit)
    return text if text == "n/a" else f"±{text}"


def duration_text(seconds: float) -> str:
    """Seconds below two minutes, minutes above (what a coach reads)."""
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.1f} min"


def session_md(session: SessionSummary, plots: bool) -> list[str]:
    """The session page of summary.md (running_load.features.session's figures, for a coach)."""
    f = session.figures()
    lines = ["", "## Session: bouts, balance, cumulative load, trends", ""]
    if not session.steps:
        lines += [
            f"No running step ({session.not_running} estimated step(s) were walking or implausible): 0 steps, 0 load.",
            "",
        ]
        return lines
    lines += [
        f"{session.steps} running steps in {int(f['bouts'])} bout(s) of running, {duration_text(f['running_time_s'])}"
        f" running (a bout ends after {session.settings.running_timeout_s:g} s without a running step); cadence"
        f" {num(f['cadence_spm'], '.0f')} steps/min; speed {num(f['speed_mps'], '.2f', ' m/s')}"
        + (f", distance {num(f['distance_m'], '.0f', ' m')}" if math.isfinite(f["distance_m"]) else " (no speed given)")
        + (
            f"; {session.not_running} step(s) left out (walking: duty factor above 0.5, or implausible)."
            if session.not_running
            else "."
        ),
        "",
        "| per step (mean) | value |",
        "|---|---|",
        f"| duty factor (contact / stride) | {num(f['mean.duty_factor'], '.3f')} |",
        f"| vertical oscillation (mm) | {num(f['mean.vertical_oscillation_m'] * 1e3, '.0f')} |",
        f"| vertical stiffness (kN/m) | {num(f['mean.vertical_stiffness_kn_per_m'], '.1f')} |",
        f"| leg stiffness (kN/m) | {num(f['mean.leg_stiffness_kn_per_m'], '.1f')} |",
        f"| confidence (0-1) | {num(f['mean.confidence'], '.2f')} |",
        "",
        "Left/right balance, `(L - R) / mean` in %, with its 95 % interval (positive: the left is higher or longer):",
        "",
        "| feature | left | right | balance | 95 % interval | steps L / R |",
        "|---|---|---|---|---|---|",
    ]
    for key in BALANCE_FEATURES:
        name, unit, scale, spec = BALANCE_NAMES[key]
        b = f"balance.{key}"
        lines.append(
            f"| {name} ({unit}) | {num(f[b + '_left'] * scale, spec)} | {num(f[b + '_right'] * scale, spec)} | "
            f"{num(f[b + '_pct'], '+.1f', ' %')} | {plus_minus(f[b + '_ci95_pct'], '.1f', ' pp')} | "
            f"{int(f[b + '_n_left'])} / {int(f[b + '_n_right'])} |"
        )
    peak = "impact" if f["loading_rate_over_impact"] else "active"
    lines += [
        "",
        (
            f"The loading rate's balance is over the steps measured to the {peak} peak, the session's majority "
            "(a rate to the impact peak and one to the active peak differ 2-3 times on the same step)."
        ),
        "",
        (
            f"Cumulative load: {f['cumulative_impulse_bws']:.1f} BW s (sum of stance impulses); bone-loading index"
            f" {f['bone_loading_index']:.0f} BW^{BONE_LOADING_EXPONENT:g} (sum of peak^{BONE_LOADING_EXPONENT:g}: a"
            " step at twice the peak counts 16 times, Carter et al. 1987, Whalen et al. 1988)."
        ),
        "",
        "| bout | start (min) | duration (min) | steps | impulse (BW s) | bone-loading index |",
        "|---|---|---|---|---|---|",
    ]
    t0 = session.bouts[0].start_s
    for k, bout in enumerate(session.bouts[:50], 1):
        lines.append(
            f"| {k} | {(bout.start_s - t0) / 60:.1f} | {(bout.end_s - bout.start_s) / 60:.1f} | {bout.steps} | "
            f"{bout.impulse_bws:.1f} | {bout.bone_loading_index:.0f} |"
        )
    if len(session.bouts) > 50:
        lines.append(f"| ... | {len(session.bouts) - 50} more bouts in session.json | | | | |")
    lines += [
        "",
        (
            "Trends over the session (least-squares slope per 10 minutes, 95 % interval; a drift outside its interval"
            " is real, inside it is noise; n/a for a session of less than a minute, or a balance without labelled"
            " feet):"
        ),
        "",
        "| feature | change per 10 min | 95 % interval |",
        "|---|---|---|",
    ]
    for key, name in TREND_NAMES.items():
        lines.append(
            f"| {name} | {num(f[f'trend.{key}_pct_per_10min'], '+.2f', ' %')} |"
            f" {plus_minus(f[f'trend.{key}_ci95_pct_per_10min'], '.2f', ' %')} |"
        )
    for key in ("contact_time_s", "active_peak_bw"):
        name = BALANCE_NAMES[key][0]
        lines.append(
            f"| {name} balance | {num(f[f'trend.balance.{key}_pp_per_10min'], '+.2f', ' pp')} | "
            f"{plus_minus(f[f'trend.balance.{key}_ci95_pp_per_10min'], '.2f', ' pp')} |"
        )
    if plots:
        lines += [
            "",
            (
                "Plots: `session_balance.png` (left/right pairs), `session_load.png` (cumulative load and bouts), "
                "`session_trends.png` (contact time and active peak with their trend lines)."
            ),
        ]
    return lines
