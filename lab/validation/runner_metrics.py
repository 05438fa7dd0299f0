"""The runner-facing figures against the lab: duty factor and balance against the force, oscillation against markers.

Writes the ``runner_metrics`` section of ``lab/results/validation.md``. Data: the six Hamner & Delp
(2013) runners at 2-5 m/s, loaded by :func:`lab.validation.generalisation.hamner_recordings`
(a virtual IMU from the pelvis markers, ``sacrum``, and from the upper trunk, ``c7``; per-foot force).

What is compared, per trial, on the detected stances matched (±20 ms) to a force contact:

* duty factor: the estimate's ``contact_time_s / (2 step_time_s)`` (the detector's events) against
  the force's (20 N contact over twice the time from the previous contact's touch-down);
* vertical oscillation: the step's trunk excursion from the integrated acceleration (what the
  ``step`` message carries) against the vertical excursion of the site's marker point (mid-PSIS
  or C7, low-passed as the virtual IMU's positions are) over the force's step (touch-down to
  touch-down), two consecutive matched stances needed;
* balance ``(L - R) / mean`` in % of contact time, active peak, impulse and average loading rate:
  the session computation (:class:`running_load.features.session.SessionSummary`) over the estimated steps
  with the detector's foot labels, against the same computation over the force's per-foot contacts;
* vertical stiffness (Morin et al. 2005) from the estimate against the same formula on the force's
  peak and contact time.

Nothing here is tuned: the detector runs with the event offsets fitted on the other runners
(leave one runner out, :func:`~lab.validation.generalisation.held_out_settings`), the
model with its defaults. The duty factor is also reported after the athlete's timing calibration
(:func:`~lab.validation.generalisation.athlete_timings`: the first half of each of the
runner's trials at the site calibrates, the second halves are scored, beside the population's
figures on the same second halves).

Usage::

    python -m lab.validation.runner_metrics --hamner ../shared/data/hamner2013_running --out lab/results/validation.md
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import scipy.signal

from running_load.constants import MATCH_TOLERANCE_S
from running_load.evaluation.matching import match_contacts
from running_load.features.loading import compute_features
from running_load.io.trc import read_trc
from running_load.model import make_model
from running_load.pipeline.steps import estimate_detected, step_fields
from running_load.segmentation import DetectorSettings
from running_load.features.session import BALANCE_FEATURES, SessionSummary
from running_load.features.step_metrics import morin_stiffness
from lab.validation.generalisation import (
    MAX_REFERENCE_CONTACT_S,
    Recording,
    athlete_timings,
    detect,
    force_as_signal,
    hamner_recordings,
    held_out_settings,
    runner_lags,
    trial_halves,
)
from lab.validation.report import replace_section

#: the marker point of each site (as the virtual IMU places the sensor, running_load.io.trc)
_SITE_POINT = {"sacrum": ("RPSI", "LPSI"), "c7": ("C7",)}
#: the virtual IMU's position low-pass (Hz), applied to the reference heights too
_MARKER_CUTOFF_HZ = 12.0
#: acceptance of the issue: duty factor, oscillation (m), balance (percentage points)
TARGETS = {"duty_factor": 0.01, "oscillation_m": 0.010, "balance_pp": 3.0}


def marker_height(folder: Path, rec: Recording) -> tuple[np.ndarray, np.ndarray]:
    """(t_s, vertical position in m) of the site's marker point, low-passed as the virtual IMU's."""
    markers = read_trc(folder / rec.runner / f"Run_{rec.speed_mps:.0f}.trc")
    point = np.mean([markers.markers[m] for m in _SITE_POINT[rec.site]], axis=0)[:, 1]  # lab Y is up
    ok = np.isfinite(point)
    t = markers.t_s[ok]
    nyq = 0.5 * markers.rate_hz
    sos = scipy.signal.butter(2, min(_MARKER_CUTOFF_HZ, 0.9 * nyq) / nyq, output="sos")
    return t, scipy.signal.sosfiltfilt(sos, point[ok])


def _excursion(t: np.ndarray, y: np.ndarray, a: float, b: float) -> float:
    sel = (t >= a) & (t < b)
    return float(np.ptp(y[sel])) if sel.sum() >= 4 else math.nan


def trial_figures(folder: Path, rec: Recording, settings: DetectorSettings) -> dict[str, Any]:
    """Every compared figure of one trial (estimate and reference, matched stances)."""
    found = detect(rec, settings)
    refs = [c for c, *_ in rec.contacts]
    match = match_contacts([d.stance.touchdown_s for d in found], refs, MATCH_TOLERANCE_S)
    model = make_model("msd")
    t_mk, y_mk = marker_height(folder, rec)
    est_steps: list[tuple[float, dict[str, float]]] = []
    ref_steps: list[tuple[float, dict[str, float]]] = []
    duty: list[tuple[float, float]] = []
    osc: list[tuple[float, float]] = []
    stiff: list[tuple[float, float]] = []
    ref_of = dict(match.pairs)
    for i, j in match.pairs:
        c, foot, t_ref, f_ref = rec.contacts[j]
        if c.contact_time_s > MAX_REFERENCE_CONTACT_S:
            continue  # a merged double contact: no duty factor, no feet
        step = estimate_detected(found[i], model, rec.body_mass_kg)
        fields = step_fields(step)
        if fields is None:
            continue
        ref_feats = compute_features(t_ref - c.touchdown_s, f_ref, c.contact_time_s, None, rec.body_mass_kg)
        ref_fields = (
            {k: v for k, v in ref_feats.as_dict().items()}
            | {"foot_left": {"L": 1.0, "R": 0.0}.get(foot or "", math.nan), "flags": 0.0}
        )
        est_steps.append((found[i].stance.touchdown_s, fields))
        ref_steps.append((c.touchdown_s, ref_fields))
        _, k_ref, _ = morin_stiffness(ref_feats.active_peak_n, c.contact_time_s, rec.body_mass_kg, 0.0, 0.0)
        if math.isfinite(fields["vertical_stiffness_kn_per_m"]) and math.isfinite(k_ref):
            stiff.append((fields["vertical_stiffness_kn_per_m"], k_ref))
        # the previous contact (the other foot's), matched to the previous stance: one whole step on both sides
        if i == 0 or j == 0 or ref_of.get(i - 1) != j - 1:
            continue
        prev = rec.contacts[j - 1][0]
        ref_step = c.touchdown_s - prev.touchdown_s
        if math.isfinite(fields["duty_factor"]):
            duty.append((fields["duty_factor"], c.contact_time_s / (2 * ref_step)))
        if math.isfinite(fields["vertical_oscillation_m"]):
            osc.append((fields["vertical_oscillation_m"], _excursion(t_mk, y_mk, prev.touchdown_s, c.touchdown_s)))
    return {
        "label": rec.label,
        "runner": rec.runner,
        "site": rec.site,
        "speed": rec.speed_mps,
        "duty": duty,
        "osc": osc,
        "stiff": stiff,
        "balance": balance(est_steps, ref_steps),
        "est_steps": est_steps,
        "ref_steps": ref_steps,
    }


def balance(
    est_steps: list[tuple[float, dict[str, float]]], ref_steps: list[tuple[float, dict[str, float]]]
) -> dict[str, tuple[float, float, int, int, float]]:
    """Per feature: (estimated balance %, the force's, labelled left, right, the estimate's 95 % half-interval)."""
    est, ref = SessionSummary(), SessionSummary()
    for (td, fields), (td_ref, ref_fields) in zip(est_steps, ref_steps):
        # each session in its own time order; a pooled set spans trials, whose clocks restart
        est.add(td, fields)
        ref.add(td_ref, ref_fields)
    e, r = est.figures(), ref.figures()
    return {
        f: (
            e[f"balance.{f}_pct"],
            r[f"balance.{f}_pct"],
            int(e[f"balance.{f}_n_left"]),
            int(e[f"balance.{f}_n_right"]),
            e[f"balance.{f}_ci95_pct"],
        )
        for f in BALANCE_FEATURES
    }


#: shuffles of a trial's per-step errors between the feet in :func:`balance_floor`
FLOOR_SHUFFLES = 400


def _lr_majority(steps: list[tuple[float, dict[str, float]]]) -> bool:
    """The loading rate's basis that the session takes for these steps (True: the impact peak)."""
    session = SessionSummary()
    for td, fields in steps:
        session.add(td, fields)
    return session.figures()["loading_rate_over_impact"] >= 0.5


