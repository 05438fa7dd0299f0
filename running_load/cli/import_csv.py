"""Turn a wearable CSV export into a rosbag2: ``imu`` (sensor_msgs/Imu) and ``force_plate`` (WrenchStamped).

Columns: ``time_s, acc_x, acc_y, acc_z`` (specific force, gravity included) and an optional
``force_z`` (N) reference; ``force_left_z`` and ``force_right_z`` (each foot's, a split treadmill)
become ``force_plate/left`` and ``force_plate/right``. Bad rows (non-numeric, non-finite, time not
increasing) are reported with their line numbers and left out; more than 1 % of them is an error.
Other columns are named in a warning and left out. Acceleration whose mean is not gravity's size in
the units claimed (a file in g imported as m/s^2, or the reverse) is refused: exit code 3 with the
reason.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

import numpy as np

from running_load import stop_if_ctrl_c_was_lost
from running_load.pipeline.config import check_body_mass
from running_load.errors import DataFormatError, SettingsError
from running_load.io.bags import BagError, ForceSeries, write_lab_bag
from running_load.io.csv_recording import read_csv_recording, units_mismatch

EXIT_OK, EXIT_USAGE, EXIT_DATA, EXIT_OUTPUT = 0, 2, 3, 4


def main(argv: Sequence[str] | None = None) -> int:
    stop_if_ctrl_c_was_lost()  # a Ctrl-C a library dropped while this module's imports loaded stops it here
    parser = argparse.ArgumentParser(
        prog="import_csv", description=__doc__.splitlines()[0], epilog=__doc__.split("\n\n", 1)[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "csv", help="the export: columns time_s, acc_x, acc_y, acc_z[, force_z][, force_left_z, force_right_z]"
    )
    parser.add_argument("-o", "--output", required=True, help="bag folder to create (must not exist)")
    parser.add_argument(
        "--accel-units", choices=("mps2", "g"), default="mps2", help="units of acc_* (converted to m/s^2)"
    )
    parser.add_argument("--frame-id", default="imu", help="the Imu messages' header.frame_id (default: imu)")
    parser.add_argument("--body-mass-kg", type=float, default=None, help="recorded in the summary line only")
    parser.add_argument(
        "--storage", choices=("mcap", "sqlite3"), default="mcap", help="the bag's storage (default: mcap)"
    )
    parser.add_argument(
        "--start-stamp-s",
        type=float,
        default=1.0,
        help=(
            "added to time_s for the header stamps (default 1 s: CSV clocks start at 0, and a ROS stamp of 0 means"
            " unset)"
        ),
    )
    args = parser.parse_args(argv)
    try:
        args.body_mass_kg = check_body_mass(args.body_mass_kg)
    except SettingsError as exc:
        print(f"error: --body-mass-kg: {exc}", file=sys.stderr)
        return EXIT_USAGE
    try:
        rec = read_csv_recording(args.csv, accel_units=args.accel_units)
    except DataFormatError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_DATA
    for line_no, why in rec.bad_rows:
        print(f"warning: {args.csv} line {line_no} left out: {why}", file=sys.stderr)
    if rec.extra_columns:
        print(
            f"warning: {args.csv}: column(s) {', '.join(rec.extra_columns)} not imported (only time_s, acc_x, acc_y,"
            " acc_z, force_z, force_left_z, force_right_z are)",
            file=sys.stderr,
        )
    mismatch = units_mismatch(rec.accel_mps2, args.accel_units)
    if mismatch:
        print(f"error: {args.csv}: {mismatch}", file=sys.stderr)
        return EXIT_DATA
    try:
        t = rec.t_s + args.start_stamp_s
        forces = [] if rec.force_n is None else [ForceSeries("force_plate", t, rec.force_n, args.frame_id)]
        if rec.force_left_n is not None and rec.force_right_n is not None:
            forces += [
                ForceSeries("force_plate/left", t, rec.force_left_n, args.frame_id),
                ForceSeries("force_plate/right", t, rec.force_right_n, args.frame_id),
            ]
        n = write_lab_bag(args.output, t, rec.accel_mps2, forces=forces, frame_id=args.frame_id, storage=args.storage)
    except BagError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_OUTPUT
    rate = 1.0 / float(np.median(np.diff(rec.t_s))) if len(rec.t_s) > 1 else float("nan")
    print(
        f"wrote {args.output}: {n} messages, {len(rec.t_s)} IMU samples at {rate:.0f} Hz"
        + (f", with {', '.join(f.topic for f in forces)}" if forces else "")
        + (f", body mass {args.body_mass_kg} kg" if args.body_mass_kg else "")
        + f"; stamps = time_s + {args.start_stamp_s} s"
    )
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
