"""Reprocess recorded bags with the live pipeline: output bag, per-step CSV, report (and metrics).

The algorithm uses the messages' header stamps (sensor time), never the record time, exactly as
the live nodes do. For each INPUT, OUTPUT holds ``bag/`` (the IMU topic and every output topic of
the nodes, same types, names and stamps), ``steps.csv``, ``report/`` (PNG plots and summary.md) and,
with ``--reference-topic``, ``metrics.json`` (without a body mass, the mass is estimated from the
reference force, and said so). With several inputs OUTPUT is a folder with one such folder per
input. The output is written under a temporary name and renamed when complete; the input is only
read. The bag is streamed: memory does not grow with its length.

Exit codes: 0 done; 2 usage or settings; 3 an input cannot be processed (unreadable, truncated or
empty bag, missing or ambiguous topic, wrong type, a message that does not decode without
--keep-going, no step because its samples or stances were all refused or every fit failed); 4 the
output exists or would overwrite an input; 130/143 interrupted (Ctrl-C / SIGTERM: nothing is left
under OUTPUT). With --keep-going, undecodable messages are skipped and counted, a bag unreadable
past a damaged record keeps what came before, and an MCAP bag whose recorder died (no footer) is
salvaged up to its last complete chunk.

--jobs N runs N inputs at once on this machine; --scheduler ADDRESS runs one task per input on a
Dask distributed cluster (the workers must see the inputs and OUTPUT at the same absolute paths):
a worker lost mid-task has its task run again elsewhere, an input that fails is reported while
the others complete, and the files are those of a serial run. A scheduler that cannot be reached
is a usage error (2).
"""

from __future__ import annotations

import argparse
import concurrent.futures
import os
import shutil
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

EXIT_OK, EXIT_USAGE, EXIT_INPUT, EXIT_OUTPUT = 0, 2, 3, 4


def remove_stale_partials(out: Path) -> None:
    """Remove temporary folders of ``out`` left by runs that were killed (their process is gone).

    SIGTERM and Ctrl-C clean up (the handler below unwinds); SIGKILL cannot, so the next run does.
    """
    for stale in out.parent.glob(f".{out.name}.partial-*"):
        try:
            pid = int(stale.name.rsplit("-", 1)[1])
            os.kill(pid, 0)
        except (ValueError, ProcessLookupError):
            shutil.rmtree(stale, ignore_errors=True)
        except PermissionError:  # alive, someone else's
            continue


#: the exit status of a SIGTERM that arrived (empty: none did)
_terminated: list[int] = []


def _terminate(signum: int, _frame: object) -> None:
    # unwind like Ctrl-C so that every finally runs: the temporary output is removed, OUTPUT never half written
    _terminated.append(128 + signum)
    raise SystemExit(128 + signum)


def _imu_message_count(bag: Path, imu_topic: str | None) -> int | None:
    """The IMU messages the bag's index announces (the progress bar's total), None if it cannot tell."""
    from running_load.io.bags import IMU_TYPE, BagError, bag_topics

    try:
        topics = bag_topics(bag)
    except BagError:
        return None  # a damaged bag: --keep-going may still read it, without a total
    counts = [t.count for t in topics if (t.name == imu_topic if imu_topic else t.msgtype == IMU_TYPE)]
    return sum(counts) or None


