"""rosbag2 reading and writing with rosbags (no ROS installation needed).

Writes go through a temporary folder beside the output, renamed into place when complete, so an
interrupted run leaves no half bag under the output name. For the offline reprocessing's volume
(hundreds of thousands of messages a bag) two paths skip rosbags' per-message work and give what
it gives: :func:`fast_messages` reads a plain MCAP bag chunk by chunk, :func:`write_messages`
appends many messages to rosbags' MCAP storage at once (the same file, byte for byte).
"""

from __future__ import annotations

import functools
import itertools
import heapq
import math
import operator
import os
import shutil
import struct
from collections import Counter, defaultdict
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag2 import Reader as Rosbag2Reader
from rosbags.rosbag2 import ReaderError as Rosbag2ReaderError
from rosbags.rosbag2 import CompressionMode, StoragePlugin, Writer, WriterError
from rosbags.rosbag2.reader import DirectoryReader
from rosbags.rosbag2.storage_mcap import (
    McapReader,
    McapWriter,
    PendingChunk,
    decompress,
    msgsrc,
    write_record,
    write_string,
    write_uint16,
    write_uint32,
    write_uint64,
)
from rosbags.typesys import Stores, get_typestore

from running_load.messages.encoding import split_ns
from running_load.errors import DataFormatError, RunningLoadError
from running_load.messages.topics import IMU_TYPE, WRENCH_TYPE

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}


class BagError(RunningLoadError):
    """A bag cannot be read or written as asked (the message names the bag and the problem)."""


def _time(ns: int) -> Any:
    sec, nsec = split_ns(ns)
    return TYPESTORE.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)


def header_message(ns: int, frame_id: str) -> Any:
    """A std_msgs/Header stamped at ``ns`` (integer nanoseconds)."""
    return TYPESTORE.types["std_msgs/msg/Header"](stamp=_time(ns), frame_id=frame_id)


def imu_message(stamp_ns: int, accel: tuple[float, float, float], frame_id: str, accel_cov0: float = 0.0) -> Any:
    """A sensor_msgs/Imu with linear acceleration only (orientation and rate marked not reported).

    ``accel_cov0`` is ``linear_acceleration_covariance[0]``: 0 (unknown covariance) by default, -1
    for a sensor that reports no acceleration (REP-145), which the tools refuse.
    """
    t = TYPESTORE.types
    v3 = t["geometry_msgs/msg/Vector3"]
    cov_unknown = np.zeros(9)
    cov_unknown[0] = -1.0  # REP-145: not reported
    return t[IMU_TYPE](
        header=header_message(stamp_ns, frame_id),
        orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=cov_unknown.copy(),
        angular_velocity=v3(x=0.0, y=0.0, z=0.0),
        angular_velocity_covariance=cov_unknown.copy(),
        linear_acceleration=v3(x=float(accel[0]), y=float(accel[1]), z=float(accel[2])),
        linear_acceleration_covariance=np.array([accel_cov0] + [0.0] * 8),
    )


def wrench_message(stamp_ns: int, force_z_n: float, frame_id: str) -> Any:
    """A geometry_msgs/WrenchStamped with ``force.z`` only."""
    t = TYPESTORE.types
    v3 = t["geometry_msgs/msg/Vector3"]
    return t[WRENCH_TYPE](
        header=header_message(stamp_ns, frame_id),
        wrench=t["geometry_msgs/msg/Wrench"](
            force=v3(x=0.0, y=0.0, z=float(force_z_n)), torque=v3(x=0.0, y=0.0, z=0.0)
        ),
    )