def balance_floor(
    est_steps: list[tuple[float, dict[str, float]]],
    ref_steps: list[tuple[float, dict[str, float]]],
    feature: str,
    rng: np.random.Generator,
    shuffles: int = FLOOR_SHUFFLES,
) -> dict[str, float]:
    """How far a trial's balance could be off from its per-step scatter alone, its errors shuffled between the feet.

    Each labelled step's relative error (estimate / force - 1) is kept, but dealt to the steps at
    random: what is left is the scatter with nothing that differs by foot. Returns
    ``p_within`` (the share of the shuffles whose balance lies within the target of the force's),
    ``scatter_pct`` (the per-step relative error's SD, %), ``foot_difference_pp`` (the left steps'
    mean relative error minus the right's: the part that differs by foot, in points), ``n_left`` /
    ``n_right``. The loading rate takes the steps of each side's majority basis (as the session
    does). NaN with fewer than 2 steps a foot.
    """
    use_lr = feature == "loading_rate_avg_bwps"
    e_basis, r_basis = (_lr_majority(est_steps), _lr_majority(ref_steps)) if use_lr else (None, None)
    est, ref, left = [], [], []
    for (_, e), (_, r) in zip(est_steps, ref_steps):
        foot = e.get("foot_left", math.nan)
        if (
            not (
                math.isfinite(e.get(feature, math.nan))
                and math.isfinite(r.get(feature, math.nan))
                and math.isfinite(foot)
            )
            or r[feature] == 0
        ):
            continue
        if use_lr and (
            (e.get("loading_rate_over_impact", math.nan) >= 0.5) != e_basis
            or (r.get("loading_rate_over_impact", math.nan) >= 0.5) != r_basis
        ):
            continue
        est.append(e[feature])
        ref.append(r[feature])
        left.append(foot >= 0.5)
    f_ref, on_left = np.asarray(ref), np.asarray(left, dtype=bool)
    n_left, n_right = int(on_left.sum()), int((~on_left).sum())
    nan = {
        "p_within": math.nan,
        "scatter_pct": math.nan,
        "foot_difference_pp": math.nan,
        "n_left": float(n_left),
        "n_right": float(n_right),
    }
    if n_left < 2 or n_right < 2:
        return nan

    def pct(v: np.ndarray) -> float:
        ml, mr = float(v[on_left].mean()), float(v[~on_left].mean())
        return 100 * (ml - mr) / (0.5 * (ml + mr))

    rel = np.asarray(est) / f_ref - 1
    truth = pct(f_ref)
    within = sum(abs(pct(f_ref * (1 + rng.permutation(rel))) - truth) <= TARGETS["balance_pp"] for _ in range(shuffles))
    return {
        "p_within": within / shuffles,
        "scatter_pct": float(100 * np.std(rel, ddof=1)),
        "foot_difference_pp": float(100 * (rel[on_left].mean() - rel[~on_left].mean())),
        "n_left": float(n_left),
        "n_right": float(n_right),
    }


