"""Offline reprocessing of a recorded bag: the live pipeline, run over the bag's messages (no ROS).

It reads with rosbags, runs exactly the path of the nodes (the same checks on each Imu message,
the same detector, the stance through the same message encoding, the same model) and writes the
nodes' output topics with the same types, names and stamps. The I/O goes in chunks where that
gives the same result: a plain MCAP bag is read chunk by chunk (``io.bags.message_runs``), the
Imu messages are decoded 256 at a time as one numpy array and fed with ``push_many``, and the
output messages are appended to rosbags' MCAP storage in batches (``io.bags.write_messages``).
"""

from __future__ import annotations

import contextlib
import itertools
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReader, AnyReaderError

from running_load.errors import RunningLoadError
from running_load.pipeline.fit_pool import FitPool
from running_load.messages.input_gate import NOT_REPORTED, ImuGate
from running_load.messages.topics import IMU_TYPE, OUTPUT_TOPICS, SPEED, TWIST_TYPE, WRENCH_TYPE
from running_load.io.bags import (
    TYPESTORE,
    BagError,
    atomic_bag_writer,
    bag_reader,
    fast_messages,
    message_runs,
    require_bag,
    write_messages,
)
from running_load.messages.cdr import decode_wrench_force
from running_load.messages.imu_cdr import (
    ImuBatch,
    ImuDecodeError,
    ImuSample,
    decode_imu,
    decode_imu_batch,
    imu_frame_id,
)
from running_load.io.salvage import BagReadError, SalvagedMcap, guarded
from running_load.model.base import LoadModel
from running_load.pipeline.steps import StepResult, end_of_recording
from running_load.segmentation import DetectedStance, DetectorSettings, StanceDetector
from running_load.features.step_metrics import RunnerGeometry


class InputError(RunningLoadError):
    """The input bag cannot be processed as asked (missing topic, several candidates, bad type)."""


@dataclass
class ReprocessResult:
    """What one reprocessing produced.

    Attributes:
        steps: every step, in time order (when no sink was given: see :func:`reprocess`).
        reference_t_s / reference_force_n: the reference force, sorted, when asked for (likewise).
        counters: the detector's counters plus the input checks' drops.
        imu_topic: the topic used.
        frame_id: the IMU's frame.
        warmed_up: the detector finished its warm-up (False: the stream was shorter than ``warmup_s``).
        hint: what the detector saw in a stream without steps (:meth:`StanceDetector.stream_hint`).
        converted_from_g: the stream was in g and ``accel_units`` auto converted it (a warning to show).
    """

    steps: list[StepResult] = field(default_factory=list)
    reference_t_s: np.ndarray | None = None
    reference_force_n: np.ndarray | None = None
    counters: dict[str, int] = field(default_factory=dict)
    imu_topic: str = ""
    frame_id: str = ""
    warmed_up: bool = True
    hint: str = ""
    converted_from_g: bool = False


#: IMU messages decoded and pushed at once: one numpy decode and one ``push_many`` per chunk instead
#: of a Python decode and push per message. 256: the sink hears the stream's time every 256
#: messages, and chunks that end there keep every call in the per-message order.
IMU_CHUNK = 256


class ReprocessSink:
    """What a reprocessing hands on while the bag streams, in the bag's order; each method does nothing here.

    Attributes:
        wants_feet: also hand on each foot's force (``reference_topic/left`` and ``/right``, a split plate).
    """

    wants_feet: bool = False

    def step(self, step: StepResult) -> None:
        """One step, fitted (or failed), in time order."""

    def reference(self, t_s: float, force_n: float) -> None:
        """One sample of the reference force (its header stamp, N)."""

    def foot_reference(self, foot: str, t_s: float, force_n: float) -> None:
        """One sample of a foot's force (``L`` or ``R``), when :attr:`wants_feet`."""

    def stream_time(self, t_s: float) -> None:
        """The IMU stream has reached this stamp (every 256 messages)."""

    def messages_read(self, n: int) -> None:
        """``n`` more IMU messages were read (every 5000)."""


