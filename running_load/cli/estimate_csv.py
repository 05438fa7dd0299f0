"""Estimate each step's load from a CSV recording (``time_s, acc_x, acc_y, acc_z[, force_z]``).

Runs the same detector and model as the live nodes, prints one line per step and a summary, and,
when the CSV carries a reference force (``force_z``, N), compares against it.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence

import numpy as np

from running_load import stop_if_ctrl_c_was_lost
from running_load.cli.args import add_mounting_options, axis_values_joined, mounting_overrides
from running_load.pipeline.config import check_body_mass
from running_load.errors import DataFormatError, SettingsError
from running_load.io.csv_recording import read_csv_recording
from running_load.evaluation import match_reference
from running_load.model import MODEL_NAMES, make_model
from running_load.offline.reprocess import implausible_steps, refusal
from running_load.pipeline.steps import PLAUSIBLE, StepPipeline, StepResult, fit_flag_text
from running_load.segmentation import DetectorSettings, StanceDetector
from running_load.signal.stance import StanceFlag

EXIT_OK, EXIT_USAGE, EXIT_DATA = 0, 2, 3


def _line(k: int, r: StepResult) -> str:
    st = r.stance
    if r.features is None:
        return f"{k:4d} {st.touchdown_s:8.3f}  no estimate: {r.error}"
    f = r.features

    def num(value: float, width: int, spec: str) -> str:
        return f"{value:{width}{spec}}" if np.isfinite(value) else "n/a".rjust(width)

    return (
        f"{k:4d} {st.touchdown_s:8.3f} {num(f.contact_time_s * 1e3, 7, '.0f')} {num(f.step_time_s * 1e3, 7, '.0f')} "
        f"{num(f.impact_peak_bw, 6, '.2f')} {num(f.active_peak_bw, 6, '.2f')} {num(f.active_peak_n, 8, '.0f')} "
        f"{num(f.impulse_bws, 7, '.3f')} {num(f.loading_rate_avg_bwps, 7, '.1f')} "
        f"{_range(r, 'contact_time_s', 1e3, '.0f', 9)} {_range(r, 'active_peak_bw', 1.0, '.2f', 9)}"
        + ("  implausible (flag 64)" if r.flags & StanceFlag.IMPLAUSIBLE else "")
    )


def _range(r: StepResult, feature: str, scale: float, spec: str, width: int) -> str:
    """The step's 95 % interval of a feature as ``lo-hi`` (n/a without one)."""
    m = r.metrics
    lo, hi = (getattr(m, f"{feature}_ci95_{end}", math.nan) * scale for end in ("lo", "hi")) if m else (math.nan,) * 2
    return f"{lo:{spec}}-{hi:{spec}}".rjust(width) if math.isfinite(lo) and math.isfinite(hi) else "n/a".rjust(width)


def fits_failed_text(results: list[StepResult]) -> str:
    """Flag 16 (FIT_FAILED) on the steps, in words (:func:`~running_load.pipeline.steps.fit_flag_text`)."""
    failed = [r for r in results if r.flags & StanceFlag.FIT_FAILED]
    return fit_flag_text(len(results), len(failed), sum(r.features is None for r in failed))


def _limits_text() -> str:
    return ", ".join(f"{k} [{lo:g}, {hi:g}]" for k, (lo, hi) in PLAUSIBLE.items())


