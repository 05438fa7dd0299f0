"""Helpers shared by the nodes: their ``main()``, parameters from the catalogue, QoS, diagnostics, stamps."""

from __future__ import annotations

import gc
import math
import os
import re
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any, Callable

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

from running_load.parameters import TIER_TITLES, TIERS, ParamSpec
from running_load.messages.encoding import join_ns, split_ns
from running_load.errors import SettingsError
from running_load.nodes.shutdown import EXIT_WATCHDOG_S, bounded_teardown, exit_watchdog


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
    if (
        isinstance(spec.default, tuple)
        and isinstance(value, (list, tuple))
        and value
        and all(isinstance(v, int) and not isinstance(v, bool) for v in value)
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
        default = (
            Parameter.Type.DOUBLE_ARRAY if spec.default == () else list(spec.default) if is_array else spec.default
        )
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
        node.get_logger().warning(
            f"parameter '{k}' from the parameter overrides matches no parameter of {node.get_name()}"
        )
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
    """Each endpoint's matched count, polled every :attr:`PERIOD_S`; a :func:`matched_line` at INFO on each change.

    DDS matches two endpoints some time after the graph lists them (seconds on a loaded machine),
    and a reliable message sent before the match reaches no one: the line says when a link holds.
    Polled rather than from rclpy's matched events: with those handlers a node may hang in
    ``destroy_node`` after Ctrl-C in a way :func:`bounded_teardown` cannot end (its timed join
    does not return while the interpreter lock is held). Whether the handlers are the cause is
    not known; a poll adds no handle to tear down. Polled on steady time: with ``use_sim_time`` a
    replay's ``/clock`` starts only after the links have matched.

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
    ``take_message`` when Ctrl-C shuts the context down mid-take (as when the nodes are stopped
    while they drain a backlog). With the context still up, the error is real and propagates.
    """
    try:
        executor.spin()
    except ExternalShutdownException:
        pass  # Ctrl-C shut the context down while this executor waited (the side thread of spin_pair)
    except RuntimeError:
        if context.ok():
            raise


def node_help(node_name: str, doc: str, specs: tuple[ParamSpec, ...]) -> str:
    """The text of ``<node> --help``.

    What the node does (its module's docstring), how to set parameters, and each parameter by tier.
    """
    text = re.sub(r":\w+:`~?([^`]+)`", r"\1", doc.strip()).replace("``", "")  # the docstring's markup, for a terminal
    lines = [
        f"usage: {node_name} [--ros-args [-p NAME:=VALUE]... [--params-file YAML] [-r FROM:=TO]...]",
        "",
        text,
        "",
        "parameters (name = default, range or choices, unit; docs/parameters.md and config/params.yaml list them):",
    ]
    for tier in TIERS:
        chosen = [s for s in specs if s.tier == tier]
        if chosen:
            lines += ["", f"  {TIER_TITLES[tier]}:"]
        for spec in chosen:
            ro = ", read-only" if spec.read_only else ""
            lines.append(f"    {spec.name} = {spec.default!r}  ({spec.range_text() or 'any'}{ro}): {spec.description}")
    return "\n".join(lines)


def print_help(args: list[str] | None, node_name: str, doc: str, specs: tuple[ParamSpec, ...]) -> bool:
    """Print the node's ``--help`` when asked before any ``--ros-args``; return whether it was.

    The node then does not start. ROS itself ignores such arguments: without this the node would
    just run.
    """
    argv = sys.argv if args is None else args
    own = argv[1 : argv.index("--ros-args")] if "--ros-args" in argv else argv[1:]
    if {"-h", "--help"} & set(own):
        print(node_help(node_name, doc, specs))
        return True
    return False


def _ros_args(argv: list[str]) -> list[str]:
    """The arguments after ``--ros-args`` (up to a ``--``)."""
    if "--ros-args" not in argv:
        return []
    rest = argv[argv.index("--ros-args") + 1 :]
    return rest[: rest.index("--")] if "--" in rest else rest


def check_params_files(args: list[str] | None, node_name: str) -> None:
    """Exit 2 with one line where a ``--params-file`` holds no section for this node (a misspelt node name).

    rcl applies a file's sections to the nodes they name and ignores the others: a section for
    ``load_estimater`` would leave the node at its defaults without a word. A file shared with other
    nodes is fine as long as it has this node's section (or ``/**``).
    """
    import yaml

    ros = _ros_args(sys.argv if args is None else args)
    name = next((a.split(":=", 1)[1] for k, a in enumerate(ros) if a.startswith("__node:=") and ros[k - 1] == "-r"),
                node_name)
    files = [ros[k + 1] for k, a in enumerate(ros) if a == "--params-file" and k + 1 < len(ros)]
    for path in files:
        try:
            data = yaml.safe_load(Path(path).read_text())
        except (OSError, yaml.YAMLError):
            continue  # rcl says why, in init
        if not isinstance(data, dict):
            continue
        keys = [str(k) for k in data]
        if not any(k.strip("/").split("/")[-1] in (name, "**", "*") for k in keys):
            print(f"error: invalid parameters: parameter file {path} has no section for node {name!r} (its sections: "
                  f"{', '.join(repr(k) for k in keys)}): nothing of it would be applied", file=sys.stderr)
            sys.exit(2)


def init(args: list[str] | None) -> None:
    """``rclpy.init``; bad ``--ros-args`` exit 2 with one line.

    Bad: a misspelt flag, a malformed ``-p``, a YAML without ``ros__parameters``.
    """
    try:
        _init_quietly(args)
    except UnknownROSArgsError as exc:
        print(
            f"error: unknown ROS argument(s) {exc} after --ros-args (-p NAME:=VALUE, --params-file FILE, -r FROM:=TO; "
            "--help goes before --ros-args)",
            file=sys.stderr,
        )
        sys.exit(2)
    except RCLError as exc:
        print(f"error: invalid parameters: {_rcl_reason(exc)}", file=sys.stderr)
        sys.exit(2)


def build(make_node: Callable[[], Node]) -> Node:
    """Build the node; a bad parameter exits 2 with one line, not a traceback."""
    try:
        node = make_node()
    except SettingsError as exc:
        print(f"error: invalid parameters: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        sys.exit(2)
    # a full collection over everything imported (numpy, scipy, rclpy: many thousands of objects)
    # is a latency spike as long as a whole step budget: move them out of the collector's reach
    gc.collect()
    gc.freeze()
    return node


def spin(node: Node) -> None:
    """Log the node's start line and spin it until shutdown.

    With its ``io_node`` (the sensor subscription), if it has one: see :func:`spin_pair`.
    """
    node.get_logger().info(node.start_line() if hasattr(node, "start_line") else "started")
    io_node = getattr(node, "io_node", None)
    if io_node is not None:
        spin_pair(node, io_node)
        return
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        _spin_until_shutdown(executor, node.context)
    finally:
        executor.shutdown()


def stopped_while_starting(node_name: str) -> None:
    """Ctrl-C while the node was being built (its kernels loading or compiling): one line, no traceback."""
    print(f"[{node_name}] stopped while starting: nothing was received or published", file=sys.stderr, flush=True)


def end(node: Node | None) -> None:
    """The node's exit line, then its teardown, which cannot hang the exit (:mod:`running_load.nodes.shutdown`)."""
    with exit_watchdog(EXIT_WATCHDOG_S):
        if node is not None and hasattr(node, "exit_line"):
            # printed, not logged: after Ctrl-C the context (and rosout) may be gone already
            print(f"[{node.get_name()}] {node.exit_line()}", file=sys.stderr, flush=True)
        bounded_teardown(node)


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
    thread = threading.Thread(
        target=_spin_until_shutdown, args=(side, node.context), name=f"{node.get_name()}_params", daemon=True
    )
    thread.start()
    main = SingleThreadedExecutor(context=node.context)
    main.add_node(io_node)
    try:
        _spin_until_shutdown(main, node.context)
    finally:
        main.shutdown()
        side.shutdown()
        thread.join(timeout=5)


def drain(
    subscription: Any, msg_type: type, handle: Callable[[Any], None], limit: int = 10000, raw: bool = False
) -> int:
    """Take and handle every message already queued on ``subscription``; return how many.

    rclpy's executor rebuilds its wait set for each message it dispatches, and with a node's
    parameter services, timer and QoS-event handles that costs more than the message's own work
    at 500 Hz (a replay faster than real time then loses steps). Taking the queued messages from
    the subscription callback with the same call the executor uses (``handle.take_message``)
    pays that cost once per burst. (rclpy's experimental EventsExecutor is no alternative: it
    delivers no message in this setup.)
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
