"""Helpers shared by the nodes: parameters from the catalogue, QoS, diagnostics, stamps."""

from __future__ import annotations

import contextlib
import ctypes
import faulthandler
import gc
import math
import os
import re
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any, Callable, Iterator

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
import rclpy
from rclpy._rclpy_pybind11 import RCLError, UnknownROSArgsError
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
    ParameterUninitializedException,
)
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

from running_load.pipeline.config import ParamSpec
from running_load.messages.encoding import join_ns, split_ns
from running_load.errors import SettingsError


def descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """The ROS descriptor of a catalogue entry (range, read-only, choices in the description)."""
    desc = spec.description + (f" (one of: {', '.join(spec.choices)})" if spec.choices else "")
    d = ParameterDescriptor(description=desc, read_only=spec.read_only)
    if isinstance(spec.default, float) and spec.low is not None and spec.high is not None:
        low = 0.0 if spec.zero_means_unset else float(spec.low)  # the check refuses (0, low)
        d.floating_point_range = [FloatingPointRange(from_value=low, to_value=float(spec.high), step=0.0)]
    elif isinstance(spec.default, int) and not isinstance(spec.default, bool) and spec.low is not None:
        d.integer_range = [IntegerRange(from_value=int(spec.low), to_value=int(spec.high), step=1)]
    return d


def _as_declared(spec: ParamSpec, param: Parameter) -> Parameter:
    """``param`` with an integer value as a double where the parameter is a float (``-p body_mass_kg:=72``)."""
    value = param.value
    if isinstance(spec.default, float) and isinstance(value, int) and not isinstance(value, bool):
        return Parameter(param.name, Parameter.Type.DOUBLE, float(value))
    if isinstance(spec.default, tuple) and isinstance(value, (list, tuple)) and value and all(
        isinstance(v, int) and not isinstance(v, bool) for v in value
    ):
        return Parameter(param.name, Parameter.Type.DOUBLE_ARRAY, [float(v) for v in value])
    return param


def declare(node: Node, specs: tuple[ParamSpec, ...]) -> dict[str, Any]:
    """Declare the parameters and return their values (overrides from --params-file applied).

    An integer where a float is declared is taken as that float (``-p body_mass_kg:=72``, a YAML
    ``72``, a SetParameters request alike). Every override is checked against the catalogue
    first, so that a bad one is a :class:`SettingsError` naming it (one line, exit code 2 in
    :func:`run_node`), not rclpy's traceback.
    """
    by_name = {s.name: s for s in specs}
    overrides = getattr(node, "_parameter_overrides", {})  # rclpy keeps the -p / --params-file values here
    for name, param in list(overrides.items()):
        if name in by_name:
            overrides[name] = _as_declared(by_name[name], param)
            by_name[name].check(overrides[name].value)  # raises SettingsError naming the parameter
    node.add_pre_set_parameters_callback(
        lambda params: [_as_declared(by_name[p.name], p) if p.name in by_name else p for p in params]
    )
    values: dict[str, Any] = {}
    for spec in specs:
        is_array = isinstance(spec.default, tuple)
        # an empty array has no ROS type: declare the type, unset until a parameter file sets it
        default = Parameter.Type.DOUBLE_ARRAY if spec.default == () else list(spec.default) if is_array else spec.default
        try:
            node.declare_parameter(spec.name, default, descriptor(spec))
        except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
            raise SettingsError(f"{spec.name}: {exc}") from exc
        try:
            value = node.get_parameter(spec.name).value
        except ParameterUninitializedException:
            value = None  # the array's check gives its (empty) default
        values[spec.name] = spec.check(value) if is_array else value
    return values


def changed_from_defaults(specs: tuple[ParamSpec, ...], values: dict[str, Any]) -> str:
    """``name=value`` of every parameter that differs from the catalogue's default (the start line's)."""
    out = []
    for spec in specs:
        value = values.get(spec.name, spec.default)
        if isinstance(spec.default, tuple):
            differs = tuple(value or ()) != spec.default
        else:
            differs = value != spec.default
        if differs and spec.name not in ("lt_coefficients", "calibration_provenance"):
            out.append(f"{spec.name}={value}")
        elif differs:
            out.append(f"{spec.name}=(set)")
    return ", ".join(out)


def report_unknown_overrides(node: Node, specs: tuple[ParamSpec, ...]) -> list[str]:
    """Log (and return) override keys that no parameter of this node declares."""
    known = {s.name for s in specs} | {"use_sim_time", "start_type_description_service"}
    overrides = getattr(node, "_parameter_overrides", {})  # rclpy keeps the --params-file values here
    unknown = sorted(k for k in overrides if k not in known)
    for k in unknown:
        node.get_logger().warning(f"parameter '{k}' from the parameter overrides matches no parameter of {node.get_name()}")
    return unknown


