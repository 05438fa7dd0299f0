"""Run per-input jobs on a Dask distributed cluster (``reprocess_bag --scheduler ADDRESS``).

One task per input bag: a bag streams through the detector in time order, so it is the natural
unit (a chunk of a long bag would need the detector's state at the chunk's start). The task is
the same function the serial and ``--jobs`` runs call, so a cluster run writes the same files.
What the distributed scheduler gives for free, and is relied on here: a task whose worker is lost
is run again on another one (``distributed.scheduler.allowed-failures`` times); a task that raises
is reported as that input's failure while the others complete.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from typing import Any

#: how long to wait for the scheduler before saying it cannot be reached
CONNECT_TIMEOUT_S = 20.0


class ClusterError(Exception):
    """The scheduler cannot be reached (a wrong address, no scheduler running)."""


def run_on_cluster(
    address: str,
    task: Callable[[dict[str, Any]], tuple[str, int, str]],
    jobs: Sequence[dict[str, Any]],
    failure_code: int,
    progress: bool,
) -> list[tuple[str, int, str]]:
    """Run ``task(job)`` for every job on the cluster at ``address``; results in the jobs' order.

    A task that raises, or whose workers kept dying, gives ``(input, failure_code, one line)``
    instead of its result. A progress bar over the jobs goes to stderr when ``progress``.

    Raises:
        ClusterError: no scheduler answers at ``address``.
    """
    from distributed import Client, as_completed
    from tqdm import tqdm

    try:
        client = Client(address, timeout=f"{CONNECT_TIMEOUT_S}s", set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ClusterError(f"cannot reach the Dask scheduler at {address}: {type(exc).__name__}: {exc}") from exc
    futures = []
    try:
        # pure=False: each submission is its own task (a rerun after a changed input must not be
        # served from a finished key); the key names the input in the dashboard and the logs
        futures = [
            client.submit(task, job, key=f"reprocess-{i}-{job['name']}", pure=False) for i, job in enumerate(jobs)
        ]
        index = {f.key: i for i, f in enumerate(futures)}
        results: list[tuple[str, int, str] | None] = [None] * len(jobs)
        with tqdm(total=len(jobs), unit="bag", desc="bags", file=sys.stderr, disable=not progress) as bar:
            for fut in as_completed(futures, loop=client.loop):
                i = index[fut.key]
                try:
                    results[i] = fut.result()
                except Exception as exc:  # the task's own error, or KilledWorker: that input failed
                    results[i] = (
                        jobs[i]["input"],
                        failure_code,
                        f"error: {jobs[i]['input']}: failed on the cluster: {type(exc).__name__}: {exc}",
                    )
                bar.update(1)
        return [r for r in results if r is not None]
    finally:
        # an interrupted run leaves no task queued (one already running finishes its atomic write
        # or leaves only its temporary folder, which the next run removes)
        if futures:
            client.cancel(futures)
        client.close()


__all__ = ["CONNECT_TIMEOUT_S", "ClusterError", "run_on_cluster"]