@contextmanager
def atomic_bag_writer(output: str | Path, storage: str = "mcap") -> Iterator[Writer]:
    """A rosbags Writer on a temporary folder, renamed to ``output`` only when closed cleanly.

    Raises:
        BagError: ``output`` exists, or the storage is unknown.
    """
    out = Path(output)
    if storage not in STORAGES:
        raise BagError(f"storage must be one of {sorted(STORAGES)}, got {storage!r}")
    if out.exists():
        raise BagError(f"output {out} exists; refusing to overwrite it")
    # the bag is written under its final name inside a hidden folder beside the output, so that
    # its files carry the right names, then moved into place in one rename
    tmp_root = out.parent / f".{out.name}.partial-{os.getpid()}"
    shutil.rmtree(tmp_root, ignore_errors=True)
    tmp_root.mkdir(parents=True)
    tmp = tmp_root / out.name
    writer = Writer(tmp, version=9, storage_plugin=STORAGES[storage])
    try:
        writer.open()
        yield writer
        writer.close()
        os.replace(tmp, out)
    except BaseException:
        try:
            writer.close()
        except Exception:  # the original error matters, not the cleanup's
            pass
        raise
    finally:
        shutil.rmtree(tmp_root, ignore_errors=True)


#: an MCAP message record's head: opcode 0x05, record length, channel id, sequence, log and publish time
_MCAP_MESSAGE_HEAD = struct.Struct("<BQHIQQ")
#: rosbags' McapWriter closes its chunk after the message that takes it past this many bytes
_MCAP_CHUNK_BYTES = 2**20
#: a mixed batch's runs of one topic and length at least this long are written as arrays
_MIN_RUN = 16


def write_messages(writer: Writer, messages: Sequence[tuple[Any, int, bytes]]) -> None:
    """Write ``(connection, timestamp ns, CDR bytes)`` in order: the bag ``writer.write`` one by one would write.

    Why: rosbags' per-message ``write`` builds each MCAP record through a ``BytesIO`` and five
    small writes, a cost that adds up over the hundreds of thousands of messages of a
    reprocessing's output bag. Into rosbags' own uncompressed MCAP storage (the pinned 0.11.9) this
    appends the same records, index entries and statistics for many messages at once, closing
    each chunk after the same message as ``write`` does, so the file is byte for byte the same
    (``test_bag_io.py`` compares them); any other storage or compression goes through ``write``.
    ``lab/benchmarks/bench_reprocess.py`` times both ways.
    """
    storage = writer.storage
    if type(storage) is not McapWriter or writer.compression_mode != CompressionMode.NONE:
        for conn, ns, data in messages:
            writer.write(conn, ns, data)
        return
    n = len(messages)
    conn0, _, data0 = messages[0] if n else (None, 0, b"")
    # one topic and one length (a chunk of a sensor's messages): the records as one numpy array
    uniform = n > 1 and all(c is conn0 and len(d) == len(data0) for c, _, d in messages)
    if not uniform and n > 2 * _MIN_RUN:
        # a mix (a step's messages: the stance, the summary, the peaks, then one force sample per
        # model sample): its long runs of one topic and length go the array way, one after the other
        keys = [(id(c), len(d)) for c, _, d in messages]
        cuts = [0, *(k for k in range(1, n) if keys[k] != keys[k - 1]), n]
        if any(j - i >= _MIN_RUN for i, j in zip(cuts, cuts[1:])):
            start = 0
            for i, j in zip(cuts, cuts[1:]):
                if j - i >= _MIN_RUN:
                    if start < i:
                        write_messages(writer, messages[start:i])
                    write_messages(writer, messages[i:j])
                    start = j
            if start < n:
                write_messages(writer, messages[start:])
            return
    for conn in [conn0] if uniform else {id(c): c for c, _, _ in messages}.values():
        if conn not in writer.connections:
            raise WriterError(f"Tried to write to unknown connection {conn!r}.")  # as rosbags' write
    i = 0
    while i < n:
        chunk = storage.chunk
        pos = chunk.bio.tell()
        if uniform:
            size = 31 + len(data0)
            # write() closes the chunk after the first message that ends past the limit
            room = (_MCAP_CHUNK_BYTES - pos) // size + 1 if pos <= _MCAP_CHUNK_BYTES else 1
            j = min(n, i + room)
            stamps = [ns for _, ns, _ in messages[i:j]]
            records = np.zeros(j - i, dtype=_mcap_message_dtype(len(data0)))
            records["op"], records["length"], records["channel"] = 0x05, 22 + len(data0), conn0.id
            records["log_time"] = records["publish_time"] = np.array(stamps, dtype="<u8")
            records["data"] = np.frombuffer(b"".join([d for _, _, d in messages[i:j]]), dtype=records.dtype["data"])
            chunk.bio.write(records.tobytes())
            chunk.msgs[conn0.id].extend(zip(stamps, range(pos, pos + size * (j - i), size)))
            pos += size * (j - i)
            counts = {conn0.id: j - i}
        else:
            parts: list[bytes] = []
            j = i
            while j < n:
                conn, ns, data = messages[j]
                chunk.msgs[conn.id].append((ns, pos))
                parts.append(_MCAP_MESSAGE_HEAD.pack(0x05, 22 + len(data), conn.id, 0, ns, ns))
                parts.append(data)
                pos += 31 + len(data)
                j += 1
                if pos > _MCAP_CHUNK_BYTES:
                    break
            chunk.bio.write(b"".join(parts))
            stamps = [ns for _, ns, _ in messages[i:j]]
            counts = Counter(conn.id for conn, _, _ in messages[i:j])
        lo, hi = min(stamps), max(stamps)
        chunk.message_start_time = min(lo, chunk.message_start_time)
        chunk.message_end_time = max(hi, chunk.message_end_time)
        storage.message_start_time = min(lo, storage.message_start_time)
        storage.message_end_time = max(hi, storage.message_end_time)
        writer.min_timestamp = min(lo, writer.min_timestamp)
        writer.max_timestamp = max(hi, writer.max_timestamp)
        for cid, count in counts.items():
            storage.channel_stats[cid] += count
            writer.counts[cid] += count
        if pos > _MCAP_CHUNK_BYTES:
            _close_chunk(storage)
        i = j


