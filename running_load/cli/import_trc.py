"""Turn an OpenSim marker file and its force file into a bag with a virtual trunk IMU and the force.

Writes ``imu`` (sensor_msgs/Imu: specific force and angular velocity in the sensor's frame, x
forward / y left / z up of the segment it is fixed to, and its orientation), ``force_plate`` (total
vertical GRF) and, for a split treadmill, ``force_plate/left`` and ``force_plate/right``
(geometry_msgs/WrenchStamped, ``force.z`` in N). How the IMU is derived from the markers (frame,
low-pass, differentiation) is documented in ``running_load/io/trc.py``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Sequence

import numpy as np

from running_load import stop_if_ctrl_c_was_lost
from running_load.pipeline.config import check_body_mass
from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.errors import DataFormatError, SettingsError
from running_load.io.bags import BagError, ForceSeries, write_lab_bag
from running_load.io.trc import (
    SITE_MARKERS,
    ForceData,
    lab_axes,
    read_mot_grf,
    read_trc,
    site_marker_names,
    vertical_force_axis,
    virtual_imu,
)

EXIT_OK, EXIT_USAGE, EXIT_DATA, EXIT_OUTPUT = 0, 2, 3, 4
#: a force whose mean over the trial is this far from the body weight is reported (treadmill running)
MASS_CHECK_FRACTION = 0.10
# the virtual sensor's noise: specific force from 2x-differentiated markers, orientation from 4 markers
VARIANCES = (0.25, 0.01, 1e-4)  # (m/s^2)^2, (rad/s)^2, rad^2


def _axis_name(unit: np.ndarray) -> str:
    k = int(np.flatnonzero(unit)[0])
    return ("+" if unit[k] > 0 else "-") + "XYZ"[k]


def _negated(force: ForceData) -> ForceData:
    def neg(x: np.ndarray | None) -> np.ndarray | None:
        return None if x is None else -x

    return dataclasses.replace(force, total_n=-force.total_n, right_n=neg(force.right_n), left_n=neg(force.left_n))


def main(argv: Sequence[str] | None = None) -> int:
    stop_if_ctrl_c_was_lost()  # a Ctrl-C a library dropped while this module's imports loaded stops it here
    parser = argparse.ArgumentParser(prog="import_trc", description=__doc__.splitlines()[0])
    parser.add_argument(
        "trc", help="OpenSim marker file (.trc; the lab's up and forward axes are read from the site's markers)"
    )
    parser.add_argument("mot", help="OpenSim force file (_grf.mot, *_ground_force_vy columns, or _vz in a Z-up lab)")
    parser.add_argument("-o", "--output", required=True, help="bag folder to create (must not exist)")
    parser.add_argument("--site", choices=sorted(SITE_MARKERS), default="sacrum", help="where the virtual IMU is worn")
    parser.add_argument(
        "--markers",
        default=None,
        help=(
            "the file's names for the site's markers, comma-separated in this order (without it, common other "
            "names such as R.ASIS, RIAS, RSHO are recognised): "
        )
        + "; ".join(f"{site}: {','.join(names)}" for site, names in SITE_MARKERS.items()),
    )
    parser.add_argument(
        "--body-mass-kg", type=float, default=None,
        help="the runner's mass (kg): checked against the force (default: the force's mean over the trial, said so)",
    )
    parser.add_argument("--cutoff-hz", type=float, default=12.0, help="zero-lag low-pass of the markers (Hz)")
    parser.add_argument("--max-gap-s", type=float, default=0.1, help="longest marker gap filled by interpolation (s)")
    parser.add_argument("--frame-id", default="imu")
    parser.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap")
    parser.add_argument(
        "--start-stamp-s",
        type=float,
        default=1.0,
        help="added to the files' time for the header stamps (a ROS stamp of 0 means unset)",
    )
    args = parser.parse_args(argv)
    try:
        args.body_mass_kg = check_body_mass(args.body_mass_kg)  # None: from the force, below
    except SettingsError as exc:
        print(f"error: --body-mass-kg: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if not (np.isfinite(args.cutoff_hz) and args.cutoff_hz > 0):
        parser.error(f"--cutoff-hz must be > 0, got {args.cutoff_hz}")
    if not (np.isfinite(args.max_gap_s) and args.max_gap_s >= 0):
        parser.error(f"--max-gap-s must be >= 0 (0: no gap filled), got {args.max_gap_s}")
    alias = None
    if args.markers:
        names = [n.strip() for n in args.markers.split(",")]
        std = SITE_MARKERS[args.site]
        if len(names) != len(std):
            parser.error(f"--markers needs {len(std)} names for site {args.site} ({','.join(std)}), got {len(names)}")
        alias = dict(zip(std, names))
    try:
        markers = read_trc(args.trc)
        other_names = {
            std: name
            for std, name in site_marker_names(markers, args.site, alias).items()
            if name != std and not (alias and std in alias) and name in markers.markers
        }
        if other_names:
            print(
                "note: the site's markers by this file's names: "
                + ", ".join(f"{std} = {name}" for std, name in other_names.items()),
                file=sys.stderr,
            )
        # the plate tells which lab axis is vertical (its mean is the body weight), the markers its sign
        up_index = vertical_force_axis(args.mot)
        to_world = lab_axes(markers, args.site, alias, up_index=up_index)
        force = read_mot_grf(args.mot, vertical_axis="xyz"[up_index])
        imu = virtual_imu(
            markers,
            args.site,
            cutoff_hz=args.cutoff_hz,
            max_gap_s=args.max_gap_s,
            marker_names=alias,
            lab_to_world=to_world,
        )
    except DataFormatError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_DATA
    if to_world[2] @ np.array([0.0, 1.0, 0.0]) < 1.0 or to_world[0] @ np.array([1.0, 0.0, 0.0]) < 1.0:
        print(
            f"note: the markers say the lab's up is {_axis_name(to_world[2])} and forward {_axis_name(to_world[0])}"
            " (not OpenSim's +Y, +X)",
            file=sys.stderr,
        )
    if to_world[2][up_index] < 0:
        force = _negated(force)  # the force along the lab's -axis: up is its negative
    if np.mean(force.total_n) < 0:
        # a plate that reports the action on it, not the reaction: the force is read with its sign turned
        print(
            "warning: the vertical force is negative on average (the plate's sign convention): its sign is turned",
            file=sys.stderr,
        )
        force = _negated(force)
    for start, stop in imu.gaps:
        print(
            f"warning: markers missing from {start:.3f} to {stop:.3f} s (longer than {args.max_gap_s} s): left out",
            file=sys.stderr,
        )
    mean_mass = float(np.mean(force.total_n)) / G
    if args.body_mass_kg is None:
        # over whole steps of steady running the mean vertical force is M g (reprocess_bag takes it so too)
        print(f"note: body mass {mean_mass:.1f} kg from the force's mean (--body-mass-kg checks it)", file=sys.stderr)
        args.body_mass_kg = round(mean_mass, 1)
    elif abs(mean_mass - args.body_mass_kg) > MASS_CHECK_FRACTION * args.body_mass_kg:
        print(
            f"warning: the force's mean is {mean_mass:.1f} kg of body weight, not {args.body_mass_kg} kg "
            "(not steady running on the plate, or another mass)",
            file=sys.stderr,
        )
    off = args.start_stamp_s
    forces = [ForceSeries("force_plate", force.t_s + off, force.total_n)]
    if force.left_n is not None and force.right_n is not None:
        forces += [
            ForceSeries("force_plate/left", force.t_s + off, force.left_n),
            ForceSeries("force_plate/right", force.t_s + off, force.right_n),
        ]
    try:
        n = write_lab_bag(
            args.output,
            imu.t_s + off,
            imu.accel_mps2,
            imu.gyro_radps,
            imu.orientation_xyzw,
            forces,
            frame_id=args.frame_id,
            storage=args.storage,
            variances=VARIANCES,
        )
    except BagError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_OUTPUT
    rate = 1.0 / float(np.median(np.diff(imu.t_s)))
    print(
        f"wrote {args.output}: {n} messages; imu ({args.site}, {len(imu.t_s)} samples at {rate:.0f} Hz), "
        + ", ".join(f.topic for f in forces)
        + f"; body mass {args.body_mass_kg} kg (force mean {mean_mass:.1f} kg); stamps = file time + {off} s"
    )
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