def _process_one(job: dict[str, Any]) -> tuple[str, int, str]:
    """Run one input; returns (input, exit code, one-line message)."""
    from running_load import stop_if_ctrl_c_was_lost
    from running_load.pipeline.config import body_mass, detector_settings, load_model, runner_geometry, session_settings
    from running_load.errors import RunningLoadError, SettingsError
    from running_load.io.bags import BagError
    from running_load.offline.reprocess import (
        InputError,
        ReprocessOptions,
        body_mass_from_reference,
        implausible_steps,
        only_warming_up,
        refusal,
        reprocess,
    )
    from running_load.offline.provenance import provenance
    from running_load.offline.report import SessionReport
    from running_load.segmentation.settings import G_CONVERTED

    stop_if_ctrl_c_was_lost()  # the modules are loaded: a Ctrl-C a library dropped while they loaded stops it here
    src, out = Path(job["input"]), Path(job["output"])
    try:
        det = detector_settings(job["detector"])
        model = load_model(job["estimator"])
        mass = body_mass(job["estimator"])
        geometry, session = runner_geometry(job["estimator"]), session_settings(job["estimator"])
    except SettingsError as exc:
        return str(src), EXIT_USAGE, f"error: {exc}"
    mass_note = ""
    if mass is None and job["reference_topic"] is not None:
        # the metrics compare newtons per kilogram: without a mass, take the force plate's
        try:
            mass, n_whole = body_mass_from_reference(src, job["reference_topic"], keep_going=job["keep_going"])
        except (BagError, InputError) as exc:
            return str(src), EXIT_INPUT, f"error: {src}: {exc}"
        mass_note = (
            f"body mass {mass:.1f} kg estimated from {job['reference_topic']} (over {n_whole} whole steps the mean "
            "vertical force is M g; give --body-mass-kg to set it)"
        )
    remove_stale_partials(out)
    tmp_root = out.parent / f".{out.name}.partial-{os.getpid()}"
    shutil.rmtree(tmp_root, ignore_errors=True)
    tmp = tmp_root / out.name
    tmp.mkdir(parents=True)
    bar = None
    if job["progress"]:
        from tqdm import tqdm

        bar = tqdm(
            desc=src.name, unit="msg", unit_scale=True, leave=False, total=_imu_message_count(src, job["imu_topic"])
        )
    report = None
    try:
        # streamed: steps and reference go to the report as they come (memory bounded by time)
        report = SessionReport(
            tmp, mass, job["reference_topic"] is not None, plots=job.get("plots", True), session=session
        )
        report.mass_note = mass_note
        report.progress_bar = bar
        options = ReprocessOptions(
            imu_topic=job["imu_topic"],
            reference_topic=job["reference_topic"],
            storage=job["storage"],
            keep_going=job["keep_going"],
            geometry=geometry,
            fit_processes=job.get("fit_processes", 0),
        )
        report.provenance = provenance(
            src, {"stance_detector": job["detector"], "load_estimator": job["estimator"]}, model.name, mass, mass_note,
            job["imu_topic"] or "(the only Imu topic)", job["reference_topic"],
        )
        result = reprocess(src, tmp / "bag", det, model, mass, options, report)
        report.provenance["input"]["imu_topic"] = result.imu_topic
        report.stream_time(float("inf"))
        if bar is not None:
            bar.update(max(0, result.counters.get("imu_messages", 0) - bar.n))
            bar.refresh()  # drawn full once: tqdm skips a draw within 0.1 s of the last, and a short bag is done sooner
        if not report.n_steps and only_warming_up(result.counters, result.warmed_up):
            # the stream (or what of a damaged bag could be read) ended within the detector's warm-up, nothing
            # refused: nothing was looked for, so nothing is written (a refused stream keeps its report, below)
            return str(src), EXIT_INPUT, f"error: {src}: {refusal(result.counters, 0, 0, '', False, det.warmup_s)}"
        metrics = report.finish(result, model.name, src.name)
        try:
            os.replace(tmp, out)
        except OSError:
            # another run wrote OUTPUT meanwhile (this one checked that it did not exist when it began)
            why = f"output {out} appeared while this run wrote it (another run to the same folder?): left as it is"
            return str(src), EXIT_OUTPUT, f"error: {why}"
    except (BagError, InputError) as exc:
        return str(src), EXIT_INPUT, f"error: {src}: {exc}"
    except RunningLoadError as exc:
        return str(src), EXIT_INPUT, f"error: {src}: {exc}"
    finally:
        if report is not None:
            report.close()
        if bar is not None:
            bar.close()
        shutil.rmtree(tmp_root, ignore_errors=True)
    ok = report.n_steps - report.n_failed
    why = refusal(result.counters, report.n_steps, ok, report.first_error, hint=result.hint) or implausible_steps(
        report.contact_times(), result.hint
    )
    if why:
        return str(src), EXIT_INPUT, f"error: {src}: {why} (report in {out})"
    msg = f"{src}: {ok} steps -> {out}"
    if result.converted_from_g:
        print(f"warning: {src}: {G_CONVERTED}", file=sys.stderr)
    if mass_note:
        msg += f"; {mass_note}"
    if result.counters.get("undecodable_messages"):
        msg += f" ({result.counters['undecodable_messages']} undecodable messages skipped)"
    if result.counters.get("salvaged_truncated_bag"):
        msg += f" (truncated bag: {result.counters['imu_messages']} IMU messages salvaged before the damage)"
    if result.counters.get("read_errors"):
        msg += " (the bag is unreadable past a damaged record: processed what came before)"
    if metrics:
        rmse, f1 = metrics["grf_rmse_bw_median"], metrics["stance_f1"]
        msg += (
            f"; against {job['reference_topic']}: stance RMSE median "
            + (f"{rmse:.3f} BW" if rmse == rmse else "n/a (no stance matched)")
            + f", F1 {f1:.3f}"
        )
    return str(src), EXIT_OK, msg