@functools.lru_cache(maxsize=8)
def _mcap_message_dtype(data_bytes: int) -> np.dtype:
    """An MCAP message record (packed, little endian) holding ``data_bytes`` of message."""
    return np.dtype([
        ("op", "u1"),
        ("length", "<u8"),
        ("channel", "<u2"),
        ("sequence", "<u4"),
        ("log_time", "<u8"),
        ("publish_time", "<u8"),
        ("data", np.void, data_bytes),
    ])


def _close_chunk(storage: McapWriter) -> None:
    """The ``McapWriter.close_chunk`` of rosbags 0.11.9, each message index packed at once (the same bytes).

    Its two small writes per indexed message are a large share of the batched writes' time.
    """
    chunk = storage.chunk
    rec = BytesIO()
    write_uint64(rec, chunk.message_start_time)
    write_uint64(rec, chunk.message_end_time)
    write_uint64(rec, chunk.bio.tell())
    write_uint32(rec, 0)
    compressed = storage.compressor(chunk.bio.getvalue())
    write_string(rec, storage.compression)
    write_uint64(rec, len(compressed))
    rec.write(compressed)
    chunk_start = storage.bio.tell()
    write_record(storage.bio, 0x06, rec)
    chunk_end = storage.bio.tell()
    offsets: list[tuple[int, int]] = []
    for cid, msgs in chunk.msgs.items():
        offsets.append((cid, storage.bio.tell()))
        rec = BytesIO()
        write_uint16(rec, cid)
        write_uint32(rec, len(msgs) * 16)
        rec.write(np.array(msgs, dtype="<u8").tobytes())  # (time, offset) pairs, as written one by one
        write_record(storage.bio, 0x07, rec)
    rec = BytesIO()
    write_uint64(rec, chunk.message_start_time)
    write_uint64(rec, chunk.message_end_time)
    write_uint64(rec, chunk_start)
    write_uint64(rec, chunk_end - chunk_start)
    write_uint32(rec, len(offsets) * 10)
    for cid, offset in offsets:
        write_uint16(rec, cid)
        write_uint64(rec, offset)
    write_uint64(rec, storage.bio.tell() - chunk_end)
    write_string(rec, storage.compression)
    write_uint64(rec, len(compressed))
    write_uint64(rec, chunk.bio.tell())
    storage.chunks.append(rec)
    storage.chunk = PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))


