"""The offline path's fast I/O gives what the message-by-message path gives.

The chunked Imu decoding against :func:`decode_imu`, the batched bag writes against rosbags'
``Writer.write`` (byte for byte), and a chunked reprocessing against a message-by-message one
(``chunk_messages=1``) on the bundled sample and on a bag with malformed messages in the middle.
"""

from __future__ import annotations

import math
import random
import struct
from pathlib import Path

import numpy as np
import pytest
from helpers import EventLog, bag_messages_by_topic
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError

from running_load.cli import import_csv
from running_load.pipeline.config import load_model
from running_load.io.bags import (
    IMU_TYPE,
    TYPESTORE,
    WRENCH_TYPE,
    atomic_bag_writer,
    bag_reader,
    fast_messages,
    imu_full_message,
    write_messages,
)
from running_load.messages.cdr import encode_wrench
from running_load.messages.imu_cdr import decode_imu, decode_imu_batch
from running_load.offline.reprocess import ReprocessOptions, InputError, reprocess
from running_load.pipeline.steps import step_fields
from running_load.segmentation import DetectorSettings

REPO = Path(__file__).resolve().parents[2]
SAMPLE = REPO / "data" / "sample" / "alcantara2022_trial03_3.33mps_0deg.csv"
T0_NS = 1_700_000_000_000_000_000


def _imu_raw(k: int, frame: str = "imu", gyro: bool = True, orientation: bool = False, accel_var: float = 0.0) -> bytes:
    rng = random.Random(k)
    acc = (rng.uniform(-30, 30), rng.uniform(-30, 30), rng.uniform(-30, 30))
    w = (rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-5, 5)) if gyro else None
    q = (0.1, -0.2, 0.3, math.sqrt(1 - 0.14)) if orientation else None
    msg = imu_full_message(T0_NS + 2_000_000 * k + rng.randrange(1000), acc, w, q, frame, accel_var=accel_var)
    return bytes(TYPESTORE.serialize_cdr(msg, IMU_TYPE))


def _bad_string_length(raw: bytes) -> bytes:
    """The same length, but a frame_id length that runs past the message: rosbags cannot decode it."""
    return raw[:12] + struct.pack("<I", 10_000) + raw[16:]


def test_chunk_decoding_equals_the_message_decoder() -> None:
    raws = [_imu_raw(k, gyro=k % 3 != 0, orientation=k % 5 == 0, accel_var=-1.0 if k == 7 else 0.0) for k in range(64)]
    raws[20] = b"\x00\x00" + raws[20][2:]  # big-endian encapsulation: rosbags' path, not the fast one
    raws[30] = _bad_string_length(raws[30])
    batch = decode_imu_batch(raws)
    assert batch is not None
    assert batch.decoded.tolist() == [k not in (20, 30) for k in range(64)]
    for k in np.flatnonzero(batch.decoded):
        s = decode_imu(raws[k], TYPESTORE)
        assert batch.stamp_ns[k] == s.stamp_ns
        assert tuple(batch.accel[k]) == s.accel and batch.accel_cov0[k] == s.accel_cov0
        assert tuple(batch.orientation[k]) == s.orientation and batch.orientation_cov0[k] == s.orientation_cov0
        assert tuple(batch.gyro[k]) == s.gyro and batch.gyro_cov0[k] == s.gyro_cov0
    assert batch.accel_cov0[7] == -1.0 and batch.gyro_cov0[0] == -1.0 and batch.gyro_cov0[1] == 0.0
    # messages of different lengths (another frame_id) are left to the message decoder
    assert decode_imu_batch([raws[0], _imu_raw(1, frame="imu_link_long_name")]) is None
    assert decode_imu_batch([b"\x00\x01\x00\x00"] * 3) is None


def _written(path: Path, storage: StoragePlugin, messages: list, batches: list[int] | None) -> Path:
    writer = Writer(path, version=9, storage_plugin=storage)
    writer.open()
    conns = {t: writer.add_connection(t, m, typestore=TYPESTORE) for t, m in (("imu", IMU_TYPE), ("grf", WRENCH_TYPE))}
    items = [(conns[topic], ns, data) for topic, ns, data in messages]
    if batches is None:
        for conn, ns, data in items:
            writer.write(conn, ns, data)
    else:
        i = 0
        for size in batches:
            write_messages(writer, items[i : i + size])
            i += size
        write_messages(writer, items[i:])
    writer.close()
    return path


def _messages(n: int, every: int) -> list[tuple[str, int, bytes]]:
    out = []
    for k in range(n):
        out.append(("imu", T0_NS + 2_000_000 * k, _imu_raw(k % 50)))
        if k % every == 0:  # another topic, stamped in the past, as the per-stance outputs are
            ns = T0_NS + 2_000_000 * k - 40_000_000
            out.append(("grf", ns, encode_wrench(ns, 700.0 + k, "imu")))
    return out


