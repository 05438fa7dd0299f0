"""A stopped node's or tool's teardown that cannot hang its exit.

Why: after Ctrl-C, rclpy's ``destroy_node`` now and then blocks inside the middleware, sometimes
holding the interpreter lock, which no Python-level timeout can end; a thread and a C-level timer
end the process.
"""

from __future__ import annotations

import contextlib
import ctypes
import faulthandler
import os
import sys
import threading
from typing import Iterator

import rclpy
from rclpy.node import Node

#: how long the middleware may take to tear a stopped node down (s); a normal teardown is far quicker
SHUTDOWN_TIMEOUT_S = 5.0


#: when a tool that has stopped its work ends whatever its middleware teardown does (s; :func:`exit_watchdog`)
EXIT_WATCHDOG_S = SHUTDOWN_TIMEOUT_S + 2.0


def _teardown(node: Node | None) -> None:
    if node is not None:
        io_node = getattr(node, "io_node", None)
        if io_node is not None:
            io_node.destroy_node()
        node.destroy_node()
    rclpy.try_shutdown()


def bounded_teardown(node: Node | None) -> None:
    """Destroy the node and shut rclpy down, but never hang the exit on it.

    Now and then ``destroy_node`` does not return after Ctrl-C (the node's work done and its exit
    line printed; the stack in rclpy's ``destroy_node``): a ``ros2 run`` that does not end on
    Ctrl-C. The teardown runs in a thread; if it has not finished within
    :data:`SHUTDOWN_TIMEOUT_S`, the process says so and exits (code 0: every output was published
    and counted; what is skipped is the middleware's own cleanup, which the other participants
    notice by its lease).
    """
    name = node.get_name() if node is not None else "node"  # read now: the handle may be half destroyed later
    worker = threading.Thread(target=_teardown, args=(node,), name="teardown", daemon=True)
    worker.start()
    why = ""
    try:
        worker.join(SHUTDOWN_TIMEOUT_S)
        if worker.is_alive():
            why = f"did not end within {SHUTDOWN_TIMEOUT_S:.0f} s"
    except KeyboardInterrupt:  # a second Ctrl-C while it tears down: no traceback, leave now
        why = "was interrupted"
    if why:
        print(f"[{name}] the middleware's teardown {why}; exiting without it", file=sys.stderr, flush=True)
        sys.stdout.flush()
        os._exit(0)


class _SigEvent(ctypes.Structure):
    """Linux's ``struct sigevent`` (64 bytes on every 64-bit ABI), with the SIGEV_THREAD members."""

    _fields_ = [
        ("sigev_value", ctypes.c_void_p),
        ("sigev_signo", ctypes.c_int),
        ("sigev_notify", ctypes.c_int),
        ("sigev_notify_function", ctypes.c_void_p),
        ("sigev_notify_attributes", ctypes.c_void_p),
        ("_pad", ctypes.c_byte * 32),
    ]


class _ITimerSpec(ctypes.Structure):
    _fields_ = [
        ("interval_s", ctypes.c_long),
        ("interval_ns", ctypes.c_long),
        ("value_s", ctypes.c_long),
        ("value_ns", ctypes.c_long),
    ]


_SIGEV_THREAD = 2


_CLOCK_MONOTONIC = 1


@contextlib.contextmanager
def exit_watchdog(after_s: float, code: int = 0) -> Iterator[bool]:
    """End the process with ``code`` if the body has not ended within ``after_s``, even with the interpreter lock held.

    A stopped node can hang after Ctrl-C where :func:`bounded_teardown`'s timed join cannot
    return: the teardown thread stands in rclpy's ``destroy_node``, at the node handle's
    ``destroy_when_not_in_use()``, and the main thread in its timed join: a call into the
    middleware that blocks while holding the interpreter lock stops every Python thread, so no
    Python-level timeout can end it. Two C-level timers can: faulthandler's watchdog writes every
    thread's stack to stderr (where it hung, for a report) a second before a POSIX timer calls
    ``_exit(code)`` in a thread of its own
    (``SIGEV_THREAD``: ``_exit`` with the timer's value as its argument). Both are cancelled when
    the body ends, so that a caller in the same process goes on. A node ends with 0, as for
    :func:`bounded_teardown`: every output was published and counted before the stop; a tool
    (``replay_bag``, ``live_demo``) wraps its own teardown with the code it will return. Yields
    whether the timer is armed (Linux); elsewhere only faulthandler's is, which writes the stacks
    and ends the process with code 1.
    """
    libc = None
    timer = ctypes.c_void_p()
    created = armed = False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        event = _SigEvent(
            sigev_value=code,
            sigev_signo=0,
            sigev_notify=_SIGEV_THREAD,
            sigev_notify_function=ctypes.cast(libc._exit, ctypes.c_void_p).value,
        )
        if libc.timer_create(_CLOCK_MONOTONIC, ctypes.byref(event), ctypes.byref(timer)) != 0:
            raise OSError(ctypes.get_errno(), "timer_create")
        created = True
        whole = int(after_s)
        spec = _ITimerSpec(0, 0, whole, int((after_s - whole) * 1e9))
        if libc.timer_settime(timer, 0, ctypes.byref(spec), None) != 0:
            raise OSError(ctypes.get_errno(), "timer_settime")
        armed = True
    except (OSError, AttributeError, TypeError):  # not Linux, or no POSIX timers
        if created and libc is not None:
            libc.timer_delete(timer)
        armed = False
    if armed:
        faulthandler.dump_traceback_later(max(after_s - 1.0, 0.1))
    else:
        faulthandler.dump_traceback_later(after_s, exit=True)
    try:
        yield armed
    finally:
        faulthandler.cancel_dump_traceback_later()
        if armed and libc is not None:
            libc.timer_delete(timer)