def write_recording_bag(
    output: str | Path,
    t_s: npt.ArrayLike,
    accel_mps2: npt.ArrayLike,
    force_n: npt.ArrayLike | None = None,
    frame_id: str = "imu",
    storage: str = "mcap",
    imu_topic: str = "imu",
    force_topic: str = "force_plate",
) -> int:
    """Write an IMU recording (and a reference force at the same stamps) as a bag; record time = header stamp.

    Returns:
        The number of messages written.
    """
    t = np.asarray(t_s, dtype=float)
    forces = [] if force_n is None else [ForceSeries(force_topic, t, np.asarray(force_n, dtype=float), frame_id)]
    return write_lab_bag(output, t, accel_mps2, forces=forces, frame_id=frame_id, storage=storage, imu_topic=imu_topic)


#: files a user may hand a bag tool by mistake, and the tool that takes them
NOT_A_BAG = {
    ".csv": "a CSV export: {p} (`estimate_csv {p}` estimates it; `import_csv {p} -o BAG` makes a bag of it)",
    ".trc": (
        "an OpenSim marker file: {p} (`import_trc {p} MOT -o BAG --site sacrum --body-mass-kg KG` makes a bag of it)"
    ),
    ".mot": (
        "an OpenSim force file: {p} (`import_trc TRC {p} -o BAG --site sacrum --body-mass-kg KG` makes a bag of it)"
    ),
}


def require_bag(path: str | Path) -> None:
    """Raise :class:`BagError` in the tools' words when ``path`` cannot be a bag.

    No file or folder there; a file another tool takes (:data:`NOT_A_BAG`); a folder that holds
    neither a rosbag2 ``metadata.yaml`` nor a storage file (``.mcap``, ``.db3``). Anything else is
    left to the reader, whose errors name what it found.
    """
    p = Path(path)
    if not p.exists():
        raise BagError(f"no such bag (file or folder): {path}")
    hint = NOT_A_BAG.get(p.suffix.lower()) if p.is_file() else None
    if hint:
        raise BagError(f"not a bag but {hint.format(p=path)}")
    if (
        p.is_dir()
        and not (p / "metadata.yaml").is_file()
        and not any(q.suffix in (".mcap", ".db3") for q in p.iterdir() if q.is_file())
    ):
        raise BagError(f"not a bag (a folder without metadata.yaml, .mcap or .db3 file): {path}")


def bag_reader(path: str | Path) -> AnyReader:
    """Return rosbags' AnyReader on a bag (not opened), a rosbag2 folder whatever its name.

    AnyReader takes every ``*.bag`` path for a ROS 1 bag file; ``import_csv -o run.bag`` and
    ``reprocess_bag`` write rosbag2 folders under the name they are given, so a folder is
    read as rosbag2 here (``run.bag/metadata.yaml``).

    Raises:
        AnyReaderError, FileNotFoundError: as AnyReader.
    """
    p = Path(path)
    reader = AnyReader([p], default_typestore=TYPESTORE)
    if not reader.is2 and p.is_dir():
        try:
            reader.readers = [Rosbag2Reader(p)]
        except Rosbag2ReaderError as exc:
            raise AnyReaderError(*exc.args) from None
        reader.is2 = True
    return reader


def fast_messages(reader: AnyReader, connections: Sequence[Any]) -> Iterator[tuple[Any, int, bytes]] | None:
    """``reader.messages(connections=connections)`` of a plain rosbag2 MCAP bag, read chunk by chunk; None otherwise.

    The messages of :func:`fast_message_runs`, one by one.
    """
    runs = fast_message_runs(reader, connections)
    if runs is None:
        return None
    return (m for conn, stamps, raws in runs for m in zip(itertools.repeat(conn), stamps, raws))


#: a run of messages of one connection, in the bag's order: (connection, log times ns, bytes)
MessageRun = tuple[Any, list[int], list[bytes]]


def message_runs(reader: AnyReader, connections: Sequence[Any]) -> Iterator[MessageRun]:
    """The messages of ``reader.messages(connections=connections)`` as runs of one connection each.

    A plain MCAP bag's runs come a chunk's records at a time (:func:`fast_message_runs`: a
    sensor's run of messages costs one step of the caller's loop, not one per message); any
    other bag's messages come as runs of one.
    """
    runs = fast_message_runs(reader, connections)
    if runs is not None:
        return runs
    return ((conn, [t], [raw]) for conn, t, raw in reader.messages(connections=connections))