class Collect(ReprocessSink):
    """Keeps every step and the reference force (memory grows with the bag): calibration and tests."""

    def __init__(self) -> None:
        self.steps: list[StepResult] = []
        self.reference_t_s: list[float] = []
        self.reference_force_n: list[float] = []

    def step(self, step: StepResult) -> None:
        self.steps.append(step)

    def reference(self, t_s: float, force_n: float) -> None:
        self.reference_t_s.append(t_s)
        self.reference_force_n.append(force_n)


@dataclass(frozen=True)
class ReprocessOptions:
    """How a bag is read and where its outputs go (the algorithm's settings are apart).

    Attributes:
        imu_topic: the sensor_msgs/Imu topic (None: the only one).
        reference_topic: a geometry_msgs/WrenchStamped force plate to hand on (None: none).
        storage: the output bag's storage (``mcap`` or ``sqlite3``).
        keep_going: skip and count messages that do not decode, keep what precedes a damaged
            record, salvage an MCAP bag whose recorder died.
        geometry: leg length and speed for the leg stiffness (a ``speed`` topic in the bag overrides it).
        fit_processes: worker processes that fit ahead (:class:`~running_load.pipeline.fit_pool.FitPool`).
        chunk_messages: IMU messages decoded and fed at once (a divisor of 256; 1: message by message).
    """

    imu_topic: str | None = None
    reference_topic: str | None = None
    storage: str = "mcap"
    keep_going: bool = False
    geometry: RunnerGeometry | None = None
    fit_processes: int = 0
    chunk_messages: int = IMU_CHUNK

    def __post_init__(self) -> None:
        if self.chunk_messages < 1 or 256 % self.chunk_messages:
            raise ValueError(f"chunk_messages must divide 256, got {self.chunk_messages}")


#: why a sample is dropped or rejected, for the one line of a run that kept none
_SAMPLE_REFUSALS = {
    "dropped_units_refused": "the stream is in g while accel_units is mps2",
    "dropped_non_finite": "non-finite values",
    "dropped_duplicate": "duplicate stamps",
    "dropped_out_of_order": "stamps out of order",
    "rejected_zero_stamp": "header stamps of 0 (unset)",
    "rejected_covariance_not_reported": "linear_acceleration_covariance[0] = -1 (acceleration not reported)",
}
#: why a stance is rejected
_STANCE_REFUSALS = {
    "stances_rejected_contact": "contact time outside [min_contact_s, max_contact_s]",
    "stances_rejected_amplitude": "flight-to-peak range below min_range_g",
    "stances_rejected_step": "step time outside [min_step_s, max_step_s]",
    "stances_aborted_gap": "a gap in the samples",
    "stances_rejected_partial": "cut by the end of the recording",
}


#: what to check when a run finds nothing useful, where nothing more specific stands out
CHECK = "check vertical_axis, accel_units, sensor_site and the rate"
#: a running contact lasts this long (s): steps mostly outside it are not running steps (a wrong axis, wrong units)
RUNNING_CONTACT_S = (0.1, 0.5)


def refusal(
    counters: dict[str, int],
    n_steps: int,
    n_estimated: int,
    first_error: str = "",
    warmed_up: bool = True,
    warmup_s: float = 0.0,
    hint: str = "",
) -> str | None:
    """Why a run gave no usable step although it had data, in one line; None when it gave steps.

    A run without a step is an error of its input or settings, not "0 steps" (the tools exit 3 with
    this line): its samples or stances were refused, every fit failed, the stream ended within the
    detector's warm-up (``warmed_up`` False), or nothing in it looked like running. ``hint`` is the
    detector's own reading of the stream (:meth:`~running_load.segmentation.StanceDetector.stream_hint`).
    """
    if n_steps and not n_estimated:
        return f"every one of the {n_steps} stances failed to give an estimate (first: {first_error or 'unknown'})"
    if n_steps:
        return None
    received = counters.get("samples_received", 0)
    check = hint or CHECK
    refused = {k: counters.get(k, 0) for k in _SAMPLE_REFUSALS if counters.get(k, 0)}
    if refused:
        main = max(refused, key=lambda k: refused[k])
        return f"no step: the samples were refused: {_SAMPLE_REFUSALS[main]} ({main} {refused[main]} of {received})"
    rejected = {k: counters.get(k, 0) for k in _STANCE_REFUSALS if counters.get(k, 0)}
    if rejected:
        main = max(rejected, key=lambda k: rejected[k])
        listed = ", ".join(f"{k} {v}" for k, v in rejected.items())
        return f"no step: every stance was rejected: {_STANCE_REFUSALS[main]} ({listed}); {check}"
    if received and not warmed_up:
        return (
            f"no step: the stream ended within the detector's warm-up ({warmup_s:g} s of samples to learn the units, "
            f"rate and gravity; {received} samples came)"
        )
    if received:
        return f"no running step in {received} samples: {check}"
    return None