def _median_error(pairs: list[tuple[float, float]]) -> tuple[float, float, int]:
    """(median signed error, median absolute error, n) of (estimate, reference) pairs."""
    e = np.array([a - b for a, b in pairs if math.isfinite(a) and math.isfinite(b)])
    if not len(e):
        return math.nan, math.nan, 0
    return float(np.median(e)), float(np.median(np.abs(e))), len(e)


def run(folder: Path, log: Any = print) -> list[dict[str, Any]]:
    """Every trial's figures, each runner with the event offsets of the other runners."""
    recs = hamner_recordings(folder)
    base = DetectorSettings()
    lags = runner_lags(recs, base)
    held = {rec.label: held_out_settings(lags, rec.runner, base) for rec in recs}
    # the athlete's timing (calibrate_athlete on a lab session at the four speeds): the first half of
    # each of the runner's trials at the site calibrates, the second halves are scored
    timed = athlete_timings(recs, held, {rec.label: detect(rec, held[rec.label]) for rec in recs})
    out = []
    for rec in recs:
        res = trial_figures(folder, rec, held[rec.label])
        rng = np.random.default_rng(0)  # the same shuffles on every run: the section is reproducible
        res["floor"] = {f: balance_floor(res["est_steps"], res["ref_steps"], f, rng) for f in BALANCE_FEATURES}
        log(
            f"{rec.label}: duty {_median_error(res['duty'])[0]:+.3f}, oscillation"
            f" {_median_error(res['osc'])[0] * 1e3:+.1f} mm"
        )
        res["duty_second_half"] = {}
        if rec.label in timed:
            (_, _), (late, _) = trial_halves(rec, [])
            rest = dataclasses.replace(rec, contacts=late)
            for which, settings in (("population", held[rec.label]), ("athlete", timed[rec.label])):
                res["duty_second_half"][which] = trial_figures(folder, rest, settings)["duty"]
        out.append(res)
    # the same duty factor with the force itself as the signal (a perfect centre-of-mass accelerometer):
    # what the events' timing can give at best; its offsets held out by runner as the trunk's
    forced = {rec.label: force_as_signal(rec) for rec in recs if rec.site == "sacrum"}
    forced_lags = runner_lags(list(forced.values()), base)
    for rec, res in zip(recs, out):
        if rec.label in forced:
            res["duty_force_itself"] = trial_figures(
                folder, forced[rec.label], held_out_settings(forced_lags, rec.runner, base)
            )["duty"]
    return out