def fast_message_runs(reader: AnyReader, connections: Sequence[Any]) -> Iterator[MessageRun] | None:
    """The messages of a plain rosbag2 MCAP bag, read chunk by chunk, as runs of one connection; None for other bags.

    The messages are ``reader.messages(connections=connections)``'s, in its order.
    Why: rosbags reads a message through two ``BytesIO`` objects, a named tuple and three
    generators (sort within the chunk, merge across chunks, merge across files, merge across
    bags), a per-message cost that adds up over the hundreds of thousands of messages of a bag;
    the ``mcap`` library's reader is slower still, in time order and in file order. Here each
    chunk is decompressed by rosbags and its message records walked directly, runs of records of
    one size read as one numpy array; the order is rosbags': each chunk's messages sorted by log
    time (stable), chunks concatenated, which equals rosbags' merge when no chunk starts before
    the previous one ends (checked; otherwise None). A chunk whose records do not parse goes
    through rosbags' own chunk reader, so a damaged chunk raises rosbags' error at the same
    message. None (use ``reader.messages``): several bags or files, per-message compression, no
    chunk index, overlapping chunks, another storage.
    """
    if (
        not isinstance(reader, AnyReader)
        or len(reader.readers) != 1
        or not isinstance(reader.readers[0], Rosbag2Reader)
    ):
        return None
    directory = getattr(reader.readers[0], "storage", None)
    if (
        type(directory) is not DirectoryReader
        or directory.metadata.compression_mode == "message"
        or len(directory.storages) != 1
    ):
        return None
    storage = directory.storages[0]
    if type(storage) is not McapReader or not storage.chunks or storage.bio is None:
        return None
    # the connection mapping of rosbags' DirectoryReader.messages
    connmap: dict[int, Any] = {}
    for x in storage.connections:
        match = next(
            (
                y
                for y in connections
                if y.topic == x.topic
                and y.msgtype == x.msgtype
                and y.ext == x.ext
                and (not x.digest or not y.digest or y.digest == x.digest)
            ),
            None,
        )
        if match is not None:
            connmap[x.id] = match
    chunks = [c for c in storage.chunks if any(c.channel_count.get(cid, 0) for cid in connmap)]
    for a, b in zip(chunks, chunks[1:]):
        if b.message_start_time < a.message_end_time or b.chunk_start_offset <= a.chunk_start_offset:
            return None
    return _chunked_runs(storage, chunks, connmap)


def _chunked_runs(storage: McapReader, chunks: list[Any], connmap: dict[int, Any]) -> Iterator[MessageRun]:
    bio = storage.bio
    for chunk in chunks:
        bio.seek(chunk.chunk_start_offset + 9 + 24)
        (crc,) = struct.unpack("<I", bio.read(4))
        bio.seek(chunk.chunk_start_offset + 9 + 40 + len(chunk.compression))
        data = decompress(bio.read(chunk.compressed_size), chunk.compression, chunk.uncompressed_size, crc)
        found = _chunk_records(data, connmap, chunk.message_start_time, chunk.message_end_time + 1)
        if found is None:  # rosbags' reading of this chunk: its error, or what it reads
            storage_conns = {
                storage_conn.id: storage_conn for storage_conn in storage.connections if storage_conn.id in connmap
            }
            source = msgsrc(chunk, storage_conns, chunk.message_start_time, chunk.message_end_time + 1, bio)
            yield from ((connmap[m.connection.id], [m.timestamp], [m.data]) for m in source if m.offset)
            continue
        conns, stamps, raws = found
        if conns.count(conns[0] if conns else None) == len(conns):  # a chunk of one sensor's messages
            if conns:
                yield conns[0], stamps, raws
            continue
        ids = np.fromiter(map(id, conns), dtype=np.uint64, count=len(conns))
        cuts = [0, *(np.flatnonzero(ids[1:] != ids[:-1]) + 1).tolist(), len(conns)]
        for i, j in zip(cuts, cuts[1:]):
            yield conns[i], stamps[i:j], raws[i:j]


_RECORD_HEAD = struct.Struct("<BQH4xQ")  # opcode, length, channel id, (sequence), log time