@pytest.mark.parametrize("every", [9, 40, 3500], ids=["mixed", "mixed_with_long_runs", "one_topic_runs"])
def test_batched_writes_are_byte_for_byte_rosbags_writes(every: int, tmp_path: Path) -> None:
    messages = _messages(7000, every)  # 2.4-2.6 MB: three MCAP chunks, closed mid-batch
    rng = random.Random(5)
    batches = [rng.choice([1, 2, 255, 256, 3000]) for _ in range(40)]
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    one_by_one = _written(tmp_path / "a" / "bag", StoragePlugin.MCAP, messages, None)
    batched = _written(tmp_path / "b" / "bag", StoragePlugin.MCAP, messages, batches)
    for name in ("bag.mcap", "metadata.yaml"):
        assert (batched / name).read_bytes() == (one_by_one / name).read_bytes()
    with bag_reader(batched) as reader:
        assert reader.message_count == len(messages)
        assert sum(1 for c, _, _ in reader.messages() if c.topic == "grf") == -(-7000 // every)
    # sqlite3 goes message by message through rosbags: the same messages come back
    lite = _written(tmp_path / "lite", StoragePlugin.SQLITE3, messages, batches)
    with bag_reader(lite) as reader:
        back = sorted((c.topic, t, bytes(raw)) for c, t, raw in reader.messages())
    assert back == sorted(messages)


def test_batched_writes_refuse_an_unknown_connection(tmp_path: Path) -> None:
    with atomic_bag_writer(tmp_path / "a", "mcap") as w:
        w.add_connection("imu", IMU_TYPE, typestore=TYPESTORE)
    with pytest.raises(WriterError, match="unknown connection"):
        with atomic_bag_writer(tmp_path / "b", "mcap") as w:
            other = Writer(tmp_path / "c", version=9, storage_plugin=StoragePlugin.MCAP)
            other.open()
            foreign = other.add_connection("grf", WRENCH_TYPE, typestore=TYPESTORE)
            write_messages(w, [(foreign, T0_NS, encode_wrench(T0_NS, 1.0, "x"))])
    assert not (tmp_path / "b").exists()


@pytest.fixture(scope="module")
def bags(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("bags")
    sample = root / "sample"
    assert import_csv.main([str(SAMPLE), "-o", str(sample)]) == 0
    # the sample with malformed Imu messages in the middle: one of the usual length (inside a chunk
    # that is otherwise decoded at once), one cut short (its chunk goes message by message)
    damaged = root / "damaged"
    with bag_reader(sample) as reader, atomic_bag_writer(damaged, "mcap") as w:
        conns = {c.topic: w.add_connection(c.topic, c.msgtype, typestore=TYPESTORE) for c in reader.connections}
        k = 0
        for c, t, raw in reader.messages():
            raw = bytes(raw)
            if c.topic == "imu":
                k += 1
                raw = _bad_string_length(raw) if k == 1000 else raw[:-5] if k == 1700 else raw
            w.write(conns[c.topic], t, raw)
    return {"sample": sample, "damaged": damaged}


def _run(bag: Path, out: Path, chunk: int, keep_going: bool = False, reference: bool = True) -> tuple:
    log = EventLog()
    options = ReprocessOptions(
        reference_topic="force_plate" if reference else None, keep_going=keep_going, chunk_messages=chunk
    )
    res = reprocess(bag, out, DetectorSettings(), load_model({}), 76.8, options, log)
    return res, log.events


@pytest.mark.parametrize("reference", [False, True], ids=["imu_only", "with_reference"])
@pytest.mark.parametrize("name", ["sample", "damaged"])
def test_chunked_reprocessing_equals_message_by_message(
    name: str, reference: bool, bags: dict[str, Path], tmp_path: Path
) -> None:
    # with the reference (a force sample between every two Imu messages) the chunks are cut at each
    # one; without it (the force topic is not read) they hold 256 messages
    chunked, events = _run(bags[name], tmp_path / "chunked", 256, keep_going=True, reference=reference)
    single, single_events = _run(bags[name], tmp_path / "single", 1, keep_going=True, reference=reference)
    assert len(chunked.steps) == len(single.steps) >= 14
    assert chunked.counters == single.counters
    assert chunked.counters["undecodable_messages"] == (2 if name == "damaged" else 0)
    assert chunked.counters["imu_messages"] == 2480
    assert events == single_events  # steps, reference samples and the stream's progress in the same order
    assert sum(e[0] == "imu" for e in events) == 2480 // 256
    for a, b in zip(chunked.steps, single.steps):
        assert (a.stance.touchdown_s, a.stance.toeoff_s, a.flags) == (b.stance.touchdown_s, b.stance.toeoff_s, b.flags)
        fa, fb = step_fields(a), step_fields(b)
        assert fa is not None and fb is not None and fa.keys() == fb.keys()
        for key in fa.keys() - {"fit_time_s"}:
            assert fa[key] == pytest.approx(fb[key], rel=1e-12, abs=1e-12, nan_ok=True), key
    if reference:
        assert len(chunked.reference_force_n) == 2480
        np.testing.assert_array_equal(chunked.reference_force_n, single.reference_force_n)
    topics = bag_messages_by_topic(tmp_path / "chunked")
    assert topics == bag_messages_by_topic(tmp_path / "single")
    assert len(topics["imu"]) == 2480 - chunked.counters["undecodable_messages"]
    assert len(topics["step"]) == len(chunked.steps)


def test_a_malformed_message_without_keep_going_is_the_same_one_line_error(
    bags: dict[str, Path], tmp_path: Path
) -> None:
    errors = []
    for chunk in (256, 1):
        with pytest.raises(InputError) as info:
            _run(bags["damaged"], tmp_path / f"out{chunk}", chunk)
        errors.append(str(info.value))
        assert not (tmp_path / f"out{chunk}").exists()
    assert errors[0] == errors[1] and errors[0].startswith("an imu message at record time") and "\n" not in errors[0]


def _read_all(messages) -> tuple[list, str]:
    """Every (topic, time, bytes) an iterator yields, and how it ended ('' or the error's type and text)."""
    out = []
    try:
        for c, t, raw in messages:
            out.append((c.topic, t, bytes(raw)))
    except Exception as exc:  # the readers' failure types are what is compared
        return out, f"{type(exc).__name__}: {exc}"
    return out, ""


def _stream_bag(path: Path, compression: bool = False, n: int = 9000, lag_ns: int = 1_000_000) -> Path:
    """IMU every 2 ms and, every 9th, a force stamped ``lag_ns`` before it (1 ms.

    Unsorted within chunks, chunks in time order).
    """
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    if compression:
        from rosbags.rosbag2 import CompressionFormat, CompressionMode

        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    writer.open()
    imu = writer.add_connection("imu", IMU_TYPE, typestore=TYPESTORE)
    grf = writer.add_connection("grf", WRENCH_TYPE, typestore=TYPESTORE)
    for k in range(n):
        ns = T0_NS + 2_000_000 * k
        writer.write(imu, ns, _imu_raw(k % 50))
        if k % 9 == 0:
            writer.write(grf, ns - lag_ns, encode_wrench(ns - lag_ns, float(k), "plate"))
    writer.close()
    return path


@pytest.mark.parametrize("compression", [False, True], ids=["plain", "zstd"])
def test_chunk_reading_yields_what_rosbags_yields(compression: bool, bags: dict[str, Path], tmp_path: Path) -> None:
    stream = _stream_bag(tmp_path / "stream", compression)
    for bag in (stream, bags["sample"]):
        with bag_reader(bag) as reader:
            for conns in (reader.connections, [c for c in reader.connections if c.topic == "imu"]):
                fast = _read_all(fast_messages(reader, conns))
                assert fast == _read_all(reader.messages(connections=conns)) and len(fast[0]) >= 2480 and fast[1] == ""
    with bag_reader(stream) as reader:
        got = _read_all(fast_messages(reader, reader.connections))[0]
    # written out of time order within each chunk, read in time order (each chunk sorted, as rosbags does)
    assert [t for _, t, _ in got] == sorted(t for _, t, _ in got)
    assert sum(topic == "grf" for topic, _, _ in got) == 1000


def test_chunk_reading_leaves_overlapping_chunks_and_damage_to_rosbags(bags: dict[str, Path], tmp_path: Path) -> None:
    late = _stream_bag(tmp_path / "late", lag_ns=1_000_000_000)
    with bag_reader(late) as reader:  # messages stamped a second in the past: the chunks overlap in time
        assert fast_messages(reader, reader.connections) is None
    # a message record whose length runs past its chunk, in the second chunk
    bag = _stream_bag(tmp_path / "damaged")
    data = bytearray((bag / "damaged.mcap").read_bytes())
    at = data.find(_imu_raw(0), 1_200_000) - 31
    assert at > 1_100_000 and data[at] == 0x05
    data[at + 1 : at + 9] = (2**40).to_bytes(8, "little")
    (bag / "damaged.mcap").write_bytes(bytes(data))
    with bag_reader(bag) as reader:
        fast = _read_all(fast_messages(reader, reader.connections))
        plain = _read_all(reader.messages(connections=reader.connections))
    assert fast == plain and plain[1] and len(plain[0]) > 2000