def _fmt(v: float, spec: str) -> str:
    return "n/a" if not math.isfinite(v) else f"{v:{spec}}"


def _floor_lines(floors: dict[str, list[dict[str, float]]], observed: dict[str, int]) -> list[str]:
    """The bullet on what the per-step scatter alone gives the balance (:func:`balance_floor`); none without figures."""
    if not all(floors.values()):
        return []
    counts = [int(fl[k]) for v in floors.values() for fl in v for k in ("n_left", "n_right")]
    n = min(len(v) for v in floors.values())
    lr = "loading_rate_avg_bwps"
    # the per-step SD that keeps a balance within the target 95 % of the time, at the median steps per foot
    per_foot = float(np.median(counts))
    needed_pct = TARGETS["balance_pp"] / (1.96 * math.sqrt(2 / per_foot))
    return [
        "- What the per-step scatter alone gives the balance: each trial's per-step relative errors (estimate / force"
        f" - 1) dealt to its labelled steps at random, {FLOOR_SHUFFLES} times (nothing left that differs by foot;"
        f" {min(counts)}-{max(counts)} steps per foot, median {per_foot:.0f}): expected within"
        f" ±{TARGETS['balance_pp']:g} pp in "
        + ", ".join(f"{f} {sum(fl['p_within'] for fl in v):.1f}" for f, v in floors.items())
        + f" of {n} trials (observed "
        + ", ".join(f"{observed[f]}" for f in floors)
        + "); the per-step scatter, median SD "
        + ", ".join(f"{f} {np.median([fl['scatter_pct'] for fl in v]):.1f} %" for f, v in floors.items())
        + "; the feet's mean errors differ by (median absolute) "
        + ", ".join(f"{f} {np.median([abs(fl['foot_difference_pp']) for fl in v]):.1f} pp" for f, v in floors.items())
        + f". With {per_foot:.0f} steps a foot, a balance within ±{TARGETS['balance_pp']:g} pp 95 % of the time"
        + " needs a"
        f" per-step SD of {needed_pct:.1f} % or less with nothing that differs by foot: the loading rate's scatter"
        f" alone keeps {n - sum(fl['p_within'] for fl in floors[lr]):.0f} of {n} trials outside (the rate's per-step"
        " error is the trunk signal's bandwidth: the impact section), while the active peak and the contact time"
        " miss it mostly by an error that differs by foot, which their per-step scatter does not explain."
    ]