def _same_record(data: bytes, pos: int, size: int) -> bool:
    """Whether a message record of ``size`` may start at ``pos`` (a hint: the array's check is the proof)."""
    return data[pos] == 0x05 and int.from_bytes(data[pos + 1 : pos + 9], "little") == size


def _chunk_records(
    data: bytes, connmap: dict[int, Any], start: int, stop: int
) -> tuple[list[Any], list[int], list[bytes]] | None:
    """A chunk's wanted messages (connections, log times, bytes), stably sorted by log time; None if unparsable."""
    conns: list[Any] = []
    stamps: list[int] = []
    raws: list[bytes] = []
    n = len(data)
    pos = 0
    buf = np.frombuffer(data, dtype=np.uint8)
    while pos < n:
        if pos + 9 > n:
            return None
        op, size = data[pos], int.from_bytes(data[pos + 1 : pos + 9], "little")
        if pos + 9 + size > n:
            return None
        if op != 0x05:
            pos += 9 + size
            continue
        if size < 22:
            return None
        stride = 9 + size
        rows_left = (n - pos) // stride
        if rows_left >= 8 and _same_record(data, pos + stride, size) and _same_record(data, pos + 7 * stride, size):
            # the records that follow with the same length: one array (a sensor's run of messages)
            rows = buf[pos : pos + rows_left * stride].reshape(rows_left, stride)
            same = (rows[:, 0] == 0x05) & (rows[:, 1:9].copy().view("<u8").reshape(-1) == size)
            m = rows_left if same.all() else int(np.argmin(same))
            cids = rows[:m, 9:11].copy().view("<u2").reshape(-1)
            times = rows[:m, 15:23].copy().view("<u8").reshape(-1)
            conn = connmap.get(int(cids[0]))
            bodies = range(pos + 31, pos + 31 + m * stride, stride)
            if conn is not None and (cids == cids[0]).all() and start <= int(times.min()) and int(times.max()) < stop:
                conns.extend([conn] * m)
                stamps.extend(times.tolist())
                raws.extend([data[b : b + size - 22] for b in bodies])
            else:
                for cid, t, b in zip(cids.tolist(), times.tolist(), bodies):
                    if (c := connmap.get(cid)) is not None and start <= t < stop:
                        conns.append(c)
                        stamps.append(t)
                        raws.append(data[b : b + size - 22])
            pos += m * stride
            continue
        _, _, cid, t = _RECORD_HEAD.unpack_from(data, pos)
        if (c := connmap.get(cid)) is not None and start <= t < stop:
            conns.append(c)
            stamps.append(t)
            raws.append(data[pos + 31 : pos + stride])
        pos += stride
    if not all(map(operator.le, stamps, stamps[1:])):
        order = sorted(range(len(stamps)), key=stamps.__getitem__)  # stable, as rosbags' sort
        conns, stamps, raws = [conns[k] for k in order], [stamps[k] for k in order], [raws[k] for k in order]
    return conns, stamps, raws


@dataclass(frozen=True)
class TopicInfo:
    """A topic of a bag."""

    name: str
    msgtype: str
    count: int


def bag_topics(path: str | Path) -> list[TopicInfo]:
    """List a bag's topics (raises BagError for an unreadable bag)."""
    try:
        with bag_reader(path) as reader:
            return [TopicInfo(c.topic, c.msgtype, c.msgcount) for c in reader.connections]
    except (AnyReaderError, OSError, ValueError, KeyError) as exc:
        raise BagError(f"cannot read bag {path}: {exc}") from exc


