"""Fits ahead in worker processes (``ReprocessOptions.fit_processes``, ``reprocess_bag --fit-processes``).

The run with fit processes must be the serial run: the same steps with the same values, the same
callbacks in the same order, the same output bag; a worker that dies costs nothing but time.
"""

from __future__ import annotations

import multiprocessing
import os
from pathlib import Path
from typing import Any

import pytest
from helpers import EventLog, bag_messages_by_topic

from running_load.offline import report_plots
from running_load.cli import import_csv, reprocess_bag
from running_load.pipeline.config import load_model
from running_load.pipeline.fit_pool import FitPool
from running_load.offline.reprocess import ReprocessOptions, reprocess
from running_load.pipeline.steps import step_fields
from running_load.offline.report import write_report
from running_load.segmentation import DetectorSettings, StanceDetector
from running_load.signal.synthetic import running_stream

REPO = Path(__file__).resolve().parents[2]
SAMPLE = REPO / "data" / "sample" / "alcantara2022_trial03_3.33mps_0deg.csv"


@pytest.fixture(scope="module")
def sample_bag(tmp_path_factory) -> Path:
    bag = tmp_path_factory.mktemp("fit_pool") / "sample"
    assert import_csv.main([str(SAMPLE), "-o", str(bag)]) == 0
    return bag


def _run(bag: Path, out: Path, processes: int, model: Any = None) -> tuple:
    log = EventLog()
    options = ReprocessOptions(reference_topic="force_plate", fit_processes=processes)
    res = reprocess(bag, out, DetectorSettings(), model or load_model({}), 76.8, options, log)
    return res, log.events


def _same_steps(a: list, b: list) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert (
            (x.stance.touchdown_s, x.stance.toeoff_s, x.flags, x.error)
            == (y.stance.touchdown_s, y.stance.toeoff_s, y.flags, y.error)
        )
        fx, fy = step_fields(x), step_fields(y)
        assert fx is not None and fy is not None
        fx.pop("fit_time_s")
        fy.pop("fit_time_s")
        assert fx.keys() == fy.keys()
        assert all(fx[k] == fy[k] or (fx[k] != fx[k] and fy[k] != fy[k]) for k in fx)  # bit for bit, NaN alike


def test_fit_processes_give_the_serial_run(sample_bag: Path, tmp_path: Path) -> None:
    serial, serial_events = _run(sample_bag, tmp_path / "serial", 0)
    ahead, events = _run(sample_bag, tmp_path / "ahead", 1)
    assert len(serial.steps) >= 14
    _same_steps(ahead.steps, serial.steps)
    assert ahead.counters == serial.counters and "fit_processes_lost" not in ahead.counters
    # the steps come between the same reference samples and progress stamps as in the serial run
    assert events == serial_events
    assert sum(e[0] == "step" for e in events) == len(serial.steps)
    assert bag_messages_by_topic(tmp_path / "ahead") == bag_messages_by_topic(tmp_path / "serial")
    assert multiprocessing.active_children() == []


class _DiesInAWorker:
    """The default model, except that a fit process running it dies at the sixth stance."""

    def __init__(self, parent_pid: int) -> None:
        self.model = load_model({})
        self.parent_pid = parent_pid
        self.fits = 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self.model, name)

    def estimate(self, stance: Any) -> Any:
        self.fits += 1
        if os.getpid() != self.parent_pid and self.fits == 6:
            os._exit(7)  # a worker killed mid-run (out of memory, a signal)
        return self.model.estimate(stance)


def test_a_lost_fit_process_costs_no_step(sample_bag: Path, tmp_path: Path) -> None:
    serial, serial_events = _run(sample_bag, tmp_path / "serial", 0)
    lost, events = _run(sample_bag, tmp_path / "lost", 1, model=_DiesInAWorker(os.getpid()))
    assert lost.counters.pop("fit_processes_lost") == 1
    _same_steps(lost.steps, serial.steps)
    assert lost.counters == serial.counters
    assert events == serial_events
    assert bag_messages_by_topic(tmp_path / "lost") == bag_messages_by_topic(tmp_path / "serial")


class _Broken:
    """A model with a bug: its estimate raises something that is not a reported fit failure."""

    name = "broken"

    def estimate(self, stance: Any) -> Any:
        raise ZeroDivisionError("a bug in a model")