def only_warming_up(counters: dict[str, int], warmed_up: bool) -> bool:
    """The stream ended within the detector's warm-up and nothing of it was refused: nothing was looked for."""
    refused = any(counters.get(k, 0) for k in (*_SAMPLE_REFUSALS, *_STANCE_REFUSALS))
    return not warmed_up and not refused and counters.get("samples_received", 0) > 0


def implausible_steps(contact_times_s: list[float], hint: str = "") -> str | None:
    """Why a run's steps look impossible (most contact times outside :data:`RUNNING_CONTACT_S`), or None."""
    ct = [c for c in contact_times_s if math.isfinite(c)]
    lo, hi = RUNNING_CONTACT_S
    outside = sum(not lo <= c <= hi for c in ct)
    if len(ct) < 4 or outside <= 0.5 * len(ct):
        return None
    return (
        f"the steps look impossible: {outside} of {len(ct)} contact times lie outside {lo:.2f}-{hi:.2f} s (median "
        f"{sorted(ct)[len(ct) // 2] * 1e3:.0f} ms), where running contacts lie: {hint or CHECK}"
    )


def body_mass_from_reference(
    bag: Path, reference_topic: str, threshold_n: float = 20.0, keep_going: bool = False
) -> tuple[float, int]:
    """The runner's mass from a force plate: over whole steps the mean vertical GRF is M g.

    Streams the reference topic once (constant memory): the force is integrated (trapezoids,
    header stamps) from the first contact's loading (the force rising through ten times
    ``threshold_n`` after a flight below it) to the last one's: a whole number of steps.

    Returns:
        (mass in kg, number of whole steps averaged).

    Raises:
        InputError: no such topic, or fewer than two contacts in the force.
    """
    from running_load.constants import STANDARD_GRAVITY_MPS2

    counters: dict[str, int] = {}
    rises: list[tuple[float, float]] = []  # (stamp, integral so far) at the first and the latest rise
    n_rises = 0
    integral = 0.0
    armed = False
    last: tuple[float, float] | None = None
    with _open_bag(bag, keep_going, counters) as reader:
        conns = [c for c in reader.connections if c.topic == reference_topic]
        if not conns or conns[0].msgtype != WRENCH_TYPE:
            listing = ", ".join(f"{c.topic} ({c.msgtype})" for c in reader.connections) or "none"
            raise InputError(
                f"no {WRENCH_TYPE} topic {reference_topic!r} in the bag to estimate the body mass from; "
                f"topics: {listing}"
            )
        for conn, _t, raw in fast_messages(reader, conns) or reader.messages(connections=conns):
            msg = TYPESTORE.deserialize_cdr(raw, conn.msgtype)
            t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            f = float(msg.wrench.force.z)
            if last is not None and t > last[0]:
                integral += 0.5 * (f + last[1]) * (t - last[0])
                if f < threshold_n:
                    armed = True  # in flight: the next loading is a new contact
                elif armed and f >= 10 * threshold_n:
                    # the same point of every contact (the rise through 10x the threshold): whole steps between
                    armed = False
                    n_rises += 1
                    mark = (t, integral)
                    rises = [rises[0], mark] if rises else [mark]
            last = (t, f)
    if n_rises < 2 or len(rises) < 2 or rises[1][0] <= rises[0][0]:
        raise InputError(
            f"{reference_topic!r} has {n_rises} contacts: too few to estimate the body mass (give --body-mass-kg)"
        )
    mean_n = (rises[1][1] - rises[0][1]) / (rises[1][0] - rises[0][0])
    return mean_n / STANDARD_GRAVITY_MPS2, n_rises - 1