def imu_full_message(
    stamp_ns: int,
    accel: tuple[float, float, float],
    gyro: tuple[float, float, float] | None,
    orientation_xyzw: tuple[float, float, float, float] | None,
    frame_id: str,
    accel_var: float = 0.0,
    gyro_var: float = 0.0,
    orientation_var: float = 0.0,
) -> Any:
    """A sensor_msgs/Imu with acceleration, and angular velocity and orientation where given.

    A field not given is marked not reported (covariance[0] = -1, REP-145); a given one carries a
    diagonal covariance of the stated variance (0: unknown).
    """
    t = TYPESTORE.types
    v3 = t["geometry_msgs/msg/Vector3"]

    def cov(var: float | None) -> Any:
        c = np.zeros(9)
        if var is None:
            c[0] = -1.0
        else:
            c[0] = c[4] = c[8] = var
        return c

    q = orientation_xyzw if orientation_xyzw is not None else (0.0, 0.0, 0.0, 1.0)
    w = gyro if gyro is not None else (0.0, 0.0, 0.0)
    return t[IMU_TYPE](
        header=header_message(stamp_ns, frame_id),
        orientation=t["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
        orientation_covariance=cov(orientation_var if orientation_xyzw is not None else None),
        angular_velocity=v3(x=float(w[0]), y=float(w[1]), z=float(w[2])),
        angular_velocity_covariance=cov(gyro_var if gyro is not None else None),
        linear_acceleration=v3(x=float(accel[0]), y=float(accel[1]), z=float(accel[2])),
        linear_acceleration_covariance=cov(accel_var),
    )


@dataclass(frozen=True)
class ForceSeries:
    """A vertical force to write as ``geometry_msgs/WrenchStamped`` (``force.z``, N) on ``topic``."""

    topic: str
    t_s: npt.NDArray[np.float64]
    force_n: npt.NDArray[np.float64]
    frame_id: str = "force_plate"


def write_lab_bag(
    output: str | Path,
    t_s: npt.ArrayLike,
    accel_mps2: npt.ArrayLike,
    gyro_radps: npt.ArrayLike | None = None,
    orientation_xyzw: npt.ArrayLike | None = None,
    forces: list[ForceSeries] | None = None,
    frame_id: str = "imu",
    storage: str = "mcap",
    imu_topic: str = "imu",
    variances: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> int:
    """Write an IMU stream (optionally with angular velocity and orientation) and force series.

    Messages are written in stamp order across topics; record time = header stamp. ``variances``:
    the diagonal covariance of acceleration, angular velocity and orientation.

    Returns:
        The number of messages written.
    """
    t = np.asarray(t_s, dtype=float)
    acc = np.asarray(accel_mps2, dtype=float).reshape(-1, 3)
    gyr = None if gyro_radps is None else np.asarray(gyro_radps, dtype=float).reshape(-1, 3)
    quat = None if orientation_xyzw is None else np.asarray(orientation_xyzw, dtype=float).reshape(-1, 4)
    for name, arr in (("accel", acc), ("gyro", gyr), ("orientation", quat)):
        if arr is not None and len(arr) != len(t):
            raise DataFormatError(f"{len(t)} stamps but {len(arr)} {name} samples")
    forces = forces or []

    def stamps(src: int, t_src: npt.NDArray[np.float64]) -> Iterator[tuple[int, int, int]]:
        return ((int(round(v * 1e9)), src, k) for k, v in enumerate(t_src.tolist()))

    streams = [stamps(0, t)]
    for j, fs in enumerate(forces):
        if len(fs.t_s) != len(fs.force_n):
            raise DataFormatError(f"{fs.topic}: {len(fs.t_s)} stamps but {len(fs.force_n)} values")
        streams.append(stamps(j + 1, np.asarray(fs.t_s, dtype=float)))
    n = 0
    with atomic_bag_writer(output, storage) as w:
        c_imu = w.add_connection(imu_topic, IMU_TYPE, typestore=TYPESTORE)
        c_force = [w.add_connection(fs.topic, WRENCH_TYPE, typestore=TYPESTORE) for fs in forces]
        for ns, src, k in heapq.merge(*streams):
            if src == 0:
                msg = imu_full_message(
                    ns,
                    tuple(acc[k]),
                    None if gyr is None else tuple(gyr[k]),
                    None if quat is None else tuple(quat[k]),
                    frame_id,
                    *variances,
                )
                w.write(c_imu, ns, TYPESTORE.serialize_cdr(msg, IMU_TYPE))
            else:
                fs = forces[src - 1]
                value = float(fs.force_n[k])
                if not math.isfinite(value):
                    continue
                w.write(
                    c_force[src - 1], ns, TYPESTORE.serialize_cdr(wrench_message(ns, value, fs.frame_id), WRENCH_TYPE)
                )
            n += 1
    return n