def median_abs(rows: list[tuple[float, float, int]]) -> float:
    """The median over rows of their median absolute error."""
    return float(np.nanmedian([r[1] for r in rows])) if rows else math.nan


def headline(trials: list[dict[str, Any]]) -> dict[str, Any]:
    """The section's figures over the trials: per-trial errors, how many within the targets, balance, stiffness."""
    duty = [_median_error(t["duty"]) for t in trials]
    osc = [_median_error(t["osc"]) for t in trials]
    n_duty_ok = sum(abs(d[0]) <= TARGETS["duty_factor"] for d in duty if math.isfinite(d[0]))
    halves = {
        w: [_median_error(t.get("duty_second_half", {})[w]) for t in trials if w in t.get("duty_second_half", {})]
        for w in ("population", "athlete")
    }

    n_half_ok = {
        w: sum(abs(d[0]) <= TARGETS["duty_factor"] for d in v if math.isfinite(d[0])) for w, v in halves.items()
    }
    n_osc_ok = sum(abs(o[0]) <= TARGETS["oscillation_m"] for o in osc if math.isfinite(o[0]))
    forced_duty = [_median_error(t["duty_force_itself"]) for t in trials if "duty_force_itself" in t]
    n_forced_ok = sum(abs(d[0]) <= TARGETS["duty_factor"] for d in forced_duty if math.isfinite(d[0]))
    bal_err = {f: [t["balance"][f][0] - t["balance"][f][1] for t in trials] for f in BALANCE_FEATURES}
    bal_ok = {f: sum(abs(e) <= TARGETS["balance_pp"] for e in v if math.isfinite(e)) for f, v in bal_err.items()}
    bal_n = {f: sum(math.isfinite(e) for e in v) for f, v in bal_err.items()}
    floors = {
        f: [t["floor"][f] for t in trials if "floor" in t and math.isfinite(t["floor"][f]["p_within"])]
        for f in BALANCE_FEATURES
    }
    stiff_pct = [100 * (a - b) / b for t in trials for a, b in t["stiff"]]
    pooled: dict[tuple[str, str], dict[str, tuple[float, float, int, int, float]]] = {}
    for runner, site in sorted({(t["runner"], t["site"]) for t in trials}):
        mine = [t for t in trials if (t["runner"], t["site"]) == (runner, site)]
        pooled[runner, site] = balance(
            [x for t in mine for x in t["est_steps"]], [x for t in mine for x in t["ref_steps"]]
        )
    counts = [n for b in pooled.values() for n in b["contact_time_s"][2:4]]
    pool_err = {f: [b[f][0] - b[f][1] for b in pooled.values()] for f in BALANCE_FEATURES}
    pool_ok = {f: sum(abs(e) <= TARGETS["balance_pp"] for e in v if math.isfinite(e)) for f, v in pool_err.items()}
    inside = {
        f: sum(abs(b[f][0] - b[f][1]) <= b[f][4] for b in pooled.values() if math.isfinite(b[f][4]))
        for f in BALANCE_FEATURES
    }
    return {
        "duty": duty,
        "osc": osc,
        "n_duty_ok": n_duty_ok,
        "halves": halves,
        "n_half_ok": n_half_ok,
        "n_osc_ok": n_osc_ok,
        "forced_duty": forced_duty,
        "n_forced_ok": n_forced_ok,
        "bal_err": bal_err,
        "bal_ok": bal_ok,
        "bal_n": bal_n,
        "floors": floors,
        "stiff_pct": stiff_pct,
        "pooled": pooled,
        "counts": counts,
        "pool_err": pool_err,
        "pool_ok": pool_ok,
        "inside": inside,
    }


