"""running_load: step-by-step running load estimation from one trunk-worn IMU.

The core (``running_load.model``, ``running_load.features``, ``running_load.evaluation``,
``running_load.segmentation``, ``running_load.io``) imports no ROS module; the rclpy nodes in
``running_load.nodes`` are thin wrappers around it.
"""

from __future__ import annotations

import os
import sys
from types import TracebackType

__version__ = "0.1.0"

#: the entry points that stop with their own line on Ctrl-C once running (nodes.common.run_node,
#: replay_bag); before that, while their modules load, :func:`_quiet_interrupt` says it for them
_NODES = ("stance_detector", "load_estimator", "replay_bag")


def _entry_name() -> str | None:
    """The package's entry point this process runs (``python -m running_load...`` or a console script), else None."""
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)
    if spec is not None and str(spec.name).startswith("running_load."):
        return str(spec.name).rsplit(".", 1)[-1]
    script = os.path.abspath(sys.argv[0]) if sys.argv and sys.argv[0] else ""
    # the console scripts live in lib/running_load/ (where `ros2 run` looks; bin/ wrappers exec them)
    if script and os.path.basename(os.path.dirname(script)) == "running_load":
        return os.path.basename(script)
    return None


def _quiet_interrupt(kind: type[BaseException], value: BaseException, tb: TracebackType | None) -> None:
    """Ctrl-C that no handler caught in one of the package's own programs: one line, not a traceback.

    The nodes and tools import numpy, scipy, numba and rclpy before their first line of their own
    runs (1-2 s): a Ctrl-C then ended in a KeyboardInterrupt traceback out of an import.
    """
    name = _entry_name() if issubclass(kind, KeyboardInterrupt) else None
    if name is None:
        _previous_hook(kind, value, tb)
        return
    if name in _NODES:
        print(f"[{name}] stopped while starting: nothing was received or published", file=sys.stderr, flush=True)
    else:
        print(f"{name}: interrupted (Ctrl-C)", file=sys.stderr, flush=True)
    # then Python ends as for any Ctrl-C: the atexit handlers run (the fit workers are stopped),
    # and the process ends by SIGINT (status -2, the shell's 130)


_previous_hook = sys.excepthook
sys.excepthook = _quiet_interrupt
