"""reprocess_bag speed on a generated 10-minute 500 Hz IMU bag (300 000 messages), end to end.

Prints the real-time factor of the whole run (read, detect, fit, write the output bag, CSV and
report) with the compiled kernels and the fits in a second process (the default), the same in one
process, and on the plain path, one after the other, then as a command (the interpreter's start
and imports included), and, measured in
the same run on the same messages, each I/O stage against the message-by-message way it replaced:
reading (rosbags' iteration against the chunk reader), Imu decoding (rosbags' deserialisation, the
per-message fast path, the chunk decoder), output writes (rosbags' ``write`` one by one, the
``mcap`` library's writer, the batched writes), and the stance detector alone (its compiled kernel
against its scalar path, per sample, stance completions apart); then where the time of a profiled
2-minute run goes.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer

from running_load import compiled
from running_load.cli import reprocess_bag
from running_load.io.bags import IMU_TYPE, TYPESTORE, bag_reader, fast_messages, write_messages, write_recording_bag
from running_load.messages.imu_cdr import decode_imu, decode_imu_batch
from running_load.offline.reprocess import IMU_CHUNK
from running_load.segmentation import DetectorSettings, StanceDetector
from running_load.signal.synthetic import running_stream


def _write_rosbags(path: Path, raws: list[bytes]) -> None:
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    conn = writer.add_connection("imu", IMU_TYPE, typestore=TYPESTORE)
    for k, raw in enumerate(raws):
        writer.write(conn, 1_700_000_000_000_000_000 + 2_000_000 * k, raw)
    writer.close()


def _write_batched(path: Path, raws: list[bytes]) -> None:
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    conn = writer.add_connection("imu", IMU_TYPE, typestore=TYPESTORE)
    for i in range(0, len(raws), IMU_CHUNK):
        write_messages(
            writer,
            [
                (conn, 1_700_000_000_000_000_000 + 2_000_000 * k, raws[k])
                for k in range(i, min(i + IMU_CHUNK, len(raws)))
            ],
        )
    writer.close()


def _write_mcap(path: Path, raws: list[bytes]) -> None:
    with open(path.with_suffix(".mcap"), "wb") as fh:
        writer = McapWriter(fh, compression=CompressionType.NONE, chunk_size=2**20)
        writer.start(profile="ros2", library="bench")
        schema = writer.register_schema(IMU_TYPE, "ros2msg", b"")
        channel = writer.register_channel("imu", "cdr", schema, {})
        for k, raw in enumerate(raws):
            ns = 1_700_000_000_000_000_000 + 2_000_000 * k
            writer.add_message(channel, ns, raw, ns, k)
        writer.finish()


def _detector_per_sample(t: np.ndarray, acc: np.ndarray) -> None:
    """The detector alone on the recording, in chunks and sample by sample: its per-sample part and its completions."""
    spent = [0.0]
    complete = StanceDetector._complete

    def timed(self: StanceDetector, *args: float) -> object:
        t0 = time.perf_counter()
        try:
            return complete(self, *args)
        finally:
            spent[0] += time.perf_counter() - t0

    StanceDetector._complete = timed  # type: ignore[method-assign]
    try:
        StanceDetector().push_many(t[:5000], acc[:5000])  # the kernel loaded (numba's cache) before the clock
        rows = list(zip(t.tolist(), [tuple(a) for a in acc.tolist()]))
        for feed in ("push_many (chunks of 1000)", "push (one sample a call)"):
            det = StanceDetector(DetectorSettings())
            spent[0] = 0.0
            t0 = time.perf_counter()
            n = 0
            if feed.startswith("push_many"):
                for k in range(0, len(t), 1000):
                    n += len(det.push_many(t[k : k + 1000], acc[k : k + 1000]))
            else:
                for tk, ak in rows:
                    n += len(det.push(tk, ak))
            wall = time.perf_counter() - t0
            print(
                f"detector, {feed}: {wall:.2f} s for {len(t)} samples, {n} stances; per-sample part "
                f"{wall - spent[0]:.2f} s ({(wall - spent[0]) / len(t) * 1e6:.1f} us a sample), "
                f"stance completions {spent[0]:.2f} s ({spent[0] / max(n, 1) * 1e3:.2f} ms a stance)"
            )
    finally:
        StanceDetector._complete = complete  # type: ignore[method-assign]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_reprocess_"))
    try:
        s = running_stream(duration_s=args.minutes * 60, start_s=1_700_000_000.0, seed=3)
        bag = tmp / "long"
        t0 = time.perf_counter()
        n = write_recording_bag(bag, s.t_s, s.accel_mps2)
        print(f"generated {n} Imu messages ({args.minutes:.0f} min at 500 Hz) in {time.perf_counter() - t0:.1f} s")
        # reading the whole bag: rosbags' message iteration against the chunk reader (what reprocess uses)
        rates = {}
        with bag_reader(bag) as reader:
            for label in ("rosbags messages()", "chunk reader"):
                t0 = time.perf_counter()
                source = reader.messages() if label.startswith("rosbags") else fast_messages(reader, reader.connections)
                count = sum(1 for _ in source)
                rates[label] = count / (time.perf_counter() - t0)
        print(
            "reading: "
            + ", ".join(f"{k} {v:,.0f} msg/s" for k, v in rates.items())
            + f"; chunk reader / rosbags {rates['chunk reader'] / rates['rosbags messages()']:.1f}x"
        )
        with AnyReader([bag], default_typestore=TYPESTORE) as reader:
            raws = [bytes(raw) for _, _, raw in reader.messages()][:50_000]
        rates = {}
        t0 = time.perf_counter()
        for raw in raws:
            TYPESTORE.deserialize_cdr(raw, IMU_TYPE)
        rates["rosbags deserialize_cdr"] = len(raws) / (time.perf_counter() - t0)
        t0 = time.perf_counter()
        for raw in raws:
            decode_imu(raw, TYPESTORE)
        rates["fast CDR path, per message"] = len(raws) / (time.perf_counter() - t0)
        t0 = time.perf_counter()
        for i in range(0, len(raws), IMU_CHUNK):
            decode_imu_batch(raws[i : i + IMU_CHUNK])
        rates[f"chunks of {IMU_CHUNK}"] = len(raws) / (time.perf_counter() - t0)
        base = rates["fast CDR path, per message"]
        print("Imu decoding: " + ", ".join(f"{k} {v:,.0f} msg/s ({v / base:.2g}x)" for k, v in rates.items()))
        _detector_per_sample(s.t_s, s.accel_mps2)
        # the output bag's writer: rosbags' one by one, the mcap library's, and the batched writes (what
        # reprocess_bag uses), the same raw messages into an uncompressed MCAP file, side by side
        rates = {}
        for label, write in (
            ("rosbags write()", _write_rosbags),
            ("mcap library Writer", _write_mcap),
            ("batched", _write_batched),
        ):
            t0 = time.perf_counter()
            write(tmp / label.replace(" ", "_").replace("()", ""), raws)
            rates[label] = len(raws) / (time.perf_counter() - t0)
        print(
            "output bag writes: "
            + ", ".join(f"{k} {v:,.0f} msg/s" for k, v in rates.items())
            + f"; batched / rosbags write() {rates['batched'] / rates['rosbags write()']:.1f}x"
        )
        # the compiled kernels (as installed) with the fits in a second process (the default on a
        # machine with two or more CPUs) and the same in one process, alternating, twice each, after
        # a warm-up run of each on a 2-minute bag (matplotlib's import and the fit kernels' cache
        # load are once per process: "as a command" below has them); then the plain path
        # (RUNNING_LOAD_COMPILED=0); the ratios of one run hold however loaded the machine is
        short = running_stream(duration_s=120.0, start_s=1_700_000_000.0, seed=3)
        write_recording_bag(tmp / "short", short.t_s, short.accel_mps2)
        installed = compiled.ENABLED
        modes = {
            1: "compiled kernels, fits in a second process (default)",
            0: "compiled kernels, one process (--fit-processes 0)",
        }
        if compiled.ENABLED:
            for processes in modes:
                reprocess_bag.main([
                    str(tmp / "short"),
                    "-o",
                    str(tmp / f"warm{processes}"),
                    "--body-mass-kg",
                    "70",
                    "--fit-processes",
                    str(processes),
                ])
        walls: dict[str, list[float]] = {}
        runs = [(modes[p], True, p) for _ in range(2) for p in modes] if compiled.ENABLED else []
        runs.append(("plain path (RUNNING_LOAD_COMPILED=0), one process", False, 0))
        for k, (label, enabled, processes) in enumerate(runs):
            compiled.ENABLED = enabled
            out = tmp / f"out{k}"
            t0 = time.perf_counter()
            rc = reprocess_bag.main(
                [str(bag), "-o", str(out), "--body-mass-kg", "70", "--fit-processes", str(processes)]
            )
            wall = time.perf_counter() - t0
            walls.setdefault(label, []).append(wall)
            steps = sum(1 for _ in open(out / "steps.csv")) - 1
            print(
                f"reprocess_bag end to end, {label}: exit {rc}, {steps} steps, {wall:.1f} s for {args.minutes * 60:.0f}"
                f" s of data: {args.minutes * 60 / wall:.1f}x real time (target >= 100x, goal 300x)"
            )
        compiled.ENABLED = installed
        best = {label: min(w) for label, w in walls.items()}
        for label, wall in best.items():
            print(f"  {label}: the faster of {len(walls[label])} runs {args.minutes * 60 / wall:.1f}x real time")
        if len(best) == 3:
            one, two, plain = (
                best[modes[0]],
                best[modes[1]],
                best["plain path (RUNNING_LOAD_COMPILED=0), one process"],
            )
            print(
                f"  one process / two processes wall time: {one / two:.2f}; plain / compiled (one process each):"
                f" {plain / one:.2f}"
            )
        # as a command: the interpreter's start and the imports (numpy, scipy, numba's cached
        # kernels, rosbags) come on top, once per invocation (several bags share them)
        t0 = time.perf_counter()
        rc = subprocess.run(
            [
                sys.executable,
                "-m",
                "running_load.cli.reprocess_bag",
                str(bag),
                "-o",
                str(tmp / "out_cmd"),
                "--body-mass-kg",
                "70",
            ],
            capture_output=True,
        ).returncode
        wall = time.perf_counter() - t0
        print(
            f"reprocess_bag as a command (interpreter start and imports included): exit {rc}, {wall:.1f} s:"
            f" {args.minutes * 60 / wall:.1f}x real time"
        )
        # where the time goes: the same run under cProfile (slower; the shares are what matter)
        prof = cProfile.Profile()
        prof.enable()
        # in one process: the profiler sees the fits only there
        reprocess_bag.main(
            [str(tmp / "short"), "-o", str(tmp / "out_profiled"), "--body-mass-kg", "70", "--fit-processes", "0"]
        )
        prof.disable()
        stats = pstats.Stats(prof).stats  # type: ignore[attr-defined]
        total = max(v[3] for v in stats.values())

        def cum(file: str, func: str) -> float:
            return sum(v[3] for (f, _, fn), v in stats.items() if f.endswith(file) and fn == func)

        stages = {
            "reading the input bag (chunk reader; rosbags' where it does not apply)": (
                cum("bags.py", "_chunked_runs") + cum("storage_mcap.py", "messages")
            ),
            "Imu decoding (chunks)": cum("offline/reprocess.py", "_decode_chunk"),
            "detector (push_many)": cum("detector.py", "push_many"),
            "  of which the compiled per-sample kernel (kernels.run)": cum("kernels.py", "run"),
            "  of which stance completions (event timing, windows)": cum("detector.py", "_complete"),
            "fits and features (estimate_detected)": cum("pipeline/steps.py", "estimate_detected"),
            "  of which the local search (compiled MINPACK lmder with its evaluations)": cum("fitting.py", "search"),
            "output messages' encoding (step_messages, encode_stance)": (
                cum("pipeline/steps.py", "step_messages") + cum("fast_cdr.py", "encode_stance")
            ),
            "output bag writes (write_messages)": cum("bags.py", "write_messages"),
        }
        own = cum("offline/reprocess.py", "reprocess") - sum(v for k, v in stages.items() if not k.startswith(" "))
        stages["reprocess's own loop (the rest of reprocess)"] = own
        stages["report (plots, summary, CSV close)"] = cum("offline/report.py", "finish")
        print("  share of the time of a profiled 2-minute run (one process):")
        for label, seconds in stages.items():
            print(f"    {label}: {100 * seconds / total:.0f} %")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
