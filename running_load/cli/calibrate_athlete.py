"""Calibrate the load models for one athlete from a force-plate session (trunk IMU + force).

Reads each BAG (any rosbags storage), detects the stances in the IMU topic as the live node does,
pairs them (±20 ms) with the contacts of the reference force (geometry_msgs/WrenchStamped,
force.z in N, 20 N threshold), calibrates the MSD fit (its prior, or fixed dynamics, then its
cut-off and constraint weights where that pays) and the linear_transfer model on them,
cross-validates both (by bag when there are several, else by blocks of consecutive stances) and
writes a load_estimator parameter file that the nodes (--ros-args --params-file) and
reprocess_bag (--params-file) load. The file records its inputs, stance count, date, the fit
settings it changed and the cross-validated figures.

Exit codes: 0 done; 2 usage or settings; 3 an input cannot calibrate (unreadable bag, missing
topic, no force contacts, no overlap, too few stances); 4 the output exists.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path

EXIT_OK, EXIT_USAGE, EXIT_INPUT, EXIT_OUTPUT = 0, 2, 3, 4


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="calibrate_athlete",
        description=__doc__.splitlines()[0],
        epilog=__doc__.split("\n\n", 1)[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("inputs", nargs="+", type=Path, metavar="BAG", help="rosbag2 folders of one athlete")
    parser.add_argument("-o", "--output", required=True, type=Path, help="athlete parameter YAML (must not exist)")
    parser.add_argument("--reference-topic", required=True, help="force plate topic (geometry_msgs/WrenchStamped, N)")
    parser.add_argument("--body-mass-kg", required=True, type=float, help="the athlete's mass (kg)")
    parser.add_argument("--imu-topic", default=None, help="sensor_msgs/Imu topic (default: the only one)")
    parser.add_argument("--params-file", type=Path, default=None, help="starting parameters (detector and estimator)")
    parser.add_argument("--models", default="msd,linear_transfer", help="models to calibrate, comma-separated")
    parser.add_argument(
        "--msd-mode",
        choices=("prior", "fixed"),
        default="prior",
        help="prior: calibrate the per-step fit's prior (default, better on unseen trials); fixed: fix the dynamics",
    )
    parser.add_argument("--cv-folds", type=int, default=3, help="cross-validation folds (0: none)")
    parser.add_argument(
        "--max-evaluations", type=int, default=60, help="MSD search budget (each fits the stances once)"
    )
    parser.add_argument("--max-msd-stances", type=int, default=60, help="stances the MSD search fits per evaluation")
    parser.add_argument(
        "--refine-margin",
        type=float,
        default=0.02,
        help=(
            "keep a changed MSD cut-off or constraint weight only if it lowers the calibration error by more "
            "than this fraction (default 0.02); negative: do not search them"
        ),
    )
    parser.add_argument(
        "--no-timing",
        action="store_true",
        help="keep the detector's touch-down and toe-off offsets (default: fit the athlete's, stored in the file)",
    )
    args = parser.parse_args(argv)

    from running_load import stop_if_ctrl_c_was_lost
    from running_load.calibration import (
        MIN_RHYTHM_SPAN_S,
        CalibrationError,
        CalibrationSettings,
        calibrate,
        calibrate_timing,
        calibration_yaml,
        stances_from_bag,
    )
    from running_load.pipeline.config import check_body_mass, detector_settings, read_params_file
    from running_load.errors import RunningLoadError, SettingsError

    stop_if_ctrl_c_was_lost()  # the modules are loaded: a Ctrl-C a library dropped while they loaded stops it here

    try:
        if check_body_mass(args.body_mass_kg) is None:
            raise SettingsError("a calibration needs the athlete's body mass, got 0")
    except SettingsError as exc:
        print(f"error: --body-mass-kg: {exc}", file=sys.stderr)
        return EXIT_USAGE
    out = args.output.resolve()
    if out.exists():
        print(f"error: output {args.output} exists; refusing to overwrite it", file=sys.stderr)
        return EXIT_OUTPUT
    try:
        params = (
            read_params_file(args.params_file) if args.params_file else {"stance_detector": {}, "load_estimator": {}}
        )
        det = detector_settings(params["stance_detector"])
        settings = CalibrationSettings(
            msd_mode=args.msd_mode,
            cv_folds=args.cv_folds,
            max_evaluations=args.max_evaluations,
            max_msd_stances=args.max_msd_stances,
            refine_margin=None if args.refine_margin < 0 else args.refine_margin,
        )
        models = [m.strip() for m in args.models.split(",") if m.strip()]
    except SettingsError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    base = {k: v for k, v in params["load_estimator"].items() if not k.startswith("calibration_")}
    base["body_mass_kg"] = float(args.body_mass_kg)
    timing = None
    if det.event_method == "free_fall_edges" and not args.no_timing:
        try:
            timing = calibrate_timing(args.inputs, args.reference_topic, args.body_mass_kg, det, args.imu_topic)
        except RunningLoadError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return EXIT_INPUT
        det = timing.settings(det)
        print(
            f"event timing: touch-down {timing.td_shift_s * 1e3:+.1f} ms (spread {timing.td_spread_s * 1e3:.1f}),"
            f" toe-off {timing.to_shift_s * 1e3:+.1f} ms (spread {timing.to_spread_s * 1e3:.1f}) from {timing.n_paired}"
            " stances",
            file=sys.stderr,
        )
        lo, hi = timing.rhythm_range_s
        if timing.to_gain_shift != 0.0:
            print(
                f"toe-off slope against the rhythm: {timing.to_gain_shift * 10:+.1f} ms per 10 ms of step time "
                f"(rhythms {lo:.3f}-{hi:.3f} s)",
                file=sys.stderr,
            )
        elif hi - lo < MIN_RHYTHM_SPAN_S:
            print(
                f"toe-off slope against the rhythm: not fitted (rhythms {lo:.3f}-{hi:.3f} s span less than "
                f"{MIN_RHYTHM_SPAN_S * 1e3:.0f} ms: record several speeds to fit it)",
                file=sys.stderr,
            )
    stances, groups, inputs = [], [], []
    for bag in args.inputs:
        try:
            found, summary = stances_from_bag(bag, args.reference_topic, args.body_mass_kg, det, args.imu_topic)
        except RunningLoadError as exc:
            print(f"error: {bag}: {exc}" if not str(exc).startswith(str(bag)) else f"error: {exc}", file=sys.stderr)
            return EXIT_INPUT
        print(
            f"{bag}: {summary['matched_stances']} of {summary['force_contacts']} force contacts matched a detected"
            " stance",
            file=sys.stderr,
        )
        stances += found
        groups += [str(bag)] * len(found)
        inputs.append(summary)
    try:
        result = calibrate(stances, groups, settings, base, models, log=lambda m: print(m, file=sys.stderr, flush=True))
    except CalibrationError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except SettingsError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    provenance = {"inputs": inputs, "msd_mode": args.msd_mode, "body_mass_kg": args.body_mass_kg}
    if timing is not None:
        provenance["event_timing"] = {
            "td_shift_s": round(timing.td_shift_s, 4),
            "to_shift_s": round(timing.to_shift_s, 4),
            "paired_stances": timing.n_paired,
            "to_gain_shift": round(timing.to_gain_shift, 4),
            "rhythm_range_s": [round(v, 4) if math.isfinite(v) else None for v in timing.rhythm_range_s],
        }
    text = calibration_yaml(result, args.body_mass_kg, provenance, timing, params["stance_detector"])
    tmp = out.with_name(f".{out.name}.partial-{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, out)
    for m, row in result.cv.items():
        print(
            f"cross-validated {m}: median {row['rmse_bw_median']:.3f} BW, active-peak MAPE"
            f" {row['active_peak_mape']:.1f} %",
            file=sys.stderr,
        )
    if result.kept_uncalibrated:
        print(
            "warning: no calibrated model beat the uncalibrated msd on the held-out stances (median stance RMSE and "
            f"active-peak MAPE above): {args.output} keeps the uncalibrated model"
            + (" and the athlete's event timing" if timing is not None else ""),
            file=sys.stderr,
        )
    print(f"{len(stances)} stances -> {args.output} (model {result.chosen_model})")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
