"""The fits of a reprocessing computed ahead in worker processes, their results taken in serial order.

Why: the fits and the encoding of their messages are a large share of a reprocessing's work on
one core; the detector, which is sequential, the reading, the writes and the report take the rest.
With the fits in one more process the two halves run side by side on a machine with two cores or
more (``lab/benchmarks/bench_reprocess.py`` times both ways, side by side).

The results are those of the serial run, in its order: every side effect of the reprocessing (the
output bag's writes, the step and reference callbacks, the progress stamps) goes through one FIFO,
and a fitted step's effects leave it only when every effect queued before them has. Nothing grows
with the bag's length: at most ``max_ahead`` stances wait for their fits.
"""

from __future__ import annotations

import collections
import multiprocessing
import os
import pickle
import queue
import signal
import sys
import threading
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any

from running_load.messages.encoding import stance_to_wire, to_ns
from running_load.messages.topics import STANCE
from running_load.messages.cdr import encode_stance
from running_load.model.base import LoadModel
from running_load.pipeline.steps import StepResult, estimate_detected, step_messages
from running_load.segmentation import DetectedStance
from running_load.features.step_metrics import RunnerGeometry

#: a fitted step's output messages: (topic, stamp ns, CDR bytes), stance first
Messages = list[tuple[str, int, bytes]]
OnFitted = Callable[[StepResult, Messages], None]


def fit_and_encode(
    detected: DetectedStance,
    model: LoadModel,
    body_mass_kg: float | None,
    geometry: RunnerGeometry | None,
    frame_id: str,
    encode: bool,
) -> tuple[StepResult, Messages]:
    """One detected stance: its step, and with ``encode`` its output messages as ``reprocess_bag`` writes them."""
    step = estimate_detected(detected, model, body_mass_kg, geometry)
    step.summary  # computed where the fit ran (it is cached, and pickled with the step)
    if not encode:
        return step, []
    td_ns = to_ns(detected.stance.touchdown_s)
    stance_bytes = encode_stance(stance_to_wire(detected.stance, detected.tilt_deg, detected.index), frame_id)
    return step, [(STANCE.name, td_ns, stance_bytes), *step_messages(step, td_ns, frame_id, body_mass_kg)]


def can_fork_helpers() -> bool:
    """Whether this process may fork helper processes (fit processes, the plot child).

    On Linux (fork is safe there), and not from a daemonic process (a Dask worker's under its
    nanny, a pool's), which may not have children.
    """
    return sys.platform == "linux" and not multiprocessing.current_process().daemon


def child_of(parent_pid: int) -> None:
    """Set up a forked helper process: it ends with its parent, and leaves Ctrl-C and SIGTERM to it.

    The parent handles both (it removes its partial outputs). A parent killed outright (SIGKILL)
    runs no cleanup: Linux's parent-death signal ends the helper then, so that no orphan keeps
    the parent's pipes (a caller's stderr) open.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if sys.platform == "linux":
        import ctypes

        pr_set_pdeathsig = 1
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, int(signal.SIGKILL))
    if os.getppid() != parent_pid:  # the parent died before the signal was armed
        os._exit(1)


def _worker_main(
    parent_pid: int, requests: Connection, results: Connection, model: LoadModel, body_mass_kg: float | None
) -> None:
    """A fit process: pickled stances in, pickled ``("ok", (step, messages))`` or ``("error", exception)`` out.

    The results leave in the order of the stances. A thread sends them, so that this loop never
    waits for the parent to read them: the parent may itself be waiting to hand over its next
    stance (neither pipe can then fill up for good).
    """
    child_of(parent_pid)
    outbox: queue.SimpleQueue[bytes | None] = queue.SimpleQueue()

    def send() -> None:
        while (data := outbox.get()) is not None:
            try:
                results.send_bytes(data)
            except OSError:  # the parent is gone
                return

    sender = threading.Thread(target=send, daemon=True)
    sender.start()
    while True:
        try:
            request = requests.recv_bytes()
        except (EOFError, OSError):
            break
        if not request:  # the parent's stop
            break
        detected, geometry, frame_id, encode = pickle.loads(request)
        try:
            reply: tuple[str, Any] = ("ok", fit_and_encode(detected, model, body_mass_kg, geometry, frame_id, encode))
        except Exception as exc:  # a bug in a model: raised in the parent, as the serial run raises it
            reply = ("error", exc)
        try:
            data = pickle.dumps(reply, protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as exc:  # an exception that does not pickle: its type and message
            data = pickle.dumps(
                ("error", RuntimeError(f"{reply[1]!r} (in a fit process; {exc})")), protocol=pickle.HIGHEST_PROTOCOL
            )
        outbox.put(data)
    outbox.put(None)
    sender.join()


class _Worker:
    """One fit process and the parent's ends of its two pipes."""

    def __init__(self, ctx: Any, model: LoadModel, body_mass_kg: float | None) -> None:
        req_out, self.requests = ctx.Pipe(duplex=False)
        self.results, res_in = ctx.Pipe(duplex=False)
        self.proc = ctx.Process(
            target=_worker_main, args=(os.getpid(), req_out, res_in, model, body_mass_kg), daemon=True
        )
        self.proc.start()
        req_out.close()  # the parent keeps one end of each: a dead worker is then EOF or a broken pipe
        res_in.close()

    def stop(self) -> None:
        # results first: a worker whose results nobody reads any more (a run that failed) would
        # block on them; with this end closed its sender gets a broken pipe and ends
        self.results.close()
        try:
            self.requests.send_bytes(b"")
        except OSError:
            pass
        self.requests.close()
        self.proc.join(timeout=5.0)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join()


