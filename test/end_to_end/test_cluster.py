"""reprocess_bag --scheduler on a real Dask cluster: a `dask scheduler` and two `dask worker` on loopback.

Three running bags and one that cannot be processed, run serially and on the cluster; one worker
is killed while it runs a task. The cluster's outputs equal the serial ones byte for byte
(steps.csv without its wall-time column, metrics.json, session.json), the broken bag is reported while the
others complete, and nothing temporary is left.
"""

from __future__ import annotations

import contextlib
import csv
import io
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from running_load.cli import reprocess_bag
from running_load.io.bags import TYPESTORE, WRENCH_TYPE, atomic_bag_writer, wrench_message, write_recording_bag
from running_load.signal.synthetic import running_stream

distributed = pytest.importorskip("distributed")
BIN = Path(sys.executable).parent
BODY_MASS_KG = 70.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_for(cond, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


@contextlib.contextmanager
def _cluster(tmp_path: Path) -> Iterator[tuple[str, dict[str, subprocess.Popen]]]:
    """A scheduler and two single-threaded workers without nanny (a kill loses the worker), on 127.0.0.1."""
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = dict(os.environ)
    logs = [open(tmp_path / f"dask_{i}.log", "w") for i in range(3)]
    procs: list[subprocess.Popen] = [
        subprocess.Popen(
            [str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
            stdout=logs[0],
            stderr=subprocess.STDOUT,
            env=env,
        )
    ]
    workers: dict[str, subprocess.Popen] = {}
    try:
        for i in (1, 2):
            wport = _free_port()
            p = subprocess.Popen(
                [
                    str(BIN / "dask"),
                    "worker",
                    address,
                    "--host",
                    "127.0.0.1",
                    "--worker-port",
                    str(wport),
                    "--no-nanny",
                    "--nthreads",
                    "1",
                    "--no-dashboard",
                    "--name",
                    f"w{i}",
                ],
                stdout=logs[i],
                stderr=subprocess.STDOUT,
                env=env,
                cwd=tmp_path,  # another folder than the client's
            )
            procs.append(p)
            workers[f"tcp://127.0.0.1:{wport}"] = p
        with distributed.Client(address, timeout="30s") as client:
            client.wait_for_workers(2, timeout=60)
        yield address, workers
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        for fh in logs:
            fh.close()


def _bags(folder: Path) -> list[Path]:
    """Three 25-s running bags with a force plate, and a bag without IMU topic (it fails with exit 3)."""
    bags = []
    for seed in (1, 2, 3):
        s = running_stream(duration_s=25.0, start_s=1_700_000_000.0 + seed, seed=seed)
        bag = folder / f"run{seed}"
        write_recording_bag(bag, s.t_s, s.accel_mps2, force_n=s.grf_per_kg * BODY_MASS_KG)
        bags.append(bag)
    broken = folder / "force_only"
    with atomic_bag_writer(broken) as w:
        conn = w.add_connection("force_plate", WRENCH_TYPE, typestore=TYPESTORE)
        for k in range(10):
            ns = 1_700_000_000_000_000_000 + k * 2_000_000
            w.write(conn, ns, TYPESTORE.serialize_cdr(wrench_message(ns, 700.0, "plate"), WRENCH_TYPE))
    return [*bags, broken]


def _steps_without_wall_time(path: Path) -> str:
    rows = list(csv.reader(path.open(newline="")))
    drop = rows[0].index("fit_time_s")
    out = io.StringIO()
    csv.writer(out).writerows([r[:drop] + r[drop + 1 :] for r in rows])
    return out.getvalue()


@pytest.mark.slow
def test_cluster_run_equals_serial_with_a_lost_worker_and_a_failing_bag(tmp_path: Path, capsys) -> None:
    inputs = tmp_path / "in"
    inputs.mkdir()
    bags = _bags(inputs)
    common = ["--reference-topic", "force_plate", "--body-mass-kg", str(BODY_MASS_KG), "--no-plots"]
    assert reprocess_bag.main([*map(str, bags), "-o", str(tmp_path / "serial"), *common]) == 3
    assert "force_only" in capsys.readouterr().err
    with _cluster(tmp_path) as (address, workers):
        run = subprocess.Popen(
            [
                str(BIN / "reprocess_bag"),
                *map(str, bags),
                "-o",
                str(tmp_path / "cluster"),
                *common,
                "--scheduler",
                address,
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        # kill a worker while it runs a bag: its task must be run again on the other worker
        busy: list[str] = []
        with distributed.Client(address, timeout="30s") as client:

            def running_a_bag() -> bool:
                busy[:] = [
                    w for w, keys in client.processing().items() if any(str(k).startswith("reprocess-") for k in keys)
                ]
                return bool(busy)

            _wait_for(running_a_bag, 60, "a worker running a bag")
            time.sleep(0.3)  # inside the bag's processing, not at its start
            victim = workers[busy[0]]
            victim.send_signal(signal.SIGKILL)
            victim.wait(timeout=10)
            _wait_for(lambda: len(client.scheduler_info()["workers"]) == 1, 30, "the scheduler to see the lost worker")
        out, err = run.communicate(timeout=120)
    assert run.returncode == 3, err  # the broken bag's code; the other three completed
    assert "force_only" in err and "no sensor_msgs/msg/Imu topic" in err
    assert out.count(" steps -> ") == 3, out
    for bag in bags[:3]:
        serial, cluster = tmp_path / "serial" / bag.name, tmp_path / "cluster" / bag.name
        assert _steps_without_wall_time(cluster / "steps.csv") == _steps_without_wall_time(serial / "steps.csv")
        for name in ("metrics.json", "session.json"):
            assert (cluster / name).read_bytes() == (serial / name).read_bytes(), name
        n_steps = len((serial / "steps.csv").read_text().splitlines()) - 1
        assert n_steps > 55  # ~69 steps in 25 s: the comparison compares something
        assert (cluster / "bag" / "metadata.yaml").exists()
    assert sorted(p.name for p in (tmp_path / "cluster").iterdir()) == ["run1", "run2", "run3"]
    assert not list((tmp_path / "cluster").glob(".*partial*"))  # the killed task's folder is gone too


def test_unreachable_scheduler_is_one_line_and_exit_2(tmp_path: Path, capsys, monkeypatch) -> None:
    from running_load.cli import cluster

    monkeypatch.setattr(cluster, "CONNECT_TIMEOUT_S", 1.0)
    s = running_stream(duration_s=3.0, start_s=1_700_000_000.0)
    bag = tmp_path / "bag"
    write_recording_bag(bag, s.t_s, s.accel_mps2)
    other = tmp_path / "bag2"
    write_recording_bag(other, s.t_s, np.asarray(s.accel_mps2))
    rc = reprocess_bag.main(
        [str(bag), str(other), "-o", str(tmp_path / "out"), "--scheduler", f"tcp://127.0.0.1:{_free_port()}"]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("error: cannot reach the Dask scheduler at tcp://127.0.0.1:")
    assert not (tmp_path / "out").exists()
    assert (
        reprocess_bag.main([str(bag), "-o", str(tmp_path / "o2"), "--scheduler", "tcp://127.0.0.1:1", "--jobs", "2"])
        == 2
    )
