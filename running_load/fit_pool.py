"""The fits of a reprocessing computed ahead in worker processes, their results taken in serial order.

Why: reprocessing a bag on one core spends about a third of its time in the fits and in encoding
their messages (sampled over a whole 10-minute 500 Hz run); the detector, which is sequential,
the reading, the writes and the report take the rest. With the fits in one more process the two
halves run side by side on a 2-core machine (``benchmarks/bench_reprocess.py`` prints the run with
and without it).

The results are those of the serial run, in its order: every side effect of the reprocessing (the
output bag's writes, the step and reference callbacks, the progress stamps) goes through one FIFO,
and a fitted step's effects leave it only when every effect queued before them has. Nothing grows
with the bag's length: at most ``max_ahead`` stances wait for their fits.
"""

from __future__ import annotations

import collections
import multiprocessing
import os
import signal
import sys
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from running_load.encoding import stance_to_wire, to_ns
from running_load.interface import STANCE
from running_load.io.fast_cdr import encode_stance
from running_load.model.base import LoadModel
from running_load.pipeline import StepResult, estimate_detected, step_messages
from running_load.segmentation import DetectedStance
from running_load.step_metrics import RunnerGeometry

#: a fitted step's output messages: (topic, stamp ns, CDR bytes), stance first
Messages = list[tuple[str, int, bytes]]
OnFitted = Callable[[StepResult, Messages], None]


def fit_and_encode(
    detected: DetectedStance, model: LoadModel, body_mass_kg: float | None, geometry: RunnerGeometry | None,
    frame_id: str, encode: bool,
) -> tuple[StepResult, Messages]:
    """One detected stance: its step, and with ``encode`` its output messages as ``reprocess_bag`` writes them."""
    step = estimate_detected(detected, model, body_mass_kg, geometry)
    step.summary  # computed where the fit ran (it is cached, and pickled with the step)
    if not encode:
        return step, []
    td_ns = to_ns(detected.stance.touchdown_s)
    stance_bytes = encode_stance(stance_to_wire(detected.stance, detected.tilt_deg, detected.index), frame_id)
    return step, [(STANCE.name, td_ns, stance_bytes), *step_messages(step, td_ns, frame_id, body_mass_kg)]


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


_WORKER: dict[str, Any] = {}


def _worker_init(parent_pid: int, model: LoadModel, body_mass_kg: float | None) -> None:
    child_of(parent_pid)
    _WORKER["model"], _WORKER["body_mass_kg"] = model, body_mass_kg


def _worker_fit(detected: DetectedStance, geometry: RunnerGeometry | None, frame_id: str, encode: bool) -> tuple[StepResult, Messages]:
    return fit_and_encode(detected, _WORKER["model"], _WORKER["body_mass_kg"], geometry, frame_id, encode)


class FitPool:
    """Stances in, fitted steps out through ``on_fitted``, with every other effect kept in its place.

    Args:
        model, body_mass_kg: as for :func:`running_load.pipeline.estimate_detected`.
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
        self._queue: collections.deque[Any] = collections.deque()
        self._in_flight = 0
        self._pool: ProcessPoolExecutor | None = None
        # fork: the worker starts with the parent's modules and compiled kernels (no second import,
        # no numba cache load); only where the platform forks safely
        if processes and sys.platform == "linux":
            self._pool = ProcessPoolExecutor(
                max_workers=processes, mp_context=multiprocessing.get_context("fork"),
                initializer=_worker_init, initargs=(os.getpid(), model, body_mass_kg),
            )

    def submit(self, detected: DetectedStance, geometry: RunnerGeometry | None, frame_id: str, encode: bool, on_fitted: OnFitted) -> None:
        """Fit a stance; ``on_fitted(step, messages)`` runs after every effect queued before it."""
        args = (detected, geometry, frame_id, encode)
        if self._pool is None:
            if self._queue:
                self._queue.append((None, args, on_fitted))  # behind a lost worker's stances
                self._drain()
            else:
                on_fitted(*fit_and_encode(detected, self.model, self.body_mass_kg, *args[1:]))
            return
        try:
            future = self._pool.submit(_worker_fit, *args)
        except BrokenProcessPool:
            self._lose_pool()
            self.submit(detected, geometry, frame_id, encode, on_fitted)
            return
        self._queue.append((future, args, on_fitted))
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
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def _drain(self, wait_until: int | None = None) -> None:
        """Run the queue's head while it is ready; wait for fits while more than ``wait_until`` are in flight."""
        while self._queue:
            head, args, on_fitted = self._queue[0]
            if on_fitted is None:  # an effect
                self._queue.popleft()
                head(*args)
                continue
            if head is not None and not head.done() and (wait_until is None or self._in_flight <= wait_until):
                return
            self._queue.popleft()
            if head is None:  # fitted here: queued behind a lost worker's stances
                on_fitted(*fit_and_encode(args[0], self.model, self.body_mass_kg, *args[1:]))
                continue
            self._in_flight -= 1
            on_fitted(*self._result(head, args))

    def _result(self, future: Future, args: tuple) -> tuple[StepResult, Messages]:
        try:
            return future.result()
        except BrokenProcessPool:
            self._lose_pool()
            return fit_and_encode(args[0], self.model, self.body_mass_kg, *args[1:])

    def _lose_pool(self) -> None:
        """A worker died: the stances still in flight are fitted here, in order, and so is the rest of the run."""
        if self._pool is None:
            return
        self.lost_workers += 1
        self._pool.shutdown(wait=False, cancel_futures=True)
        self._pool = None
        self._queue = collections.deque((None, args, on_fitted) if on_fitted is not None else (head, args, None) for head, args, on_fitted in self._queue)
        self._in_flight = 0
