"""Per-step fit time of the segmented-leg models (ks, ksas, ksaa) beside the default model, and their integrators.

Every model runs in this process on the same stances of the shared recordings (the real sacral
accelerometer, the force's contacts), one model after the other, and the script prints each median
and p95 per step and its ratio to ``msd`` (never asserted: this machine is shared and noisy). The
live budget is the README's: toe-off to step summary under 50 ms, of which the fit is a part. It
also times one batched simulation with the compiled RK4 against ``solve_ivp`` (RK45, rtol 1e-5) on
the same dynamics: the reason the fits use the compiled integrator.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from running_load.evaluation import reference_stances
from lab.datasets.alcantara import load_trials
from running_load.model import make_model
from running_load.model.segmented_legs import (
    LEG_RATIOS,
    SEGMENTS,
    Dynamics,
    HuntCrossley,
    LegChain,
    simulate,
    touchdown_state,
)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("../shared/data/alcantara2022_sacral_accel_grf"))
    parser.add_argument("--stances", type=int, default=12, help="stances per model")
    args = parser.parse_args()
    trials = load_trials(args.data)
    stances = [rs.stance for tr in trials for rs in reference_stances(tr)]
    subset = stances[:: max(1, len(stances) // args.stances)][: args.stances]
    medians = {}
    for name in ("msd", "ks", "ksas", "ksaa"):
        model = make_model(name)
        model.estimate(subset[0])  # compile / warm caches, as a running node would have them
        times = []
        for st in subset:
            t0 = time.perf_counter()
            model.estimate(st)
            times.append(time.perf_counter() - t0)
        ms = np.array(times) * 1e3
        medians[name] = float(np.median(ms))
        print(
            f"{name:5s} per step ({len(subset)} stances): median {np.median(ms):8.1f} ms, p95"
            f" {np.percentile(ms, 95):8.1f} ms, {medians[name] / medians['msd']:6.0f}x msd"
        )
    for model_name, contact in (("ksas", None), ("ksaa", HuntCrossley())):
        lengths = 0.9 * np.array([LEG_RATIOS[n] for n in SEGMENTS[model_name]])
        chain = LegChain.dempster(SEGMENTS[model_name], lengths, 70.0)
        th, w = touchdown_state(model_name, lengths, 3.5, -1.0, 0.25, np.radians(25.0))
        dyn = Dynamics.single(chain, [400.0, 400.0], list(np.diff(th)), None, contact)
        y0 = np.r_[0.0, -0.02, th, 0.0, 0.0, w] if contact is not None else np.r_[th, w]
        t = np.linspace(0.0, 0.25, 26)
        out = {}
        for method in ("rk4", "RK45"):
            simulate(dyn, y0, t, method=method, rtol=1e-5, atol=1e-7)
            t0 = time.perf_counter()
            for _ in range(5):
                simulate(dyn, y0, t, method=method, rtol=1e-5, atol=1e-7)
            out[method] = (time.perf_counter() - t0) / 5 * 1e3
        print(
            f"{model_name} one simulation: compiled RK4 {out['rk4']:.1f} ms, solve_ivp RK45 {out['RK45']:.1f} ms "
            f"({out['RK45'] / out['rk4']:.1f}x)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
