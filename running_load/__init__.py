"""running_load: step-by-step running load estimation from one trunk-worn IMU.

The core (``running_load.model``, ``running_load.features.loading``, ``running_load.evaluation``,
``running_load.segmentation``, ``running_load.io``) imports no ROS module; the rclpy nodes in
``running_load.nodes`` are thin wrappers around it.
"""

from __future__ import annotations

import atexit
import os
# under another name: the subpackage running_load.signal, once imported, is this module's attribute ``signal``
import signal as os_signal
import sys
import threading
from types import TracebackType

__version__ = "0.1.0"

#: the entry points that stop with their own line on Ctrl-C once running (the nodes' ``main``,
#: replay_bag); before that, while their modules load, :func:`_quiet_interrupt` says it for them
_NODES = ("stance_detector", "load_estimator", "replay_bag")


def _entry_name() -> str | None:
    """The package's entry point this process runs (``python -m running_load...`` or a console script), else None."""
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)
    if spec is not None and str(spec.name).startswith("running_load."):
        return str(spec.name).rsplit(".", 1)[-1]
    # while ``python -m`` imports the package (before __main__ is the module, sys.argv[0] is "-m"):
    # the interpreter's command line names the module
    argv = list(getattr(sys, "orig_argv", ()))
    if sys.argv[:1] == ["-m"] and "-m" in argv[:-1]:
        module = argv[argv.index("-m") + 1]
        if module.startswith("running_load."):
            return module.rsplit(".", 1)[-1]
    # the console scripts live in lib/running_load/ (where `ros2 run` looks; bin/ wrappers exec them);
    # "-c" (a user's ``python -c``) is no script, even in a folder named running_load
    script = os.path.abspath(sys.argv[0]) if sys.argv and sys.argv[0] not in ("", "-c") else ""
    if script and os.path.isfile(script) and os.path.basename(os.path.dirname(script)) == "running_load":
        return os.path.basename(script)
    return None


def caused_by_ctrl_c(exc: BaseException | None) -> bool:
    """Whether ``exc`` is a Ctrl-C, or an error raised because of one.

    A Ctrl-C inside a compiled module's initialisation comes back as "ImportError: initialization
    failed" (pybind11's wrapping, as in scipy's HiGHS bindings early in a tool's start) with the
    KeyboardInterrupt as its cause.
    """
    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


def _quiet_interrupt(kind: type[BaseException], value: BaseException, tb: TracebackType | None) -> None:
    """Ctrl-C that no handler caught in one of the package's own programs: one line, not a traceback.

    The nodes and tools import numpy, scipy, numba and rclpy before their first line of their own
    runs, which takes a while: without this hook a Ctrl-C then ends in a KeyboardInterrupt
    traceback out of an import.
    """
    if isinstance(value, BrokenPipeError) and _entry_name() is not None:
        # the reader of the output went away (``| head``): the program ends as a filter does, without a
        # traceback; stdout goes to /dev/null so that the interpreter's last flush does not fail again
        try:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        except (OSError, ValueError):
            pass
        return
    name = _entry_name() if caused_by_ctrl_c(value) else None
    if name is None:
        _previous_hook(kind, value, tb)
        return
    if name in _NODES:
        print(f"[{name}] stopped while starting: nothing was received or published", file=sys.stderr, flush=True)
    else:
        print(f"{name}: interrupted (Ctrl-C)", file=sys.stderr, flush=True)
    # then Python ends as for any Ctrl-C: the atexit handlers run (the fit workers are stopped),
    # and the process ends by SIGINT (status -2, the shell's 130). Python does that for a
    # KeyboardInterrupt only; for one that came out as another error it is done here, last
    if not issubclass(kind, KeyboardInterrupt):
        _end_by_sigint.append(True)


#: a Ctrl-C came out as another error: the process ends by SIGINT, as for a KeyboardInterrupt
_end_by_sigint: list[bool] = []


def _exit_as_interrupted() -> None:
    if _end_by_sigint:
        sys.stdout.flush()
        sys.stderr.flush()
        os_signal.signal(os_signal.SIGINT, os_signal.SIG_DFL)
        os.kill(os.getpid(), os_signal.SIGINT)


# registered first, so run last of the atexit handlers (after the fit workers are stopped)
atexit.register(_exit_as_interrupted)


_previous_hook = sys.excepthook
sys.excepthook = _quiet_interrupt

#: the Ctrl-Cs that reached one of the package's programs (empty: none did)
_ctrl_c: list[int] = []


def _record_ctrl_c(signum: int, _frame: object) -> None:
    _ctrl_c.append(signum)
    raise KeyboardInterrupt


def stop_if_ctrl_c_was_lost() -> None:
    """Raise KeyboardInterrupt if a Ctrl-C reached the program and was lost on the way.

    A library that tries an optional import (``try: import x except ImportError``) drops a
    Ctrl-C that arrives inside a compiled module's initialisation (it comes back as an
    ImportError): the program would otherwise go on as if nothing was pressed. The tools call this
    once their modules are loaded.
    """
    if _ctrl_c:
        raise KeyboardInterrupt


# in the package's own programs only (a user's script keeps Python's handler); also where SIGINT
# was inherited ignored (a program started with `&` from a script): rclpy takes SIGINT over once it
# is up, and a SIGINT sent before that, while the modules load, would otherwise be lost
if (
    _entry_name() is not None
    and threading.current_thread() is threading.main_thread()
    and os_signal.getsignal(os_signal.SIGINT) in (os_signal.default_int_handler, os_signal.SIG_IGN)
):
    os_signal.signal(os_signal.SIGINT, _record_ctrl_c)