def render(trials: list[dict[str, Any]]) -> str:
    """The markdown section."""
    h = headline(trials)
    (
        duty,
        osc,
        n_duty_ok,
        halves,
        n_half_ok,
        n_osc_ok,
        forced_duty,
        n_forced_ok,
        bal_err,
        bal_ok,
        bal_n,
        floors,
        stiff_pct,
        pooled,
        counts,
        pool_err,
        pool_ok,
        inside,
    ) = (
        h[k]
        for k in (
            "duty",
            "osc",
            "n_duty_ok",
            "halves",
            "n_half_ok",
            "n_osc_ok",
            "forced_duty",
            "n_forced_ok",
            "bal_err",
            "bal_ok",
            "bal_n",
            "floors",
            "stiff_pct",
            "pooled",
            "counts",
            "pool_err",
            "pool_ok",
            "inside",
        )
    )
    # only where the force itself was run through the detector (the sacrum trials of `run`)
    forced_line = (
        []
        if not forced_duty
        else [
            "- Duty factor with the force itself as the signal (GRF / m as the vertical specific force, what a perfect"
            " centre-of-mass accelerometer would read, through the same detector, its offsets held out by runner; one"
            f" per trial): within ±{TARGETS['duty_factor']} in {n_forced_ok} of {len(forced_duty)} trials, median"
            f" absolute error {_fmt(median_abs(forced_duty), '.3f')}"
            + (
                ": the 0.01 target asks more than the events' timing against the force's 20 N contact gives even on a"
                ' perfect signal (the generalisation section\'s "What limits the toe-off").'
                if n_forced_ok < len(forced_duty)
                else "."
            )
        ]
    )
    lines = (
        [
            "## Runner metrics: duty factor, vertical oscillation, balance (Hamner markers and per-foot force)",
            "",
            (
                "Generated by `python -m lab.validation.runner_metrics` (`make validate`). Six Hamner & Delp (2013)"
                " runners at 2-5 m/s, virtual IMU at the pelvis (`sacrum`) and the upper trunk (`c7`); detector offsets"
                " fitted on the other runners (leave one runner out), model `msd` with its defaults; nothing else is"
                " fitted. Per trial, on the detected stances matched to a force contact: duty factor (contact / two"
                " step times) against the force's; vertical oscillation (the step's trunk excursion from the integrated"
                " acceleration, drift removed per step) against the excursion of the marker point (mid-PSIS or C7, 12"
                " Hz low-pass as the virtual IMU) over the force's step; balance `(L - R) / mean` from the detector's"
                " foot labels and the estimate against the same computation on each belt's contacts. Errors are"
                " estimate - reference; per trial the median over its steps."
            ),
            "",
            (
                f"- Duty factor: per-trial median error within ±{TARGETS['duty_factor']} in {n_duty_ok} of {len(duty)}"
                " trials; median over trials of the per-trial median absolute error"
                f" {_fmt(float(np.nanmedian([d[1] for d in duty])), '.3f')}."
            ),
            (
                "- Duty factor after the athlete's timing calibration (the first half of each of a runner's trials at"
                " a site calibrates, as `calibrate_athlete` on a lab session at the four speeds: the offsets and the"
                f" toe-off's slope against the rhythm; the second halves are scored): within ±{TARGETS['duty_factor']}"
                f" in {n_half_ok['athlete']} of {len(halves['athlete'])} trials, against {n_half_ok['population']} of"
                f" {len(halves['population'])} with the held-out population offsets on the same second halves; median"
                f" absolute error {_fmt(median_abs(halves['athlete']), '.3f')}"
                f" ({_fmt(median_abs(halves['population']), '.3f')})."
            ),
        ]
        + forced_line
        + [
            (
                f"- Vertical oscillation: per-trial median error within ±{TARGETS['oscillation_m'] * 1e3:.0f} mm in"
                f" {n_osc_ok} of {len(osc)} trials; median absolute error per step (median over trials)"
                f" {_fmt(float(np.nanmedian([o[1] for o in osc])) * 1e3, '.1f')} mm."
            ),
            "- Balance within ±3 percentage points of the force's: "
            + ", ".join(f"{f} {bal_ok[f]} of {bal_n[f]} trials" for f in BALANCE_FEATURES)
            + "; median absolute difference "
            + ", ".join(f"{f} {_fmt(float(np.nanmedian(np.abs(bal_err[f]))), '.1f')} pp" for f in BALANCE_FEATURES)
            + ".",
            f"- Balance pooled over a runner's four speeds (one runner and site, {min(counts)}-{max(counts)} labelled"
            " steps per foot): within ±3 pp in "
            + ", ".join(f"{f} {pool_ok[f]} of {len(pooled)}" for f in BALANCE_FEATURES)
            + "; the force's figure inside the estimate's stated 95 % interval in "
            + ", ".join(f"{f} {inside[f]} of {len(pooled)}" for f in BALANCE_FEATURES)
            + ".",
        ]
        + _floor_lines(floors, bal_ok)
        + [
            (
                "- Vertical stiffness (Morin 2005) against the same formula on the force: median error "
                f"{_fmt(float(np.median(stiff_pct)) if stiff_pct else math.nan, '+.1f')} % ({len(stiff_pct)} stances)."
            ),
            "",
            (
                "| trial | duty factor: median error (median abs, steps) | second half: population / athlete's timing "
                "| oscillation: median error mm (median abs, steps) "
                "| balance est / force, pp: contact time | active peak | impulse | loading rate | labelled L / R |"
            ),
            "|---|---|---|---|---|---|---|---|---|",
        ]
    )
    for t, d, o in zip(trials, duty, osc):
        bal = t["balance"]
        cells = [f"{_fmt(bal[f][0], '+.1f')} / {_fmt(bal[f][1], '+.1f')}" for f in BALANCE_FEATURES]
        nl, nr = bal["contact_time_s"][2], bal["contact_time_s"][3]
        second = t.get("duty_second_half", {})
        half = " / ".join(
            _fmt(_median_error(second[w])[0], "+.3f") if w in second else "n/a" for w in ("population", "athlete")
        )
        lines.append(
            f"| {t['label']} | {_fmt(d[0], '+.3f')} ({_fmt(d[1], '.3f')}, {d[2]}) | {half} | {_fmt(o[0] * 1e3, '+.1f')}"
            f" ({_fmt(o[1] * 1e3, '.1f')}, {o[2]}) | "
            + " | ".join(cells)
            + f" | {nl} / {nr} |"
        )
    lines += [
        "",
        (
            "Pooled over the four speeds (the speeds' steps in one balance; est / force, pp, ± the estimate's 95 %"
            " interval):"
        ),
        "",
        "| runner | site | contact time | active peak | impulse | loading rate | labelled L / R |",
        "|---|---|---|---|---|---|---|",
    ]
    for (runner, site), b in pooled.items():
        cells = [
            f"{_fmt(b[f][0], '+.1f')} / {_fmt(b[f][1], '+.1f')} ± {_fmt(b[f][4], '.1f')}" for f in BALANCE_FEATURES
        ]
        lines.append(
            f"| {runner} | {site} | " + " | ".join(cells) + f" | {b['contact_time_s'][2]} / {b['contact_time_s'][3]} |"
        )
    return "\n".join(lines) + "\n"


