"""The live pipeline on a recording: both nodes and a bag replay over DDS (a ``ros2 launch`` stand-in).

Converts the CSV to a bag, starts ``stance_detector`` and ``load_estimator`` as their own
processes with ``config/params.yaml``, replays the bag with ``replay_bag``, prints each step's
loads as the ``step`` messages arrive, then a summary (and, when the CSV has ``force_z``, the
agreement with it). DDS stays on this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``).
Exit codes: 0 when steps came back, 1 when a node did not come up or ended badly or no step came
back (with the nodes' last lines), 2 usage, 3 a CSV it cannot read (one line, as ``estimate_csv``).
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from running_load.cli.args import add_mounting_options, axis_values_joined, mounting_overrides

REPO_CONFIG = Path(__file__).resolve().parents[2] / "config" / "params.yaml"
EXIT_USAGE, EXIT_INPUT = 2, 3
#: how long the nodes may take to come up (s): a first start compiles their kernels (see compile_kernels)
NODES_UP_TIMEOUT_S = 240.0


def _node_cmd(module: str, params_file: Path, overrides: dict[str, str]) -> list[str]:
    cmd = [sys.executable, "-m", module, "--ros-args", "--params-file", str(params_file)]
    for k, v in overrides.items():
        cmd += ["-p", f"{k}:={v}"]
    return cmd


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="live_demo", description=__doc__.splitlines()[0])
    parser.add_argument("csv", type=Path, help="the recording: time_s, acc_x, acc_y, acc_z[, force_z], as import_csv")
    parser.add_argument("--body-mass-kg", type=float, required=True, help="the runner's mass (kg, 20-300)")
    parser.add_argument("--rate", type=float, default=1.0, help="replay speed factor (default 1: real time)")
    parser.add_argument(
        "--params-file", type=Path, default=REPO_CONFIG, help="both nodes' parameter file (default: config/params.yaml)"
    )
    add_mounting_options(parser)
    args = parser.parse_args(axis_values_joined(sys.argv[1:] if argv is None else argv))
    from running_load.pipeline.config import check_body_mass
    from running_load.errors import SettingsError

    try:
        if check_body_mass(args.body_mass_kg) is None:
            raise SettingsError("the demo needs the runner's body mass, got 0")
    except SettingsError as exc:
        print(f"error: --body-mass-kg: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if not 0 < args.rate < 1000:  # replay_bag's range, checked before any node starts
        print(f"error: --rate must be within (0, 1000), got {args.rate}", file=sys.stderr)
        return EXIT_USAGE
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("ROS_DOMAIN_ID", "57")

    from running_load.errors import DataFormatError
    from running_load.io.csv_recording import read_csv_recording

    try:
        rec = read_csv_recording(args.csv)
    except DataFormatError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    # the bag lives as long as the demo: nothing is left in the temporary folder afterwards
    workdir = tempfile.TemporaryDirectory(prefix="running_load_demo_")
    try:
        return _run(args, rec, Path(workdir.name) / "recording")
    finally:
        workdir.cleanup()


def _run(args: argparse.Namespace, rec, bag: Path) -> int:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from running_load.messages.topics import IMU, STANCE, STEP
    from running_load.io.bags import write_recording_bag
    from running_load.nodes.shutdown import EXIT_WATCHDOG_S, exit_watchdog

    start_stamp_s = 1.0  # as import_csv: a ROS stamp of 0 means "unset"
    write_recording_bag(bag, rec.t_s + start_stamp_s, rec.accel_mps2, rec.force_n)
    print(
        f"demo: {args.csv.name} -> {bag} ({len(rec.t_s)} samples, {rec.t_s[-1] - rec.t_s[0]:.1f} s); "
        f"ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']}, discovery {os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE']}"
    )
    procs = {
        "stance_detector": subprocess.Popen(
            _node_cmd(
                "running_load.nodes.stance_detector",
                args.params_file,
                {**mounting_overrides(args), "qos_reliability": "reliable"},
            ),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        ),
        "load_estimator": subprocess.Popen(
            _node_cmd("running_load.nodes.load_estimator", args.params_file, {"body_mass_kg": str(args.body_mass_kg)}),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        ),
    }
    # the nodes' output, read as it comes: their "matched" lines say when a link holds (below)
    output: dict[str, list[str]] = {name: [] for name in procs}
    readers = [threading.Thread(target=_collect, args=(p, output[name]), daemon=True) for name, p in procs.items()]
    for r in readers:
        r.start()
    rclpy.init()
    node = Node("running_load_demo")
    steps: list[dict[str, float]] = []

    def on_step(msg: JointState) -> None:
        d = dict(zip(msg.name, msg.position))
        d["touchdown_s"] = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9 - start_stamp_s
        steps.append(d)
        print(
            f"  step {len(steps):3d}  t={d['touchdown_s']:7.3f} s  contact {d['contact_time_s'] * 1e3:4.0f} ms  "
            + (f"impact {d['impact_peak_bw']:4.2f} BW  " if d.get("has_impact_transient") else "impact  none    ")
            + f"active {d['active_peak_bw']:4.2f} BW ({d['active_peak_n']:5.0f} N)  "
            f"impulse {d['impulse_bws']:.3f} BW s  loading rate {d['loading_rate_avg_bwps']:5.1f} BW/s",
            flush=True,
        )

    step_sub = node.create_subscription(
        JointState, STEP.name, on_step, QoSProfile(depth=STEP.depth, reliability=ReliabilityPolicy.RELIABLE)
    )
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    spinner = threading.Thread(target=ex.spin, daemon=True)
    spinner.start()
    code = 0
    show_logs = False
    try:
        # each node subscribes only after its warm-up: short with the kernels in numba's cache, long
        # on a machine's first start (they compile; `make venv` compiles them ahead)
        started = time.monotonic()
        said = False
        # DDS matches endpoints some time after the graph lists them (seconds on a loaded machine),
        # and a stance sent before the match reaches no one: each link is waited for on both sides
        waiting = {
            "stance_detector": (
                lambda: node.count_subscribers(IMU.name) >= 1
                and _matched(output["stance_detector"], STANCE.name, "subscriber")
            ),
            "load_estimator": (
                lambda: _matched(output["load_estimator"], STANCE.name, "publisher")
                and _matched(output["load_estimator"], STEP.name, "subscriber")
                and step_sub.get_publisher_count() >= 1
            ),
        }
        while time.monotonic() - started < NODES_UP_TIMEOUT_S and not all(up() for up in waiting.values()):
            if any(p.poll() is not None for p in procs.values()):
                break  # a node ended: the loop below says which
            if not said and time.monotonic() - started > 5.0:
                print(
                    "demo: waiting for the nodes (a first start compiles their kernels: up to a minute or two)",
                    flush=True,
                )
                said = True
            time.sleep(0.1)
        ended = {name: p.returncode for name, p in procs.items() if p.poll() is not None}
        missing = [name for name, up in waiting.items() if not up()]
        if ended or missing:
            why = (
                ", ".join(f"{name} exited with {code} before it came up" for name, code in ended.items())
                if ended
                else f"{', '.join(missing)} did not come up within {time.monotonic() - started:.0f} s"
            )
            print(f"error: {why} (the nodes' output follows)", file=sys.stderr)
            code, show_logs = 1, True
            return code
        print(f"demo: nodes up; replaying at {args.rate}x", flush=True)
        t0 = time.monotonic()
        replay = subprocess.run(
            [sys.executable, "-m", "running_load.nodes.replay_bag", str(bag), "--rate", str(args.rate)],
            capture_output=True,
            text=True,
            timeout=600,
        )
        if replay.returncode != 0:
            print(replay.stdout + replay.stderr, file=sys.stderr)
            code = 1
        time.sleep(1.5)  # the last stance is fitted after its toe-off
        wall = time.monotonic() - t0
        _summary(steps, rec, args.body_mass_kg, wall)
        if not steps:
            # a demo that shows nothing has failed, whatever the nodes' exit codes say
            print("error: no step came back from the nodes (their output follows)", file=sys.stderr)
            code, show_logs = 1, True
    finally:
        for name, p in procs.items():
            p.send_signal(signal.SIGINT)
        for name, p in procs.items():
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        for r in readers:
            r.join(timeout=5)
        for name, p in procs.items():
            out = "".join(output[name])
            print(f"demo: {name} exited with {p.returncode}")
            if show_logs and out:
                print(
                    "\n".join(f"  {name}: {line.removeprefix(f'[{name}] ')}" for line in out.splitlines()[-15:]),
                    file=sys.stderr,
                )
            if p.returncode not in (0, -signal.SIGINT):
                code = 1
        ex.shutdown()
        spinner.join(timeout=2)
        # the middleware's teardown can hang holding the interpreter lock (nodes.common): then end with the
        # code regardless (130, the shell's for Ctrl-C, while a Ctrl-C is on its way), the temporary folder left behind
        with exit_watchdog(EXIT_WATCHDOG_S, 130 if sys.exc_info()[0] is KeyboardInterrupt else code):
            node.destroy_node()
            rclpy.try_shutdown()
    return code


def _collect(proc: subprocess.Popen, lines: list[str]) -> None:
    """A node's output lines, as they come (the pipe never fills while the demo runs)."""
    for line in proc.stdout:
        lines.append(line)