def main(argv: Sequence[str] | None = None) -> int:
    stop_if_ctrl_c_was_lost()  # a Ctrl-C a library dropped while this module's imports loaded stops it here
    parser = argparse.ArgumentParser(prog="estimate_csv", description=__doc__.splitlines()[0])
    parser.add_argument("csv", help="the recording")
    parser.add_argument(
        "--body-mass-kg",
        type=float,
        default=None,
        help="the runner's mass (kg, 20-300) for newtons; absent or 0: N/kg and BW only",
    )
    parser.add_argument("--model", choices=MODEL_NAMES, default="msd")
    parser.add_argument("--objective", choices=("constrained", "seed"), default="constrained")
    add_mounting_options(parser)
    args = parser.parse_args(axis_values_joined(sys.argv[1:] if argv is None else argv))
    try:
        args.body_mass_kg = check_body_mass(args.body_mass_kg)
    except SettingsError as exc:
        print(f"error: --body-mass-kg: {exc}", file=sys.stderr)
        return EXIT_USAGE
    try:
        rec = read_csv_recording(args.csv)
        model = make_model(args.model, **({"objective": args.objective} if args.model == "msd" else {}))
        detector = StanceDetector(DetectorSettings(**mounting_overrides(args)))
    except (DataFormatError, SettingsError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_DATA
    for line_no, why in rec.bad_rows:
        print(f"warning: line {line_no} left out: {why}", file=sys.stderr)
    pipe = StepPipeline(detector, model, args.body_mass_kg)
    print(f"{args.csv}: {len(rec.t_s)} samples, {rec.t_s[-1] - rec.t_s[0]:.2f} s, model {model.name}")
    print("step  touch-down contact    step impact active   active impulse    LR  contact  active   (95 %)")
    print("         (s)      (ms)    (ms)   (BW)   (BW)      (N)   (BW s) (BW/s)     (ms)     (BW)")
    results: list[StepResult] = []
    for k0 in range(0, len(rec.t_s), 250):  # stream in chunks, as a live sensor does
        for r in pipe.push_many(rec.t_s[k0 : k0 + 250], rec.accel_mps2[k0 : k0 + 250]):
            results.append(r)
            print(_line(len(results), r), flush=True)
    unfinished = pipe.end()  # as a live node: the recording's end completes no stance
    _summary(results, detector, rec, args.body_mass_kg, unfinished)
    why = refusal(
        detector.counters.as_dict(),
        len(results),
        sum(r.features is not None for r in results),
        next((r.error for r in results if r.error), ""),
        detector.status.warmed_up,
        detector.settings.warmup_s,
        detector.stream_hint(),
    ) or implausible_steps([r.stance.contact_time_s for r in results if r.features is not None], detector.stream_hint())
    if why:
        print(f"error: {args.csv}: {why}", file=sys.stderr)
        return EXIT_DATA
    return EXIT_OK


def _summary(
    results: list[StepResult], detector: StanceDetector, rec, body_mass_kg: float | None, unfinished: int = 0
) -> None:
    estimated = [r for r in results if r.features is not None]
    ok = [r for r in estimated if not r.flags & StanceFlag.IMPLAUSIBLE]
    st = detector.status
    print(f"\nsummary: {len(results)} steps; {fits_failed_text(results)}")
    if len(ok) < len(estimated):
        print(
            f"  {len(estimated) - len(ok)} step(s) flagged implausible (flag 64: a feature outside {_limits_text()}),"
            " left out of the means"
        )
    if unfinished:
        print(
            f"  {unfinished} stance(s) cut off by the end of the recording, not estimated (a live node would not see"
            " them end)"
        )
    if st.warmed_up:
        print(
            f"  units {st.units} (converted: {st.units_converted}), rate {st.rate_hz:.0f} Hz, "
            f"tilt {st.tilt_deg:.1f} deg, upside down: {st.upside_down}"
        )
    else:
        print(
            "  units, rate and tilt not known: the stream ended within the detector's warm-up"
            f" ({detector.settings.warmup_s:g} s)"
        )
    dropped = {
        k: v
        for k, v in detector.counters.as_dict().items()
        if v and k.startswith(("dropped", "stances_r", "stances_a", "gaps", "time"))
    }
    print("  counters: " + (", ".join(f"{k} {v}" for k, v in dropped.items()) if dropped else "nothing dropped"))
    if not ok:
        return
    feats = [r.features for r in ok]
    steps = [f.step_time_s for f in feats if np.isfinite(f.step_time_s)]
    print(
        f"  cadence {60 / np.median(steps):.0f} steps/min, contact"
        f" {np.mean([f.contact_time_s for f in feats]) * 1e3:.0f} ms, active peak"
        f" {np.mean([f.active_peak_bw for f in feats]):.2f} BW, impulse {np.mean([f.impulse_bws for f in feats]):.3f}"
        " BW s"
    )
    if rec.force_n is not None and body_mass_kg:
        matched = match_reference([r.stance.touchdown_s for r in ok], rec.t_s, rec.force_n, body_mass_kg)
        rmse = matched.score("csv", [r.estimate for r in ok]).rmse_bw
        print(
            f"  against the reference force: {len(rmse)} of {len(matched.contacts)} reference stances matched, "
            f"stance RMSE median {np.median(rmse):.3f} BW"
            if rmse
            else "  no stance matched the reference force"
        )


if __name__ == "__main__":
    sys.exit(main())