def choose_imu_topic(reader: AnyReader, topic: str | None) -> Any:
    """The IMU connection: the named topic, or the only sensor_msgs/Imu one."""
    listing = ", ".join(f"{c.topic} ({c.msgtype})" for c in reader.connections) or "none"
    if topic is not None:
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            raise InputError(f"no topic {topic!r} in the bag; topics: {listing}")
        if conns[0].msgtype != IMU_TYPE:
            raise InputError(f"topic {topic!r} is {conns[0].msgtype}, not {IMU_TYPE}")
        return conns
    conns = [c for c in reader.connections if c.msgtype == IMU_TYPE]
    if not conns:
        raise InputError(f"no {IMU_TYPE} topic in the bag; topics: {listing}")
    if len({c.topic for c in conns}) > 1:
        raise InputError(f"several {IMU_TYPE} topics ({sorted({c.topic for c in conns})}); choose one with --imu-topic")
    return conns


@contextlib.contextmanager
def _open_bag(bag: Path, keep_going: bool, counters: dict[str, int]) -> Iterator[Any]:
    """Open rosbags' AnyReader on the bag; with ``keep_going``, an MCAP bag it refuses is salvaged.

    Opening parses metadata, summaries and indices that may be damaged in any way, so every
    failure of the open becomes a :class:`BagError` naming its type.
    """
    require_bag(bag)
    try:
        reader = bag_reader(bag)
        reader.open()
    except Exception as exc:  # rosbags' open-time failure types on damaged files are open-ended
        error = BagError(f"cannot read bag {bag}: {type(exc).__name__}: {exc}")
        salvaged = None
        if keep_going and Path(bag).is_dir():
            with contextlib.suppress(BagError):  # no MCAP file: nothing to salvage, the open's error stands
                salvaged = SalvagedMcap(Path(bag))
        if salvaged is None or not any(c.msgcount for c in salvaged.connections):
            if not keep_going and (Path(bag).suffix == ".mcap" or any(Path(bag).glob("*.mcap"))):
                error = BagError(f"{error}; --keep-going salvages what a damaged MCAP file still holds")
            raise error from exc
        counters["salvaged_truncated_bag"] = 1
        yield salvaged
        return
    try:
        yield reader
    finally:
        reader.close()


def _decode_one(conn: Any, t_rec: int, raw: bytes, counters: dict[str, int], keep_going: bool) -> ImuSample | None:
    """One Imu message by :func:`decode_imu`, or None.

    A message that does not decode is counted (``undecodable_messages``) and, without
    ``keep_going``, ends the run with its one line.
    """
    try:
        return decode_imu(raw, TYPESTORE)
    except ImuDecodeError as exc:
        counters["undecodable_messages"] += 1
        if not keep_going:
            raise InputError(f"an {conn.topic} message at record time {t_rec} ns does not decode: {exc}") from exc
        return None


def _decode_chunk(
    chunk: list[tuple[Any, int, bytes]], counters: dict[str, int], keep_going: bool
) -> tuple[np.ndarray, ImuBatch] | None:
    """The chunk's samples (one numpy decode, :func:`decode_imu` for the rows it leaves) and which rows decoded.

    A message that does not decode is counted (``undecodable_messages``) and, without
    ``keep_going``, ends the run with its one line, as message by message.
    """
    raws = [raw for _, _, raw in chunk]
    batch = decode_imu_batch(raws) if len(raws) > 1 else None
    n = len(raws)
    if batch is None:
        batch = ImuBatch(
            np.zeros(n, dtype=bool),
            np.zeros(n, dtype=np.int64),
            np.zeros((n, 3)),
            np.zeros(n),
            np.zeros((n, 4)),
            np.zeros(n),
            np.zeros((n, 3)),
            np.zeros(n),
        )
    ok = batch.decoded.copy()
    for k in np.flatnonzero(~ok).tolist():
        s = _decode_one(*chunk[k], counters, keep_going)
        if s is None:
            continue
        ok[k] = True
        batch.stamp_ns[k] = s.stamp_ns
        batch.accel[k], batch.accel_cov0[k] = s.accel, s.accel_cov0
        batch.orientation[k], batch.orientation_cov0[k] = s.orientation, s.orientation_cov0
        batch.gyro[k], batch.gyro_cov0[k] = s.gyro, s.gyro_cov0
    if not ok.any():
        return None
    return ok, batch


