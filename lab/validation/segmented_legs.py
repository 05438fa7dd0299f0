"""The model hierarchy on the Hamner runners: SM, KS, KSAS, KSAA fitted per stance, vertical GRF against the plates.

Writes the ``segmented_legs`` section of ``lab/results/validation.md``. For each runner and speed (2-5 m/s)
a subsample of stances (``--per-trial``, alternating feet), each model fitted per stance:

- (a) markers: segment lengths and initial angles from the joint centres at touch-down
  (:mod:`lab.datasets.leg_markers`, belt frame), the objective is the hip trajectory
  (:func:`running_load.model.segmented_legs.fit_markers`);
- (b) trunk IMU alone: the registry models (``ks``, ``ksas``, ``ksaa``) on the virtual sacral IMU
  (:mod:`running_load.io.trc`), segment lengths from the runner's leg length and the
  anthropometric ratios, the initial state from the stance's timing; the force's own contact times
  define the stance (detection is scored in the generalisation section).

Tuned, and held out: only ``ksaa``'s contact (stiffness and damping). Its intermediate fit
(contact free) runs on every sampled stance; each runner's stances are then refitted, and scored,
with the median contact of the *other five* runners.

Usage::

    python -m lab.validation.segmented_legs --hamner ../shared/data/hamner2013_running --out lab/results/validation.md
"""

from __future__ import annotations

import argparse
import concurrent.futures
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import scipy.signal

from running_load.constants import CONTACT_THRESHOLD_N, STANDARD_GRAVITY_MPS2 as G
from running_load.errors import DataFormatError, RunningLoadError
from running_load.evaluation.reference import reference_contacts
from lab.datasets.leg_markers import leg_points
from running_load.io.trc import read_mot_grf, read_trc, virtual_imu
from running_load.model.segmented_legs import HuntCrossley, MarkerStance, fit_markers, fit_trunk
from running_load.signal.filters import lowpass_sos
from lab.validation.generalisation import MAX_REFERENCE_CONTACT_S, hamner_masses
from lab.validation.report import replace_section, timings_path

MODELS = ("sm", "ks", "ksas", "ksaa")
#: the paper's figures (vertical GRF RMSD in BW, by speed 2/3/4/5 m/s for SM; ranges for the others)
PAPER_RMSD: dict[str, str] = {
    "sm": "0.42 / 0.47 / 0.64 / 0.86",
    "ks": "2.97-3.92",
    "ksas": "0.79-1.55",
    "ksaa": "0.63-0.96",
}
PAPER_SM_BY_SPEED = {2: 0.42, 3: 0.47, 4: 0.64, 5: 0.86}
#: low-pass of the joint-centre trajectories (Hz), the virtual IMU's marker cut-off
MARKER_CUTOFF_HZ = 12.0


@dataclass
class Case:
    """One sampled stance: the marker stance, the trunk signal and the measured force.

    Attributes:
        runner / speed_mps / foot: what it is.
        stance: the marker stance (belt frame).
        force_t_s / force_n: the plate's vertical force over the contact, times from touch-down.
        trunk_t_s / trunk_f_mps2: the virtual sacral IMU's vertical specific force (world vertical),
            times from touch-down, 0.1 s either side.
        step_s: touch-down to the next touch-down (either foot), or None.
        leg_length_m: the runner's leg length (median hip joint centre height at mid-stance).
    """

    runner: str
    speed_mps: float
    foot: str
    stance: MarkerStance
    force_t_s: np.ndarray
    force_n: np.ndarray
    trunk_t_s: np.ndarray
    trunk_f_mps2: np.ndarray
    step_s: float | None
    leg_length_m: float