def _matched(lines: list[str], topic: str, side: str) -> bool:
    """Whether a node said that its endpoint on ``topic`` matched at least one ``side``."""
    from running_load.nodes.common import said_matched

    return said_matched("".join(list(lines)), topic, side)


def _summary(steps, rec, body_mass_kg: float, wall_s: float) -> None:
    from running_load.constants import MATCH_TOLERANCE_S
    from running_load.evaluation import match_reference
    from running_load.features.loading import compute_features

    print(f"\nsummary: {len(steps)} steps received over DDS in {wall_s:.1f} s")
    kept = [s for s in steps if not int(s.get("flags", 0)) & 64]  # IMPLAUSIBLE: out of the means
    if len(kept) < len(steps):
        print(f"  {len(steps) - len(kept)} step(s) flagged implausible (flag 64), left out of the means")
    steps = kept
    if not steps:
        return
    ct = np.array([s["contact_time_s"] for s in steps])
    st = np.array([s["step_time_s"] for s in steps])
    print(
        f"  means over the steps: cadence {60 / np.nanmedian(st):.0f} steps/min (median), contact"
        f" {np.mean(ct) * 1e3:.0f} ms, active peak {np.mean([s['active_peak_bw'] for s in steps]):.2f} BW, impulse"
        f" {np.mean([s['impulse_bws'] for s in steps]):.3f} BW s, fit"
        f" {np.median([s['fit_time_s'] for s in steps]) * 1e3:.1f} ms (median)"
    )
    if rec.force_n is None:
        return
    matched = match_reference([s["touchdown_s"] for s in steps], rec.t_s, rec.force_n, body_mass_kg)
    ap_err, imp_err, ct_err = [], [], []
    for m in matched.forces:
        s, c = steps[m.detection], m.contact
        ref = compute_features(m.t_s - c.touchdown_s, m.force_per_kg, c.contact_time_s)
        ap_err.append(abs(s["active_peak_bw"] - ref.active_peak_bw) / ref.active_peak_bw * 100)
        imp_err.append(abs(s["impulse_bws"] - ref.impulse_bws) / ref.impulse_bws * 100)
        ct_err.append(abs(s["contact_time_s"] - c.contact_time_s) / c.contact_time_s * 100)
    if ap_err:
        print(
            f"  against the treadmill force ({len(ap_err)} of {len(matched.contacts)} contacts matched "
            f"within {MATCH_TOLERANCE_S * 1e3:.0f} ms): "
            f"active-peak error {np.mean(ap_err):.1f} %, impulse error {np.mean(imp_err):.1f} %, "
            f"contact-time error {np.mean(ct_err):.1f} % (mean absolute)"
        )


if __name__ == "__main__":
    sys.exit(main())