def reprocess(
    bag: Path,
    output_bag: Path | None,
    detector_settings: DetectorSettings,
    model: LoadModel,
    body_mass_kg: float | None,
    options: ReprocessOptions | None = None,
    sink: ReprocessSink | None = None,
) -> ReprocessResult:
    """Run the live pipeline over a bag, write the nodes' outputs to ``output_bag`` and hand the steps to ``sink``.

    Uses the header stamps (sensor time) for everything; the record time only orders the reading.

    Streaming: what grows with the bag's length goes to ``sink`` as it comes (steps, reference
    samples, the stream's progress). With no sink, or a :class:`Collect`, the result also holds
    every step and the sorted reference force.

    IMU messages are decoded and fed to the detector in chunks (``options.chunk_messages``), cut
    before every other message: the steps, the sink's calls and the output bag are those of a
    message-by-message run. With ``options.fit_processes`` > 0 the fits run ahead in worker
    processes; every output and call comes in the serial run's order, with the same values.

    With ``options.keep_going``: a message that does not decode is skipped and counted
    (``undecodable_messages``); a bag whose records cannot be read past some point keeps what came
    before (``read_errors``); an MCAP bag that rosbags cannot open at all (no footer: the recorder
    died) is salvaged record by record (``salvaged_truncated_bag``, :mod:`running_load.io.salvage`).

    Raises:
        BagError: the bag cannot be opened or read (truncated, corrupt, empty of messages).
        InputError: no usable IMU topic, or a message that does not decode (unless ``keep_going``).
    """
    opts = options or ReprocessOptions()
    out_sink = Collect() if sink is None else sink
    imu_topic, reference_topic, keep_going = opts.imu_topic, opts.reference_topic, opts.keep_going
    chunk_messages = opts.chunk_messages
    res = ReprocessResult()
    detector = StanceDetector(detector_settings)
    gate = ImuGate(detector)
    counters = {
        "imu_messages": 0,
        **gate.counters(),
        "undecodable_messages": 0,
        "read_errors": 0,
        "salvaged_truncated_bag": 0,
        "stances_unfinished_at_end": 0,
    }
    # the speed topic, where the bag has one, overrides the parameter from its first message (as live)
    current = {"geometry": opts.geometry}
    fits = FitPool(model, body_mass_kg, opts.fit_processes)
    try:
        with _open_bag(bag, keep_going, counters) as reader:
            imu_conns = choose_imu_topic(reader, imu_topic)
            res.imu_topic = imu_conns[0].topic
            ref_conns = []
            foot_of: dict[str, str] = {}
            if reference_topic is not None:
                ref_conns = [c for c in reader.connections if c.topic == reference_topic]
                if not ref_conns:
                    listing = ", ".join(f"{c.topic} ({c.msgtype})" for c in reader.connections)
                    raise InputError(f"no reference topic {reference_topic!r} in the bag; topics: {listing}")
                if ref_conns[0].msgtype != WRENCH_TYPE:
                    raise InputError(
                        f"reference topic {reference_topic!r} is {ref_conns[0].msgtype}, not {WRENCH_TYPE}"
                    )
                if out_sink.wants_feet:
                    # a split plate: each foot's force beside the total (import_trc, import_csv write them)
                    feet = {f"{reference_topic}/left": "L", f"{reference_topic}/right": "R"}
                    foot_conns = [c for c in reader.connections if c.topic in feet and c.msgtype == WRENCH_TYPE]
                    if len(foot_conns) == 2:
                        foot_of = {c.topic: feet[c.topic] for c in foot_conns}
                        ref_conns = [*ref_conns, *foot_conns]
            output = atomic_bag_writer(output_bag, opts.storage) if output_bag is not None else contextlib.nullcontext()
            with output as writer:
                out_conns = {}
                if writer is not None:
                    out_conns["imu"] = writer.add_connection(res.imu_topic, IMU_TYPE, typestore=TYPESTORE)
                    for topic in OUTPUT_TOPICS:
                        out_conns[topic.name] = writer.add_connection(topic.name, topic.msgtype, typestore=TYPESTORE)

                def fitted(step: StepResult, messages: list[tuple[str, int, bytes]]) -> None:
                    out_sink.step(step)
                    if writer is not None:
                        write_messages(writer, [(out_conns[topic], ns, data) for topic, ns, data in messages])

                def emit(detected: list[DetectedStance]) -> None:
                    for d in detected:
                        fits.submit(d, current["geometry"], res.frame_id, writer is not None, fitted)

                pending: list[tuple[Any, int, bytes]] = []  # IMU messages read, not yet decoded

                def flush_imu() -> None:
                    """Decode the pending IMU messages as one chunk and feed the admitted ones to the detector."""
                    if not pending:
                        return
                    chunk = pending[:]
                    pending.clear()
                    feed(chunk, counters["imu_messages"])

                def feed_one(conn: Any, t_rec: int, raw: bytes, n_end: int) -> None:
                    """One message (the ``n_end``-th IMU message) as the nodes take it: no array work for one row."""
                    s = _decode_one(conn, t_rec, raw, counters, keep_going)
                    if s is None:
                        return
                    if writer is not None:
                        fits.call(writer.write, out_conns["imu"], t_rec, raw)
                    if not res.frame_id:
                        res.frame_id = imu_frame_id(raw)
                    if not gate.admit(s.stamp_ns, s.accel_cov0):  # the node's gate
                        return
                    q = s.orientation if gate.uses_orientation(s.orientation_cov0) else None
                    w = s.gyro if gate.uses_gyro(s.gyro_cov0) else None
                    emit(detector.push(s.stamp_ns * 1e-9, s.accel, q, w))
                    if n_end % 256 == 0:
                        fits.call(out_sink.stream_time, s.stamp_ns * 1e-9)

                def feed(chunk: list[tuple[Any, int, bytes]], n_end: int) -> None:
                    """Decode a chunk (its last message the ``n_end``-th IMU message) and feed the detector."""
                    if len(chunk) == 1:
                        feed_one(*chunk[0], n_end)
                        return
                    if not res.frame_id and not all(imu_frame_id(raw) for _, _, raw in chunk):
                        # an empty frame_id: the first one that is not empty names the frame from its
                        # message on, so this chunk goes message by message (a stream that never names one)
                        for k, message in enumerate(chunk):
                            feed([message], n_end - len(chunk) + 1 + k)
                        return
                    rows = _decode_chunk(chunk, counters, keep_going)
                    if rows is None:
                        return
                    ok, b = rows
                    first = int(np.argmax(ok))
                    if writer is not None:
                        fits.call(
                            write_messages,
                            writer,
                            [(out_conns["imu"], chunk[k][1], chunk[k][2]) for k in np.flatnonzero(ok).tolist()],
                        )
                    if not res.frame_id:
                        res.frame_id = imu_frame_id(chunk[first][2])
                    # the node's gate: refused messages are counted by the gate itself, one by one (few)
                    refused = ok & ((b.stamp_ns == 0) | (b.accel_cov0 == NOT_REPORTED))
                    for k in np.flatnonzero(refused).tolist():
                        gate.admit(int(b.stamp_ns[k]), float(b.accel_cov0[k]))
                    admitted = ok & ~refused
                    use_q = (b.orientation_cov0 != NOT_REPORTED) & detector.settings.use_orientation
                    use_w = b.gyro_cov0 != NOT_REPORTED
                    idx = np.flatnonzero(admitted)
                    if len(idx):
                        # runs of messages whose orientation and gyro are used alike: one push_many each
                        kind = use_q[idx].astype(np.int8) * 2 + use_w[idx].astype(np.int8)
                        cuts = np.flatnonzero(np.diff(kind)) + 1
                        t_s = b.stamp_ns * 1e-9  # as the per-message path: int ns to float, times 1e-9
                        for run in np.split(idx, cuts):
                            q = b.orientation[run] if use_q[run[0]] else None
                            w = b.gyro[run] if use_w[run[0]] else None
                            emit(detector.push_many(t_s[run], b.accel[run], q, w))
                    # the IMU stream's progress at every 256th message, as feed_one reports it
                    last = len(chunk) - 1
                    if n_end % 256 == 0 and admitted[last]:
                        fits.call(out_sink.stream_time, int(b.stamp_ns[last]) * 1e-9)

                speed_conns = [c for c in reader.connections if c.topic == SPEED.name and c.msgtype == TWIST_TYPE]
                wanted = [*imu_conns, *ref_conns, *speed_conns]

                def other(conn: Any, t_rec: int, raw: bytes) -> None:
                    """A speed or force message (the IMU samples before it went first: the bag's time order is kept)."""
                    if conn.msgtype == TWIST_TYPE:
                        try:
                            v = TYPESTORE.deserialize_cdr(raw, conn.msgtype).twist.linear
                        except Exception as exc:  # rosbags raises several types for malformed bytes
                            counters["undecodable_messages"] += 1
                            if not keep_going:
                                raise InputError(
                                    f"a {conn.topic} message at record time {t_rec} ns does not decode: {exc}"
                                ) from exc
                            return
                        speed = float(np.sqrt(v.x * v.x + v.y * v.y + v.z * v.z))
                        if np.isfinite(speed):
                            leg = current["geometry"].leg_length_m if current["geometry"] is not None else 0.0
                            current["geometry"] = RunnerGeometry(leg, speed)
                        return
                    decoded = decode_wrench_force(raw)
                    if decoded is None:  # not the plain layout: rosbags decodes it or says why not
                        try:
                            msg = TYPESTORE.deserialize_cdr(raw, conn.msgtype)
                        except Exception as exc:  # rosbags raises several types for malformed bytes
                            counters["undecodable_messages"] += 1
                            if not keep_going:
                                raise InputError(
                                    f"a {conn.topic} message at record time {t_rec} ns does not decode: {exc}"
                                ) from exc
                            return
                        decoded = (
                            msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec,
                            float(msg.wrench.force.z),
                        )
                    t_ref, force_n = decoded[0] * 1e-9, decoded[1]
                    if conn.topic in foot_of:
                        fits.call(out_sink.foot_reference, foot_of[conn.topic], t_ref, force_n)
                        return
                    fits.call(out_sink.reference, t_ref, force_n)

                # the same messages in the same order, as runs of one topic: a plain MCAP bag's chunk
                # by chunk (an IMU run is cut into the decoding chunks here, not message by message)
                runs = guarded(message_runs(reader, wanted), bag, size=lambda run: len(run[1]))
                while True:
                    try:
                        conn, stamps, raws = next(runs)
                    except StopIteration:
                        break
                    except BagReadError:
                        if not keep_going:
                            raise
                        counters["read_errors"] += 1  # the rest of the bag is unreadable: keep what came before
                        break
                    if conn.msgtype != IMU_TYPE:
                        flush_imu()
                        for t_rec, raw in zip(stamps, raws):
                            other(conn, t_rec, raw)
                        continue
                    i, n = 0, len(raws)
                    while i < n:
                        # up to the next decoding chunk's end: the messages a message-by-message loop
                        # would have gathered before its flush
                        count = counters["imu_messages"]
                        take = min(n - i, chunk_messages - count % chunk_messages)
                        pending.extend(zip(itertools.repeat(conn, take), stamps[i : i + take], raws[i : i + take]))
                        counters["imu_messages"] = count + take
                        for _ in range((count + take) // 5000 - count // 5000):
                            out_sink.messages_read(5000)
                        i += take
                        if counters["imu_messages"] % chunk_messages == 0:
                            flush_imu()
                flush_imu()
                fits.finish()
                # a recording ends: a live node never ends, so it never emits what only the
                # detector's flush would complete; neither does this (same steps live and offline)
                counters["stances_unfinished_at_end"] = end_of_recording(detector)
    except (AnyReaderError, OSError) as exc:
        raise BagError(f"cannot read bag {bag}: {type(exc).__name__}: {exc}") from exc
    finally:
        fits.close()
    if fits.lost_workers:
        counters["fit_processes_lost"] = fits.lost_workers
    if counters["imu_messages"] == 0:
        raise BagError(f"bag {bag} holds no message on {res.imu_topic}")
    counters.update(gate.counters())
    counters.update(detector.counters.as_dict())
    res.counters = counters
    res.warmed_up = detector.status.warmed_up
    res.hint = detector.stream_hint()
    res.converted_from_g = detector.status.units_converted and detector_settings.accel_units == "auto"
    if isinstance(out_sink, Collect):
        res.steps = out_sink.steps
        if out_sink.reference_t_s:
            order = np.argsort(out_sink.reference_t_s)
            res.reference_t_s = np.asarray(out_sink.reference_t_s)[order]
            res.reference_force_n = np.asarray(out_sink.reference_force_n)[order]
    return res