def main(argv: Sequence[str] | None = None) -> int:
    # first of all: a SIGTERM before this line finds nothing written (the default action is then right)
    on_main = threading.current_thread() is threading.main_thread()
    if on_main:
        signal.signal(signal.SIGTERM, _terminate)
    try:
        return _main(argv)
    except BaseException:
        # a SIGTERM during an import (numpy's, scipy's) can come back as "ImportError: initialization
        # failed" around the handler's SystemExit: the run was terminated all the same
        if _terminated:
            raise SystemExit(_terminated[0]) from None
        raise
    finally:
        # every output is complete or removed now; a SIGTERM from here on would raise inside the
        # interpreter's shutdown (the progress bar's monitor thread is joined there) and end the
        # process with status 1: the default action is right again
        if on_main:
            signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _main(argv: Sequence[str] | None) -> int:
    parser = argparse.ArgumentParser(
        prog="reprocess_bag",
        description=__doc__.splitlines()[0],
        epilog=__doc__.split("\n\n", 1)[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("inputs", nargs="+", type=Path, metavar="INPUT", help="rosbag2 folders (mcap, sqlite3, ...)")
    parser.add_argument("-o", "--output", required=True, type=Path, help="result folder (must not exist)")
    parser.add_argument("--imu-topic", default=None, help="sensor_msgs/Imu topic (default: the only one)")
    parser.add_argument("--reference-topic", default=None, help="geometry_msgs/WrenchStamped force plate, force.z in N")
    parser.add_argument("--params-file", type=Path, default=None, help="the nodes' parameter YAML")
    parser.add_argument("--body-mass-kg", type=float, default=None, help="overrides body_mass_kg of the params file")
    parser.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap")
    parser.add_argument("--jobs", type=int, default=1, help="inputs processed in parallel")
    parser.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help=(
            "a Dask distributed scheduler (tcp://HOST:8786): one task per input on its workers (paths as the workers"
            " see them)"
        ),
    )
    parser.add_argument(
        "--fit-processes",
        type=int,
        default=None,
        metavar="N",
        help=(
            "worker processes that fit ahead while the bag is read (same results; default: 1 on a machine with two or"
            " more CPUs when one input runs at a time, else 0)"
        ),
    )
    parser.add_argument(
        "--keep-going",
        action="store_true",
        help="skip and count messages that do not decode; salvage truncated MCAP bags",
    )
    parser.add_argument(
        "--no-plots", action="store_true", help="write steps.csv, summary.md and metrics.json but no PNG"
    )
    from running_load.cli.args import add_mounting_options, axis_values_joined, mounting_overrides

    add_mounting_options(parser)  # over the parameter file's
    args = parser.parse_args(axis_values_joined(sys.argv[1:] if argv is None else argv))
    from running_load.pipeline.config import read_params_file
    from running_load.errors import SettingsError

    if args.jobs < 1:
        print(f"error: --jobs must be >= 1, got {args.jobs}", file=sys.stderr)
        return EXIT_USAGE
    if args.fit_processes is not None and args.fit_processes < 0:
        print(f"error: --fit-processes must be >= 0, got {args.fit_processes}", file=sys.stderr)
        return EXIT_USAGE
    if args.scheduler is not None and args.jobs != 1:
        print(
            "error: --jobs and --scheduler exclude each other (the cluster's workers set the parallelism)",
            file=sys.stderr,
        )
        return EXIT_USAGE
    try:
        params = (
            read_params_file(args.params_file) if args.params_file else {"stance_detector": {}, "load_estimator": {}}
        )
    except SettingsError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    from running_load.pipeline.config import calibration_warnings, check_body_mass

    if args.body_mass_kg is not None:
        try:
            check_body_mass(args.body_mass_kg)
        except SettingsError as exc:
            print(f"error: --body-mass-kg: {exc}", file=sys.stderr)
            return EXIT_USAGE
        params["load_estimator"]["body_mass_kg"] = float(args.body_mass_kg)
    params["stance_detector"].update(mounting_overrides(args))
    try:
        for warning in calibration_warnings(params["load_estimator"]):
            print(f"warning: {warning}", file=sys.stderr)
    except SettingsError as exc:
        print(f"error: {args.params_file}: {exc}" if args.params_file else f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    out = args.output.resolve()
    for src in args.inputs:
        s = src.resolve()
        if out == s or s in out.parents or out in s.parents:
            print(f"error: output {args.output} would overwrite or sit inside input {src}", file=sys.stderr)
            return EXIT_OUTPUT
    if out.exists():
        print(f"error: output {args.output} exists; refusing to overwrite it", file=sys.stderr)
        return EXIT_OUTPUT
    names = [src.resolve().name for src in args.inputs]
    if len(set(names)) != len(names):
        print(f"error: inputs must have distinct names, got {names}", file=sys.stderr)
        return EXIT_USAGE
    single = len(args.inputs) == 1
    if not single:
        out.mkdir(parents=True)
    cluster = args.scheduler is not None
    fit_processes = args.fit_processes
    if fit_processes is None:  # one input at a time here: the other core fits
        fit_processes = 1 if (os.cpu_count() or 1) >= 2 and not cluster and (args.jobs == 1 or single) else 0
    jobs = [
        {
            # a worker may run in another folder: absolute paths on a cluster
            "input": str(src.resolve() if cluster else src),
            "name": src.resolve().name,
            "output": str(out if single else out / src.resolve().name),
            "detector": params["stance_detector"],
            "estimator": params["load_estimator"],
            "imu_topic": args.imu_topic,
            "reference_topic": args.reference_topic,
            "storage": args.storage,
            "keep_going": args.keep_going,
            "progress": sys.stderr.isatty() and not cluster,  # on a cluster: one bar over the bags
            "plots": not args.no_plots,
            "fit_processes": fit_processes,
        } for src in args.inputs
    ]
    code = EXIT_OK
    if cluster:
        from running_load.cli.cluster import ClusterError, run_on_cluster

        try:
            results = run_on_cluster(args.scheduler, _process_one, jobs, EXIT_INPUT, progress=sys.stderr.isatty())
        except ClusterError as exc:
            if not single:
                out.rmdir()  # the empty folder made above: nothing ran
            print(f"error: {exc}", file=sys.stderr)
            return EXIT_USAGE
    elif args.jobs == 1 or single:
        results = [_process_one(j) for j in jobs]
    else:
        with concurrent.futures.ProcessPoolExecutor(max_workers=args.jobs) as pool:
            results = list(pool.map(_process_one, jobs))
    for _, rc, msg in results:
        print(msg, file=sys.stderr if rc else sys.stdout)
        code = max(code, rc)
    return code


if __name__ == "__main__":
    sys.exit(main())