class FitPool:
    """Stances in, fitted steps out through ``on_fitted``, with every other effect kept in its place.

    Why not ``concurrent.futures.ProcessPoolExecutor``: its manager and feeder threads cost the
    parent several times more CPU per stance than two plain pipes per worker do, and the parent
    is the side that limits a reprocessing.

    Args:
        model, body_mass_kg: as for :func:`running_load.pipeline.steps.estimate_detected`.
        processes: worker processes for the fits; 0 fits in this process, at once (the serial run).
        max_ahead: stances that may wait for their fits before ``submit`` waits for the oldest.

    Attributes:
        lost_workers: times a worker process died (its stances were then fitted here; the run
            goes on in this process alone).
    """

    def __init__(self, model: LoadModel, body_mass_kg: float | None, processes: int = 0, max_ahead: int = 64) -> None:
        if processes < 0 or max_ahead < 1:
            raise ValueError(f"processes must be >= 0 and max_ahead >= 1, got {processes} and {max_ahead}")
        self.model, self.body_mass_kg, self.max_ahead = model, body_mass_kg, max_ahead
        self.lost_workers = 0
        # entries: (effect, args, None), (worker, args, on_fitted) fitted there, (None, args, on_fitted) fitted here
        self._queue: collections.deque[Any] = collections.deque()
        self._in_flight = 0
        self._next = 0
        self._workers: list[_Worker] = []
        # fork: a worker starts with the parent's modules and compiled kernels (no second import,
        # no numba cache load); only where the platform forks safely
        if processes and can_fork_helpers():
            ctx = multiprocessing.get_context("fork")
            try:
                for _ in range(processes):
                    self._workers.append(_Worker(ctx, model, body_mass_kg))
            except OSError:  # no process to be had (a limit on processes, memory): the serial run
                self.close()

    def submit(
        self,
        detected: DetectedStance,
        geometry: RunnerGeometry | None,
        frame_id: str,
        encode: bool,
        on_fitted: OnFitted,
    ) -> None:
        """Fit a stance; ``on_fitted(step, messages)`` runs after every effect queued before it."""
        args = (detected, geometry, frame_id, encode)
        if not self._workers:
            if self._queue:
                self._queue.append((None, args, on_fitted))  # behind a lost worker's stances
                self._drain()
            else:
                on_fitted(*self._fit_here(args))
            return
        worker = self._workers[self._next % len(self._workers)]
        try:
            worker.requests.send_bytes(pickle.dumps(args, protocol=pickle.HIGHEST_PROTOCOL))
        except OSError:  # the worker died
            self._lose_workers()
            self.submit(*args, on_fitted)
            return
        self._next += 1
        self._queue.append((worker, args, on_fitted))
        self._in_flight += 1
        self._drain(wait_until=self.max_ahead)

    def call(self, effect: Callable[..., Any], *args: Any) -> None:
        """Run an effect now, or after the fitted steps queued before it."""
        if not self._queue:
            effect(*args)
            return
        self._queue.append((effect, args, None))
        self._drain()

    def finish(self) -> None:
        """Wait for every fit and run every queued effect."""
        self._drain(wait_until=0)

    def close(self) -> None:
        """End the worker processes (also on failure: the stances still waiting are dropped)."""
        workers, self._workers = self._workers, []
        for w in workers:
            w.stop()

    def _fit_here(self, args: tuple) -> tuple[StepResult, Messages]:
        return fit_and_encode(args[0], self.model, self.body_mass_kg, *args[1:])

    def _drain(self, wait_until: int | None = None) -> None:
        """Run the queue's head while it is ready; wait for fits while more than ``wait_until`` are in flight."""
        while self._queue:
            head, args, on_fitted = self._queue[0]
            if on_fitted is None:  # an effect
                self._queue.popleft()
                head(*args)
                continue
            if head is None:  # fitted here: queued behind a lost worker's stances
                self._queue.popleft()
                on_fitted(*self._fit_here(args))
                continue
            if not (wait_until is not None and self._in_flight > wait_until) and not head.results.poll():
                return
            result = self._receive(head)
            self._queue.popleft()
            if result is None:  # the worker died: this stance and the rest are fitted here
                on_fitted(*self._fit_here(args))
                continue
            self._in_flight -= 1
            on_fitted(*result)

    def _receive(self, worker: _Worker) -> tuple[StepResult, Messages] | None:
        """The worker's next result (raising a fit's exception as the serial run would); None if it died."""
        try:
            status, value = pickle.loads(worker.results.recv_bytes())
        except (EOFError, OSError):
            self._lose_workers()
            return None
        if status == "error":
            raise value
        return value

    def _lose_workers(self) -> None:
        """A worker died: the stances still in flight are fitted here, in order, and so is the rest of the run."""
        if not self._workers:
            return
        self.lost_workers += 1
        self.close()
        self._queue = collections.deque(
            (None, args, on_fitted) if on_fitted is not None else (head, args, None)
            for head, args, on_fitted in self._queue
        )
        self._in_flight = 0