def figures(trials: list[dict[str, Any]]) -> dict[str, Any]:
    """The section's figures for the results file."""
    h = headline(trials)
    return {
        "trials": len(trials),
        "duty_factor_within_target": h["n_duty_ok"],
        "duty_factor_median_abs": median_abs(h["duty"]),
        "duty_factor_athlete_within_target": h["n_half_ok"].get("athlete"),
        "oscillation_within_target": h["n_osc_ok"],
        "oscillation_median_abs_m": median_abs(h["osc"]),
        "balance_within_target": h["bal_ok"],
        "balance_trials": h["bal_n"],
        "balance_pooled_within_target": h["pool_ok"],
        "balance_pooled_inside_interval": h["inside"],
        "stiffness_median_error_pct": float(np.median(h["stiff_pct"])) if h["stiff_pct"] else math.nan,
        "per_trial": {
            t["label"]: {
                "duty_factor_error": _median_error(t["duty"])[0],
                "oscillation_error_m": _median_error(t["osc"])[0],
            }
            for t in trials
        },
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hamner", type=Path, required=True)
    parser.add_argument("--out", type=Path, default=None, help="markdown file whose runner_metrics section is replaced")
    args = parser.parse_args(argv)
    trials = run(args.hamner, log=lambda m: print(m, file=sys.stderr))
    text = render(trials)
    if args.out:
        replace_section(args.out, "runner_metrics", text, figures(trials))
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