@pytest.mark.parametrize("processes", [0, 1])
def test_a_bug_in_a_fit_raises_as_in_the_serial_run(processes: int, sample_bag: Path, tmp_path: Path) -> None:
    with pytest.raises(ZeroDivisionError, match="a bug in a model"):
        _run(sample_bag, tmp_path / "out", processes, model=_Broken())
    assert not (tmp_path / "out").exists()  # the output bag is written atomically: nothing left
    assert multiprocessing.active_children() == []  # the fit process ended with the run


@pytest.mark.parametrize("max_ahead", [1, 3, 64])
def test_effects_keep_their_place_behind_the_fits(max_ahead: int) -> None:
    """Effects queued between stances run between their steps, however far the fits run ahead."""
    s = running_stream(duration_s=12.0, seed=4)
    detected = StanceDetector(DetectorSettings()).push_many(s.t_s, s.accel_mps2, None, None)
    assert len(detected) >= 20
    model = load_model({})
    logs = []
    for processes in (0, 1):
        log: list[tuple] = []
        pool = FitPool(model, 70.0, processes, max_ahead=max_ahead)
        try:
            for k, d in enumerate(detected):
                pool.call(log.append, ("before", k))
                pool.submit(
                    d,
                    None,
                    "imu",
                    True,
                    lambda step, messages: log.append(("step", step.stance.touchdown_s, len(messages))),
                )
                pool.call(log.append, ("after", k))
            pool.finish()
        finally:
            pool.close()
        logs.append(log)
    assert logs[0] == logs[1]
    assert [e[0] for e in logs[0][:6]] == ["before", "step", "after"] * 2
    assert all(e[2] > 3 for e in logs[0] if e[0] == "step")  # stance, step, active peak and the force samples


def test_reprocess_bag_refuses_a_negative_count_of_fit_processes(sample_bag: Path, tmp_path: Path, capsys) -> None:
    assert reprocess_bag.main([str(sample_bag), "-o", str(tmp_path / "out"), "--fit-processes", "-1"]) == 2
    assert "--fit-processes must be >= 0" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_the_plots_drawn_aside_are_those_drawn_here_and_their_failure_is_raised(
    sample_bag: Path, tmp_path: Path, monkeypatch
) -> None:
    res = reprocess(
        sample_bag, None, DetectorSettings(), load_model({}), 76.8, ReprocessOptions(reference_topic="force_plate")
    )
    write_report(res, tmp_path / "aside", 76.8, "msd", "sample")
    monkeypatch.setattr(report_plots, "PLOTS_ASIDE", False)
    write_report(res, tmp_path / "here", 76.8, "msd", "sample")
    aside = sorted(p.name for p in (tmp_path / "aside" / "report").glob("*.png"))
    assert aside == sorted(p.name for p in (tmp_path / "here" / "report").glob("*.png"))
    assert {"overlay.png", "bland_altman.png", "session_load.png", "grf_steps.png"} <= set(aside)
    monkeypatch.setattr(report_plots, "PLOTS_ASIDE", True)

    def no_ink(*args: Any) -> None:
        raise ValueError("no ink")

    monkeypatch.setattr(report_plots, "session_plots", no_ink)  # the forked child inherits it
    with pytest.raises(RuntimeError, match=r"plots failed in their process \(exit code 1\): ValueError: no ink"):
        write_report(res, tmp_path / "failed", 76.8, "msd", "sample")


def _fit_in_a_daemonic_process(bag: str, out: str, queue: Any) -> None:
    res = reprocess(
        Path(bag), Path(out) / "bag", DetectorSettings(), load_model({}), 76.8, ReprocessOptions(fit_processes=1)
    )
    no_fit_process = multiprocessing.active_children() == []
    write_report(res, Path(out) / "report", 76.8, "msd", "sample")  # its plots drawn here too
    queue.put((len(res.steps), no_fit_process))


def test_a_daemonic_process_fits_and_draws_in_itself(sample_bag: Path, tmp_path: Path) -> None:
    """A Dask worker's (under its nanny) or a pool's process may not have children.

    No fit process, no plot child, the same run.
    """
    ctx = multiprocessing.get_context("fork")
    queue = ctx.SimpleQueue()
    proc = ctx.Process(
        target=_fit_in_a_daemonic_process, args=(str(sample_bag), str(tmp_path / "out"), queue), daemon=True
    )
    proc.start()
    proc.join(120)
    assert proc.exitcode == 0
    n_steps, no_children = queue.get()
    serial, _ = _run(sample_bag, tmp_path / "serial", 0)
    assert n_steps == len(serial.steps) >= 14 and no_children
    pngs = {p.name for p in (tmp_path / "out" / "report" / "report").glob("*.png")}
    assert {"grf_steps.png", "session_load.png", "session_trends.png"} <= pngs