def make_param_callback(
    specs: tuple[ParamSpec, ...], current: dict[str, Any], apply: Callable[[dict[str, Any]], None]
) -> Callable[[list[Parameter]], SetParametersResult]:
    """A set-parameters callback: validate every change (and the new whole set), then apply it.

    ``apply`` receives the merged values; it must raise SettingsError for an inconsistent set
    (min > max, ...), in which case nothing changes.
    """
    by_name = {s.name: s for s in specs}

    def callback(params: list[Parameter]) -> SetParametersResult:
        merged = dict(current)
        for p in params:
            if p.name not in by_name:
                continue  # use_sim_time and friends: rclpy handles them
            try:
                merged[p.name] = by_name[p.name].check(p.value)
            except SettingsError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        try:
            apply(merged)
        except SettingsError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        current.update(merged)
        return SetParametersResult(successful=True)

    return callback


def sensor_qos(depth: int, reliability: str) -> QoSProfile:
    """The sensor-data profile with the given depth and reliability."""
    qos = QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=int(depth),
        reliability=ReliabilityPolicy.RELIABLE if reliability == "reliable" else ReliabilityPolicy.BEST_EFFORT,
        durability=qos_profile_sensor_data.durability,
    )
    return qos


def stamp_to_ns(stamp: Time) -> int:
    return join_ns(stamp.sec, stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    sec, nsec = split_ns(ns)
    return Time(sec=sec, nanosec=nsec)


def matched_line(topic: str, count: int, side: str) -> str:
    """The line a node logs when a link's matched count changes: ``/stance: 1 subscriber(s) matched``."""
    return f"{topic}: {count} {side}(s) matched"


def said_matched(text: str, topic: str, side: str) -> bool:
    """Whether a node's output ``text`` holds a :func:`matched_line` for ``topic`` with at least one ``side``."""
    return re.search(rf"/{re.escape(topic.lstrip('/'))}: [1-9]\d* {side}\(s\) matched", text) is not None


class LinkWatch:
    """Each endpoint's matched count, polled every :attr:`PERIOD_S` of steady time; a :func:`matched_line` at INFO on each change.

    DDS matches two endpoints some time after the graph lists them (seconds on a loaded machine),
    and a reliable message sent before the match reaches no one: the line says when a link holds.
    Polled rather than from rclpy's matched events: with those handlers a node hung once (CI, 1
    run in 5) in ``destroy_node`` after Ctrl-C in a way :func:`_bounded_teardown` could not end
    (its timed join did not return in 15 s: the interpreter lock held). Whether the handlers
    caused it is not known; a poll adds no handle to tear down. Steady time: with
    ``use_sim_time`` a replay's ``/clock`` starts only after the links have matched.

    Attributes:
        counts: matched endpoints by key, as last polled.
    """

    PERIOD_S = 0.5

    def __init__(self, node: Node, endpoints: dict[str, tuple[Any, str]]) -> None:
        """``endpoints``: key -> (publisher or subscription, the side it matches: "subscriber" or "publisher")."""
        self._node = node
        self._endpoints = endpoints
        self.counts = {key: 0 for key in endpoints}
        node.create_timer(self.PERIOD_S, self._poll, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _poll(self) -> None:
        for key, (endpoint, side) in self._endpoints.items():
            n = endpoint.get_subscription_count() if side == "subscriber" else endpoint.get_publisher_count()
            if n != self.counts[key]:
                self.counts[key] = n
                self._node.get_logger().info(matched_line(endpoint.topic_name, n, side))


def status(name: str, hardware_id: str, level: int, message: str, values: dict[str, Any]) -> DiagnosticStatus:
    """A DiagnosticStatus in the diagnostic_updater conventions (``node: task`` names, KeyValue strings)."""

    def fmt(v: Any) -> str:
        if isinstance(v, float):
            return "nan" if math.isnan(v) else f"{v:.6g}"
        return str(v)

    return DiagnosticStatus(
        level=bytes([level]) if isinstance(level, int) else level,
        name=name,
        message=message,
        hardware_id=hardware_id,
        values=[KeyValue(key=k, value=fmt(v)) for k, v in values.items()],
    )


def _spin_until_shutdown(executor: SingleThreadedExecutor, context: Any) -> None:
    """``executor.spin()``; a shutdown that lands while a message is being taken ends it quietly.

    rclpy raises a bare ``RuntimeError`` ("Unable to convert call argument ...") from
    ``take_message`` when Ctrl-C shuts the context down mid-take (seen here: exit code 1 in three
    runs of three of a test that stops the nodes while they drain a backlog). With the context
    still up, the error is real and propagates.
    """
    try:
        executor.spin()
    except ExternalShutdownException:
        pass  # Ctrl-C shut the context down while this executor waited (the side thread of spin_pair)
    except RuntimeError:
        if context.ok():
            raise


def spin(node: Node) -> None:
    """Spin one node with the single-threaded executor (see :func:`drain` for the hot path)."""
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        _spin_until_shutdown(executor, node.context)
    finally:
        executor.shutdown()


def node_help(node_name: str, doc: str, specs: tuple[ParamSpec, ...]) -> str:
    """The text of ``<node> --help``: what it does (its module's docstring), how to set parameters, each parameter."""
    lines = [f"usage: {node_name} [--ros-args [-p NAME:=VALUE]... [--params-file YAML] [-r FROM:=TO]...]", "", doc.strip(), "",
             "parameters (name, default, range or choices, description; config/params.yaml lists them all):"]
    for spec in specs:
        lines.append(f"  {spec.name} = {spec.default!r}  ({spec.domain_text() or 'any'}{', read-only' if spec.read_only else ''}): {spec.description}")
    return "\n".join(lines)


def run_node(make_node: Callable[[], Node], args: list[str] | None = None, help_text: Callable[[], str] | None = None) -> None:
    """The Jazzy ``main()`` of ros2/demos: init, spin, and a clean exit on Ctrl-C or external shutdown.

    A node with an ``io_node`` attribute (a bare sensor subscription node) is spun with it by
    :func:`spin_pair`. ``-h`` / ``--help`` before any ``--ros-args`` prints ``help_text()`` and
    exits 0 without starting the node (ROS itself ignores such arguments: the node would just run).
    """
    argv = sys.argv if args is None else args
    own = argv[1 : argv.index("--ros-args")] if "--ros-args" in argv else argv[1:]
    if help_text is not None and ({"-h", "--help"} & set(own)):
        print(help_text())
        sys.exit(0)
    try:
        _init_quietly(args)
    except UnknownROSArgsError as exc:
        # `--ros-args --help`, a misspelt flag: rcl names them; one line and exit code 2
        print(f"error: unknown ROS argument(s) {exc} after --ros-args (-p NAME:=VALUE, --params-file FILE, -r FROM:=TO; "
              "--help goes before --ros-args)", file=sys.stderr)
        sys.exit(2)
    except RCLError as exc:
        # rcl parses --ros-args (-p values, --params-file) here: a YAML without ros__parameters,
        # a malformed -p; one line and exit code 2, as for a bad value
        print(f"error: invalid parameters: {_rcl_reason(exc)}", file=sys.stderr)
        sys.exit(2)
    node = None
    try:
        try:
            node = make_node()
        except SettingsError as exc:
            # a bad parameter file or -p value: one clear line and exit code 2, not a traceback
            print(f"error: invalid parameters: {exc}", file=sys.stderr)
            rclpy.try_shutdown()
            sys.exit(2)
        node.get_logger().info(node.start_line() if hasattr(node, "start_line") else "started")
        # a full collection over everything imported (numpy, scipy, rclpy: ~78 000 objects) takes
        # ~39 ms here, a latency spike of a whole step budget: move them out of the collector's reach
        gc.collect()
        gc.freeze()
        io_node = getattr(node, "io_node", None)
        if io_node is not None:
            spin_pair(node, io_node)
        else:
            spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        if node is None:
            # Ctrl-C while the node was being built (its kernels loading or compiling): no exit line of its own
            print(f"[{Path(sys.argv[0]).stem}] stopped while starting: nothing was received or published", file=sys.stderr, flush=True)
    finally:
        with exit_watchdog(EXIT_WATCHDOG_S):
            if node is not None and hasattr(node, "exit_line"):
                # printed, not logged: after Ctrl-C the context (and rosout) may be gone already
                print(f"[{node.get_name()}] {node.exit_line()}", file=sys.stderr, flush=True)
            _bounded_teardown(node)


#: how long the middleware may take to tear a stopped node down (s); it takes milliseconds here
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


def _bounded_teardown(node: Node | None) -> None:
    """Destroy the node and shut rclpy down, but never hang the exit on it.

    About once in 5-20 runs of the live tests here, ``destroy_node`` did not return after Ctrl-C
    (the node's work done and its exit line printed; the stack in rclpy's ``destroy_node``): a
    ``ros2 run`` that does not end on Ctrl-C. The teardown runs in a thread; if it has not
    finished within :data:`SHUTDOWN_TIMEOUT_S`, the process says so and exits (code 0: every
    output was published and counted; what is skipped is the middleware's own cleanup, which
    the other participants notice by its lease).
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
    _fields_ = [("interval_s", ctypes.c_long), ("interval_ns", ctypes.c_long), ("value_s", ctypes.c_long), ("value_ns", ctypes.c_long)]


_SIGEV_THREAD = 2
_CLOCK_MONOTONIC = 1


@contextlib.contextmanager
def exit_watchdog(after_s: float, code: int = 0) -> Iterator[bool]:
    """End the process with ``code`` if the body has not ended ``after_s`` from now, even if a thread holds the interpreter lock.

    A stopped node hung in CI (1 full suite run in about 10, after Ctrl-C) where
    :func:`_bounded_teardown`'s timed join could not return. Reproduced here in 1 of 21 runs of the
    live pair with both cores loaded (0 of 37 with one loaded): the teardown thread stood in rclpy's
    ``destroy_node``, at the node handle's ``destroy_when_not_in_use()``, and the main thread in its
    timed join, which could not return: a call into the middleware that blocks while holding the
    interpreter lock stops every Python thread, so no Python-level timeout can end it. Two
    C-level timers can: faulthandler's watchdog writes every thread's stack to stderr (where it
    hung, for a report) a second before a POSIX timer calls ``_exit(code)`` in a thread of its own
    (``SIGEV_THREAD``: ``_exit`` with the timer's value as its argument). Both are cancelled when
    the body ends, so that a caller in the same process goes on. A node ends with 0, as for
    :func:`_bounded_teardown`: every output was published and counted before the stop; a tool
    (``replay_bag``, ``live_demo``) wraps its own teardown with the code it will return. Yields
    whether the timer is armed (Linux); elsewhere only faulthandler's is, which writes the stacks
    and ends the process with code 1.
    """
    libc = None
    timer = ctypes.c_void_p()
    created = armed = False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        event = _SigEvent(sigev_value=code, sigev_signo=0, sigev_notify=_SIGEV_THREAD,
                          sigev_notify_function=ctypes.cast(libc._exit, ctypes.c_void_p).value)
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


def _init_quietly(args: list[str] | None) -> None:
    """``rclpy.init``; what rcl prints to stderr meanwhile is shown only if init succeeds.

    On a bad argument rcl logs its own "[ERROR] [rcl]: Failed to parse global arguments" before
    raising: the error line of :func:`run_node` says the same with the reason.
    """
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as held:
        os.dup2(held.fileno(), 2)
        try:
            rclpy.init(args=args)
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        held.seek(0)
        text = held.read()
    if text:
        sys.stderr.buffer.write(text)
        sys.stderr.flush()


def _rcl_reason(exc: Exception) -> str:
    """Return rcl's argument error without its C source locations (``, at /project/src/...``)."""
    text = str(exc).replace("failed to initialize rcl: ", "")
    return re.sub(r", at /\S+:\d+", "", text).strip()


def spin_pair(node: Node, io_node: Node) -> None:
    """Spin ``io_node`` (the sensor subscription) here and ``node`` (parameters, timers) in a thread."""
    side = SingleThreadedExecutor(context=node.context)
    side.add_node(node)
    thread = threading.Thread(target=_spin_until_shutdown, args=(side, node.context), name=f"{node.get_name()}_params", daemon=True)
    thread.start()
    main = SingleThreadedExecutor(context=node.context)
    main.add_node(io_node)
    try:
        _spin_until_shutdown(main, node.context)
    finally:
        main.shutdown()
        side.shutdown()
        thread.join(timeout=5)


def drain(subscription: Any, msg_type: type, handle: Callable[[Any], None], limit: int = 10000, raw: bool = False) -> int:
    """Take and handle every message already queued on ``subscription``; return how many.

    rclpy's executor rebuilds its wait set for each message it dispatches: with a node's
    parameter services, timer and QoS-event handles that costs about 0.8 ms per Imu message here
    (measured: 48 % of a core at 500 Hz, steps lost at 5x). Taking the queued messages from the
    subscription callback with the same call the executor uses (``handle.take_message``) pays that
    cost once per burst. (rclpy's experimental EventsExecutor delivered no message here.)
    ``raw``: take the CDR bytes (a subscription created with ``raw=True``).
    """
    n = 0
    while n < limit:
        with subscription.handle:
            info = subscription.handle.take_message(msg_type, raw)
        if info is None:
            break
        handle(info[0])
        n += 1
    return n
