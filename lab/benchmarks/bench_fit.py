"""Per-step fit time: the default model against a plain re-implementation of the paper's method.

Both run in this process on the same stances of the shared recordings, one after the other, and
the script prints their times and ratio (never asserted: this machine is shared and noisy).

The plain method, as the paper describes it: RK45 (``scipy.integrate.solve_ivp``) for every
evaluation, the eight parameters (p1, v1, p2, v2, lam, w1^2, w2^2, zeta) from one start, the trunk
acceleration's squared error minimised by ``scipy.optimize.least_squares`` with finite differences.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
import time
from pathlib import Path

import numpy as np
import scipy.integrate
import scipy.optimize

from running_load import compiled
from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from lab.datasets.alcantara import load_trials
from running_load.model import MsdBounds, make_model
from running_load.model.msd import state_matrix
from running_load.evaluation import reference_stances


def plain_paper_fit(t: np.ndarray, f_vertical: np.ndarray) -> scipy.optimize.OptimizeResult:
    """The paper's fit, re-implemented plainly (RK45 per evaluation, one start, 8 parameters)."""
    a1_meas = G - f_vertical
    lo, hi = MsdBounds().arrays()

    def a1_model(p: np.ndarray) -> np.ndarray:
        x0, theta = p[:4], p[4:]
        a = state_matrix(theta)
        b = np.array([0.0, G, 0.0, G])
        sol = scipy.integrate.solve_ivp(lambda _t, x: a @ x + b, (0.0, t[-1]), x0, t_eval=t, method="RK45")
        y = sol.y if sol.y.shape[1] == len(t) else np.full((4, len(t)), 1e3)
        return -theta[1] * (y[0] - y[2]) + G

    p0 = np.array([0.0, 1.0, 0.0, 1.0, 5.0, 300.0, 8000.0, 0.3])
    bounds = (np.r_[[-np.inf] * 4, lo], np.r_[[np.inf] * 4, hi])
    return scipy.optimize.least_squares(lambda p: a1_model(p) - a1_meas, p0, bounds=bounds, x_scale="jac")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("../shared/data/alcantara2022_sacral_accel_grf"))
    parser.add_argument("--plain-stances", type=int, default=8, help="stances for the slow plain method")
    args = parser.parse_args()
    trials = load_trials(args.data)
    stances = [rs for tr in trials for rs in reference_stances(tr)]
    model = make_model("msd")
    model.estimate(stances[0].stance)  # warm the grid cache and load the kernels, as a running node has them
    # the compiled and the plain (reference) path on each stance, one after the other: the ratio
    # holds however loaded the machine is
    times, plain_path = [], []
    for rs in stances:
        t0 = time.perf_counter()
        model.estimate(rs.stance)
        times.append(time.perf_counter() - t0)
        if compiled.ENABLED:
            compiled.ENABLED = False
            t0 = time.perf_counter()
            model.estimate(rs.stance)
            plain_path.append(time.perf_counter() - t0)
            compiled.ENABLED = True
    times_ms = np.array(times) * 1e3
    print(f"default model (msd:constrained), {len(stances)} stances, one core:")
    print(
        f"  per step: median {np.median(times_ms):.2f} ms, p95 {np.percentile(times_ms, 95):.2f} ms, "
        f"p99 {np.percentile(times_ms, 99):.2f} ms"
        + ("" if compiled.ENABLED else " (RUNNING_LOAD_COMPILED=0: plain path)")
    )
    if plain_path:
        plain_ms = np.array(plain_path) * 1e3
        print(
            f"  plain numpy path (RUNNING_LOAD_COMPILED=0) on the same stances: median {np.median(plain_ms):.2f} ms,"
            f" p99 {np.percentile(plain_ms, 99):.2f} ms; compiled / plain median"
            f" {np.median(times_ms) / np.median(plain_ms):.2f}"
        )
    if compiled.ENABLED:
        # where a fit's time goes, for the figure the issue asks (<= 1 ms median)
        prof = cProfile.Profile()
        prof.enable()
        for rs in stances[::4]:
            model.estimate(rs.stance)
        prof.disable()
        stats = pstats.Stats(prof).stats  # type: ignore[attr-defined]
        total = max(v[3] for v in stats.values())
        shares = {
            "local search (_Objective.search)": ("fitting.py", "search"),
            "  of which the compiled MINPACK lmder with its evaluations (one call a start)": (
                "lm_kernels.py",
                "lm_search",
            ),
            "  of which points evaluated on the plain path (ill-conditioned modes)": (
                "fitting.py",
                "_plain_evaluation",
            ),
            "global stage (grid scoring)": ("fitting.py", "_global_stage"),
            "  of which the compiled grid kernel": ("msd_kernels.py", "grid_costs"),
            "final initial state and result (_finish)": ("fitting.py", "_finish"),
            "  of which the compiled result kernel (the initial state, its hinged re-solve, the curves)": (
                "lm_kernels.py",
                "final_state",
            ),
            "preprocessing (checks, resampling, zero-phase filter)": ("base.py", "prepare"),
        }
        cum = {
            k: sum(v[3] for (f, _, fn), v in stats.items() if f.endswith(file) and fn == func)
            for k, (file, func) in shares.items()
        }
        print("  share of a profiled fit's time:")
        for label, value in cum.items():
            print(f"    {label}: {100 * value / total:.0f} %")

    step = max(1, len(stances) // args.plain_stances)
    subset = stances[::step][: args.plain_stances]
    plain, ours = [], []
    for rs in subset:
        prep = model.preprocessing.prepare(rs.stance)
        t0 = time.perf_counter()
        plain_paper_fit(prep.t_s, prep.f_vertical_mps2)
        plain.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        model.estimate(rs.stance)
        ours.append(time.perf_counter() - t0)
    plain_ms, ours_ms = np.median(plain) * 1e3, np.median(ours) * 1e3
    print(f"plain paper method (RK45 per evaluation, 8 parameters, one start), same {len(subset)} stances:")
    print(f"  per step: median {plain_ms:.0f} ms; default model on the same stances {ours_ms:.2f} ms")
    print(f"  ratio plain / default: {plain_ms / ours_ms:.0f}x (target >= 1000x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