def _smooth(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Zero-lag low-pass of a (N, 2) trajectory, NaN runs bridged linearly first."""
    out = x.copy()
    for c in range(x.shape[1]):
        ok = np.isfinite(x[:, c])
        out[:, c] = np.interp(t, t[ok], x[ok, c])
    rate = 1.0 / float(np.median(np.diff(t)))
    return scipy.signal.sosfiltfilt(lowpass_sos(4, MARKER_CUTOFF_HZ, rate), out, axis=0)


def trial_cases(
    folder: Path, runner: str, speed: int, mass_kg: float, per_trial: int, skipped: list[str] | None = None
) -> list[Case]:
    """The sampled stances of one trial (alternating feet, evenly spread, complete and timed).

    A foot whose markers cannot give its joint centres is left out and named in ``skipped``.
    """
    trc, mot = folder / runner / f"Run_{speed}.trc", folder / runner / f"Run_{speed}_grf.mot"
    markers, force = read_trc(trc), read_mot_grf(mot)
    imu = virtual_imu(markers, "sacrum")
    from scipy.spatial.transform import Rotation

    vertical = Rotation.from_quat(imu.orientation_xyzw).apply(imu.accel_mps2)[:, 2]
    all_td = []
    per_foot: dict[str, list[Any]] = {}
    for foot, f, cop in (("R", force.right_n, force.right_cop_x_m), ("L", force.left_n, force.left_cop_x_m)):
        if f is None or cop is None:
            raise RunningLoadError(f"{mot}: no per-foot force with centre of pressure")
        cs = [
            c
            for c in reference_contacts(force.t_s, f, threshold_n=CONTACT_THRESHOLD_N)
            if c.contact_time_s <= MAX_REFERENCE_CONTACT_S
        ]
        all_td += [c.touchdown_s for c in cs]
        per_foot[foot] = [
            (c, f, cop) for c in cs if c.touchdown_s > markers.t_s[0] + 0.15 and c.toeoff_s < markers.t_s[-1] - 0.15
        ]
    all_td.sort()
    out: list[Case] = []
    for k in range(per_trial):
        foot = "R" if k % 2 == 0 else "L"
        cands = per_foot[foot]
        if not cands:
            continue
        c, f, cop = cands[min(len(cands) - 1, (k // 2 + 1) * len(cands) // (per_trial // 2 + 2))]
        try:
            pts = leg_points(markers, foot, float(speed))
        except DataFormatError as exc:
            if skipped is not None:
                skipped.append(f"{runner} {speed} m/s {foot}: {exc}")
            continue
        t = markers.t_s
        hip, knee, ankle = (_smooth(t, p) for p in (pts.hip, pts.knee, pts.ankle))
        dt = float(np.median(np.diff(t)))
        hip_acc = np.gradient(np.gradient(hip, dt, axis=0), dt, axis=0)
        td, to = c.touchdown_s, c.toeoff_s
        sl = slice(c.start_index, c.stop_index)
        ft, fn = force.t_s[sl], f[sl]
        cop_belt = cop[sl] + speed * ft  # the belt frame: the foot stands still
        contact_x = float(np.sum(cop_belt * fn) / np.sum(fn))
        inside = (t > td) & (t <= to)
        t_obs = np.r_[0.0, t[inside] - td]

        def at(x: np.ndarray, when: np.ndarray) -> np.ndarray:
            return np.c_[np.interp(when, t, x[:, 0]), np.interp(when, t, x[:, 1])]

        hip_obs = at(hip, t_obs + td)
        joints = {
            "contact": np.array([contact_x, 0.0]),
            "ankle": at(ankle, np.r_[td])[0],
            "knee": at(knee, np.r_[td])[0],
            "hip": hip_obs[0],
        }
        vel = {
            name: at(np.gradient(x, dt, axis=0), np.r_[td])[0]
            for name, x in (("ankle", ankle), ("knee", knee), ("hip", hip))
        }
        ms = MarkerStance(t_obs, hip_obs, at(hip_acc, t_obs + td), joints, mass_kg, to - td, vel)
        nxt = [x for x in all_td if x > td + 0.05]
        step = (nxt[0] - td) if nxt else None
        w = (imu.t_s >= td - 0.1) & (imu.t_s <= to + 0.1)
        mid = at(hip, np.r_[0.5 * (td + to)])[0, 1]
        out.append(
            Case(runner, float(speed), foot, ms, ft - td, fn, imu.t_s[w] - td, vertical[w], step, float(mid + 0.0))
        )
    return out


def load_cases(folder: Path, per_trial: int, skipped: list[str] | None = None) -> list[Case]:
    """Every runner's sampled stances at 2-5 m/s."""
    masses = hamner_masses(folder)
    out = []
    for runner in sorted(masses):
        for speed in (2, 3, 4, 5):
            if (folder / runner / f"Run_{speed}.trc").exists():
                out += trial_cases(folder, runner, speed, masses[runner], per_trial, skipped)
    return out


def score(case: Case, grf_n: np.ndarray) -> tuple[float, float]:
    """Vertical GRF RMSD (BW) over the contact and peak difference (%, model minus plate)."""
    bw = case.stance.body_mass_kg * G
    rmsd = float(np.sqrt(np.mean((grf_n - case.force_n) ** 2)) / bw)
    peak = float((np.max(grf_n) - np.max(case.force_n)) / np.max(case.force_n) * 100.0)
    return rmsd, peak


def _fit_one(job: dict[str, Any]) -> dict[str, Any]:
    """One model on one case (run in a worker process)."""
    case: Case = job["case"]
    model, source = job["model"], job["source"]
    try:
        if source == "markers":
            res = fit_markers(model, case.stance, contact=job.get("contact"), fit_contact=job.get("fit_contact", False))
            grf = res.vertical_grf_n(case.force_t_s)
        else:
            res = fit_trunk(
                model,
                case.trunk_t_s,
                case.trunk_f_mps2,
                case.stance.contact_s,
                case.step_s,
                case.leg_length_m,
                contact=job.get("contact"),
            )
            grf = res.vertical_grf_n(case.force_t_s) / 70.0 * case.stance.body_mass_kg
    except (RunningLoadError, ValueError, np.linalg.LinAlgError) as exc:
        return {
            "ok": False,
            "error": f"{type(exc).__name__}: {exc}",
            **{k: job[k] for k in ("model", "source")},
            "key": job["key"],
        }
    rmsd, peak = score(case, grf)
    return {
        "ok": True,
        "model": model,
        "source": source,
        "key": job["key"],
        "rmsd": rmsd,
        "peak": peak,
        "covered": res.covered_fraction,
        "fit_time_s": res.fit_time_s,
        "params": res.params,
    }


def run(cases: Sequence[Case], jobs: int, log: Any = print) -> dict[str, Any]:
    """Every fit: markers (all four models, ``ksaa`` in two stages, contact held out) and trunk."""
    keyed = {i: c for i, c in enumerate(cases)}
    started = time.perf_counter()
    with concurrent.futures.ProcessPoolExecutor(max_workers=max(1, jobs)) as pool:
        stage1 = [
            {"case": c, "model": m, "source": "markers", "key": i}
            for i, c in keyed.items()
            for m in ("sm", "ks", "ksas")
        ]
        stage1 += [
            {"case": c, "model": "ksaa", "source": "markers", "key": i, "fit_contact": True} for i, c in keyed.items()
        ]
        first = list(pool.map(_fit_one, stage1))
        inter = [r for r in first if r["model"] == "ksaa" and r["ok"]]
        contacts = {}
        for runner in sorted({c.runner for c in cases}):
            others = [r["params"] for r in inter if keyed[r["key"]].runner != runner]
            k = float(np.exp(np.median([p["log_k_contact"] for p in others]))) if others else HuntCrossley().stiffness
            cdamp = float(np.median([p["c_contact"] for p in others])) if others else HuntCrossley().damping_spm
            contacts[runner] = replace(HuntCrossley(), stiffness=k, damping_spm=cdamp)
        log(
            "ksaa contact held out per runner: "
            + ", ".join(f"{r} {h.stiffness:.3g} N/m^1.5, {h.damping_spm:.2f} s/m" for r, h in contacts.items())
        )
        stage2 = [
            {"case": c, "model": "ksaa", "source": "markers", "key": i, "contact": contacts[c.runner]}
            for i, c in keyed.items()
        ]
        stage2 += [
            {"case": c, "model": m, "source": "trunk", "key": i, "contact": contacts[c.runner]}
            for i, c in keyed.items()
            for m in ("ks", "ksas", "ksaa")
        ]
        second = list(pool.map(_fit_one, stage2))
    results = [r for r in first if r["model"] != "ksaa"] + second
    for r in results:
        if not r["ok"]:
            log(
                f"fit failed: {keyed[r['key']].runner} {keyed[r['key']].speed_mps:.0f} m/s {r['model']}"
                f" ({r['source']}): {r['error']}"
            )
    return {
        "cases": cases,
        "results": results,
        "contacts": contacts,
        "elapsed_s": time.perf_counter() - started,
        "intermediate": inter,
    }


def fit_times(res: dict[str, Any]) -> dict[tuple[str, str], float]:
    """Median fit time (s) per model and input, for the timings file."""
    out = {}
    for model in MODELS:
        for source in ("markers", "trunk"):
            ts = [r["fit_time_s"] for r in res["results"] if r["ok"] and r["model"] == model and r["source"] == source]
            if ts:
                out[model, source] = float(np.median(ts))
    return out


def _fmt(v: float, nd: int = 2) -> str:
    return "n/a" if not np.isfinite(v) else f"{v:.{nd}f}"


def figures(res: dict[str, Any]) -> dict[str, Any]:
    """The section's figures: median RMSD (BW) and peak difference (%) by model, input and speed."""
    cases, results = res["cases"], res["results"]
    by_key = {i: c for i, c in enumerate(cases)}
    out: dict[str, Any] = {}
    for r in results:
        key = f"{r['model']} {r['source']} {by_key[r['key']].speed_mps:.0f} m/s"
        out.setdefault(key, {"rmsd": [], "peak": [], "failed": 0})
        if r["ok"]:
            out[key]["rmsd"].append(r["rmsd"])
            out[key]["peak"].append(r["peak"])
        else:
            out[key]["failed"] += 1
    return {
        k: {
            "stances": len(v["rmsd"]),
            "failed": v["failed"],
            "rmsd_median_bw": float(np.median(v["rmsd"])) if v["rmsd"] else math.nan,
            "peak_median_pct": float(np.median(v["peak"])) if v["peak"] else math.nan,
        }
        for k, v in sorted(out.items())
    }


def render(res: dict[str, Any], per_trial: int) -> str:
    cases, results = res["cases"], res["results"]
    speeds = sorted({c.speed_mps for c in cases})
    lines = [
        "## Segmented legs: the model hierarchy (SM, KS, KSAS, KSAA) on the Hamner runners",
        "",
        (
            "Generated by `python -m lab.validation.segmented_legs` (`make validate`). Six Hamner & Delp (2013)"
            f" runners at 2-5 m/s, {per_trial} stances per trial (alternating feet, spread over the trial: {len(cases)}"
            " stances; the fits take seconds each, so the stances are subsampled). Each model is a forward simulation"
            " fitted per stance (`running_load/model/segmented_legs.py`); its vertical GRF is compared with the stance"
            " foot's belt over the whole contact (20 N to 20 N): RMSD in body weights (BW), peak difference (model"
            " minus plate, % of the plate's peak). Median over the stances, [interquartile range]."
        ),
        "",
        (
            "- **markers** (the paper's protocol): joint centres by SCoRE from the thigh, shank and foot clusters"
            " (`lab/datasets/leg_markers.py`), sagittal plane of the belt frame; segment lengths and initial angles at"
            " the force's touch-down, contact point = the force-weighted mean centre of pressure; fitted: joint"
            " stiffnesses and rest angles, initial angular velocities (and for KSAA the activation's centre and width);"
            " objective: the hip joint centre's trajectory. SM: a point mass at the hip on a leg spring (stiffness,"
            " rest length, initial velocity fitted)."
        ),
        (
            "- **trunk IMU alone** (the registry models `ks`, `ksas`, `ksaa`): the virtual sacral IMU's vertical"
            " specific force; segment lengths from the leg length (the hip joint centre's height at mid-stance) times"
            " Winter's ratios; the initial state from the stance's timing (hip half the stance's travel behind the"
            " contact, vertical velocity from the flight before); objective: the trunk's vertical specific force, the"
            " vertical impulse balance over the step, zero horizontal impulse, zero force at toe-off, no pulling force."
            " Stances are the force's (detection is scored in the generalisation section)."
        ),
        "- KSAA's contact (Hunt-Crossley stiffness and damping) comes from an intermediate fit (contact free) and is "
        "then kept: each runner is refitted and scored with the median of the other five runners' (leave one runner "
        "out): "
        + ", ".join(f"{r} {h.stiffness:.3g} N/m^1.5 / {h.damping_spm:.2f} s/m" for r, h in res["contacts"].items())
        + ".",
        "",
    ]
    if res.get("skipped"):
        lines += ["- Left out (joint centres impossible): " + "; ".join(res["skipped"]) + ".", ""]
    lines += [
        "| model | input | speed (m/s) | stances | RMSD (BW) | paper RMSD (BW) | peak difference | stance covered |",
        "|---|---|---|---|---|---|---|---|",
    ]
    by_key = {i: c for i, c in enumerate(cases)}
    summary: dict[tuple[str, str], list[float]] = {}
    for model in MODELS:
        for source in ("markers", "trunk"):
            rows = [r for r in results if r["model"] == model and r["source"] == source]
            if not rows:
                continue
            for speed in speeds:
                rs = [r for r in rows if by_key[r["key"]].speed_mps == speed]
                ok = [r for r in rs if r["ok"]]
                if not rs:
                    continue
                rm = np.array([r["rmsd"] for r in ok]) if ok else np.array([math.nan])
                pk = np.array([r["peak"] for r in ok]) if ok else np.array([math.nan])
                cov = np.array([r["covered"] for r in ok]) if ok else np.array([math.nan])
                summary.setdefault((model, source), []).append(float(np.median(rm)))
                paper = f"{PAPER_SM_BY_SPEED[int(speed)]:.2f}" if model == "sm" else PAPER_RMSD[model]
                q1, q3 = np.percentile(rm, [25, 75]) if ok else (math.nan, math.nan)
                p1, p3 = np.percentile(pk, [25, 75]) if ok else (math.nan, math.nan)
                fails = len(rs) - len(ok)
                lines.append(
                    f"| {model.upper()} | {source} | {speed:.0f} | {len(ok)}"
                    + (f" ({fails} failed)" if fails else "")
                    + f" | {_fmt(float(np.median(rm)))} [{_fmt(q1)}, {_fmt(q3)}] |"
                    f" {paper if source == 'markers' else '-'} | {_fmt(float(np.median(pk)), 1)} % [{_fmt(p1, 1)},"
                    f" {_fmt(p3, 1)}] | {_fmt(float(np.min(cov)) * 100, 0)}-{_fmt(float(np.max(cov)) * 100, 0)} % |"
                )
    lines += [
        "",
        "Paper: peak vertical GRF underestimated by 13.7-41.9 % across its models.",
        "",
        "### Against the paper",
        "",
    ]
    for model in MODELS:
        m = summary.get((model, "markers"))
        if not m:
            continue
        if model == "sm":
            verdict = ", ".join(f"{v:.2f} vs {PAPER_SM_BY_SPEED[int(sp)]:.2f}" for v, sp in zip(m, speeds))
            lines.append(f"- SM (markers), median RMSD by speed against the paper's: {verdict} BW.")
            continue
        low, high = (float(x) for x in PAPER_RMSD[model].split("-"))
        below = [f"{sp:.0f}" for v, sp in zip(m, speeds) if v < low]
        inside = [f"{sp:.0f}" for v, sp in zip(m, speeds) if low <= v <= high]
        above = [f"{sp:.0f}" for v, sp in zip(m, speeds) if v > high]
        parts = [
            f"below the paper's whole range at {', '.join(below)} m/s" if below else "",
            f"inside it at {', '.join(inside)} m/s" if inside else "",
            f"above it at {', '.join(above)} m/s" if above else "",
        ]
        lines.append(
            f"- {model.upper()} (markers): median RMSD {', '.join(f'{v:.2f}' for v in m)} BW at "
            f"{', '.join(f'{sp:.0f}' for sp in speeds)} m/s against the paper's {PAPER_RMSD[model]} BW: "
            + "; ".join(x for x in parts if x)
            + "."
        )
    notes = []
    for model in ("ks", "ksas", "ksaa"):
        m, t = summary.get((model, "markers")), summary.get((model, "trunk"))
        if m and t:
            notes.append(f"{model.upper()} {np.mean(t):.2f} BW against {np.mean(m):.2f} BW from markers")
    if notes:
        lines.append("- Trunk IMU alone (mean over speeds of the median RMSD): " + "; ".join(notes) + ".")
    lines += [
        (
            "- Coverage: every model is simulated over the whole contact, touch-down to toe-off (the paper's KS covered"
            ' about the middle 60 %); the table\'s "stance covered" is the share reached before a simulation collapsed'
            " (the hip below a fifth of the leg length), zero force after."
        ),
        (
            "- Why the segmented models fall behind SM as the speed rises (peaks underestimated by a third or more at "
            "4-5 m/s): the chain is pinned at the mean centre of pressure with the markers' touch-down angles and "
            "angular velocities, but at touch-down the foot is still moving (the ankle 2-3 m/s forward in the belt "
            "frame at 5 m/s), which a pinned rigid foot cannot do; the fit (trust-region least squares from that "
            "start, 30 evaluations) stays near it, and the hip trajectory at 100-120 Hz with a 12 Hz low-pass "
            "carries little of the first 50 ms. SM has no foot to misplace. KSAA's free Hunt-Crossley foot, light "
            "(Dempster: 1.45 % of body mass) on a stiff ground, can bounce at touch-down (a simulation from a foot at "
            "rest on the ground shows 2 BW spikes of a few ms, `test_segmented_legs.py`)."
        ),
        (
            "- Not tuned on the scores: the objective's weights (hip position 1 cm, acceleration 2 m/s^2) and bounds "
            "were set before the runs; only KSAA's contact is fitted across stances, and held out as above. One option "
            "was tried on these stances and left off: a penalty on a pulling ground (negative force, 1 BW worth 20 cm) "
            "made KS and KSAS worse (KS's peaks -100 % at 4-5 m/s: the fit traded the pull for a force near zero) and "
            "KSAA mixed (`fit_markers(pull_weight=...)`)."
        ),
    ]
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hamner", type=Path, required=True)
    parser.add_argument("--out", type=Path, default=None, help="markdown file whose segmented_legs section is replaced")
    parser.add_argument("--per-trial", type=int, default=2, help="stances per trial (alternating feet)")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--runners", default="", help="comma-separated subset (default: all)")
    args = parser.parse_args(argv)
    skipped: list[str] = []
    try:
        cases = load_cases(args.hamner, args.per_trial, skipped)
    except (RunningLoadError, OSError) as exc:
        print(f"segmented_legs: {exc}", file=sys.stderr)
        return 3
    if args.runners:
        cases = [c for c in cases if c.runner in args.runners.split(",")]
    if not cases:
        print("segmented_legs: no stance to fit", file=sys.stderr)
        return 3
    for line in skipped:
        print(f"left out: {line}", file=sys.stderr)
    res = run(cases, args.jobs, log=lambda m: print(m, file=sys.stderr))
    res["skipped"] = skipped
    text = render(res, args.per_trial)
    if args.out:
        replace_section(args.out, "segmented_legs", text, figures(res))
        with open(timings_path(args.out), "a") as fh:  # times change from run to run: kept out of the report
            fh.write(
                f"segmented_legs: {res['elapsed_s']:.0f} s for {len(cases)} stances; median fit per stance: "
                + ", ".join(f"{m} {src} {t:.2f} s" for (m, src), t in fit_times(res).items())
                + "\n"
            )
    else:
        print(text)
    return 0 if any(r["ok"] for r in res["results"]) else 1


if __name__ == "__main__":
    sys.exit(main())
