"""CDR bytes of the package's own output messages, written and read without message objects.

Building a ``trajectory_msgs/JointTrajectory`` stance as rclpy objects (one
``JointTrajectoryPoint`` per sample), serialising it, and rclpy's deserialisation on the other
side take a sizeable share of the live latency budget per stance; rosbags' per-message path is
slower still. So the nodes publish and take these messages as serialised bytes (rclpy's
``publish(bytes)`` and ``raw=True`` subscriptions) and the offline writer writes the same bytes.
The layouts are plain little-endian CDR (XCDR1, as rmw_fastrtps and rosbags write them);
``test_fast_cdr.py`` checks every byte against rosbags' serialiser and rclpy's, and the reader
against both.
"""

from __future__ import annotations

import functools
import math
import struct

import numpy as np

from running_load.messages.encoding import STANCE_JOINT, StanceDecodeError, StanceWire, split_ns

_HEADER = b"\x00\x01\x00\x00"  # CDR little endian, no options
_U32 = struct.Struct("<I")
_I32U32 = struct.Struct("<iI")


class _Writer:
    """Append-only CDR writer; alignment is relative to the byte after the encapsulation header."""

    __slots__ = ("buf",)

    def __init__(self) -> None:
        self.buf = bytearray(_HEADER)

    def align(self, n: int) -> None:
        pad = -(len(self.buf) - 4) % n
        if pad:
            self.buf += b"\x00" * pad

    def u32(self, v: int) -> None:
        self.align(4)
        self.buf += _U32.pack(v)

    def stamp(self, ns: int) -> None:
        sec, nsec = split_ns(ns)
        self.align(4)
        self.buf += _I32U32.pack(sec, nsec)

    def string(self, s: str) -> None:
        data = s.encode("utf-8")
        self.u32(len(data) + 1)
        self.buf += data + b"\x00"

    def f64_seq(self, values: np.ndarray) -> None:
        self.u32(len(values))
        if len(values):
            self.align(8)
            self.buf += np.ascontiguousarray(values, dtype="<f8").tobytes()

    def header(self, stamp_ns: int, frame_id: str) -> None:
        self.stamp(stamp_ns)
        self.string(frame_id)


def _check_int32(name: str, ns: int) -> None:
    if not -(2**31) <= ns // 1_000_000_000 < 2**31:
        raise ValueError(f"{name} {ns} ns does not fit builtin_interfaces/Time")


def encode_stance(wire: StanceWire, frame_id: str) -> bytes:
    """``trajectory_msgs/JointTrajectory`` bytes of a stance (the layout of :mod:`running_load.messages.encoding`)."""
    _check_int32("touch-down stamp", wire.stamp_ns)
    w = _Writer()
    w.header(wire.stamp_ns, frame_id)
    w.u32(1)
    w.string(STANCE_JOINT)
    n = len(wire.values)
    w.u32(n)
    values = np.asarray(wire.values, dtype="<f8")
    empty = np.empty(0)

    def point(k: int, effort: np.ndarray) -> None:
        # positions[1], velocities[], accelerations[], effort[], time_from_start
        w.f64_seq(values[k : k + 1])
        w.f64_seq(empty)
        w.f64_seq(empty)
        w.f64_seq(effort)
        w.stamp(wire.offsets_ns[k])

    first = 0
    if n:
        point(0, np.asarray(wire.meta, dtype="<f8"))  # the metadata rides on point 0
        first = 1
    if n > 1 and (len(w.buf) - 4) % 8 != 4:
        point(1, empty)  # point 1 starts at 0 mod 8: alone, so that the block below starts at 4 mod 8
        first = 2
    if n > first:
        # every further point starts at 4 mod 8 and takes 32 bytes: written as one numpy block
        block = np.zeros(n - first, dtype=_POINT_AT_4)
        block["n_pos"] = 1
        block["pos"] = values[first:]
        offs = np.asarray(wire.offsets_ns[first:], dtype=np.int64)
        sec = np.floor_divide(offs, 1_000_000_000)
        block["sec"] = sec
        block["nsec"] = offs - sec * 1_000_000_000
        w.buf += block.tobytes()
    return bytes(w.buf)


#: a JointTrajectoryPoint with one position and empty other sequences, starting at 4 mod 8
_POINT_AT_4 = np.dtype([
    ("n_pos", "<u4"),
    ("pos", "<f8"),
    ("n_vel", "<u4"),
    ("n_acc", "<u4"),
    ("n_eff", "<u4"),
    ("sec", "<i4"),
    ("nsec", "<u4"),
])
assert _POINT_AT_4.itemsize == 32


class _Reader:
    """Bounds-checked CDR reader: every malformed input is a :class:`StanceDecodeError`."""

    __slots__ = ("data", "pos")

    def __init__(self, data: bytes) -> None:
        if len(data) < 4 or data[1] != 1:
            raise StanceDecodeError("not little-endian CDR bytes")
        self.data = memoryview(data)
        self.pos = 4

    def align(self, n: int) -> None:
        self.pos += -(self.pos - 4) % n

    def take(self, n: int) -> memoryview:
        if n < 0 or self.pos + n > len(self.data):
            raise StanceDecodeError(f"message ends at byte {len(self.data)}, needs {self.pos + n}")
        out = self.data[self.pos : self.pos + n]
        self.pos += n
        return out

    def u32(self) -> int:
        self.align(4)
        return int(_U32.unpack(self.take(4))[0])

    def stamp_ns(self) -> int:
        self.align(4)
        sec, nsec = _I32U32.unpack(self.take(8))
        return int(sec) * 1_000_000_000 + int(nsec)

    def string(self) -> str:
        n = self.u32()
        raw = bytes(self.take(n))
        if n == 0 or raw[-1] != 0:
            raise StanceDecodeError("a string is not NUL-terminated")
        return raw[:-1].decode("utf-8", errors="replace")

    def f64_seq(self) -> np.ndarray:
        n = self.u32()
        if n == 0:
            return np.empty(0)
        self.align(8)
        return np.frombuffer(self.take(8 * n), dtype="<f8").astype(float)


def decode_stance(raw: bytes) -> tuple[StanceWire, str]:
    """Read a ``stance`` JointTrajectory from CDR bytes; returns the wire fields and the frame_id.

    Accepts any valid JointTrajectory (another writer's points may carry more fields); a point
    without a position reads NaN, which :func:`running_load.messages.encoding.stance_from_wire` refuses.

    Raises:
        StanceDecodeError: the bytes are not such a message, or not the documented encoding.
    """
    r = _Reader(raw)
    stamp = r.stamp_ns()
    frame = r.string()
    names = [r.string() for _ in range(min(r.u32(), 64))]
    if names != [STANCE_JOINT]:
        raise StanceDecodeError(f"joint_names must be ['{STANCE_JOINT}'], got {names[:4]}")
    n = r.u32()
    if n == 0:
        raise StanceDecodeError("the stance has no points")
    if n > (len(raw) - r.pos) // 24:  # a point takes at least 24 bytes: refuse a bogus count early
        raise StanceDecodeError(f"points count {n} exceeds the message size")
    offsets: list[int] = []
    values: list[float] = []
    meta: list[float] = []
    k = 0
    while k < n:
        r.align(4)
        if k > 0 and (r.pos - 4) % 8 == 4:
            # the fast layout of the block that follows: take as many such points as match
            fit = min(n - k, (len(r.data) - r.pos) // 32)
            rest = np.frombuffer(r.data[r.pos : r.pos + 32 * fit], dtype=_POINT_AT_4)
            good = (rest["n_pos"] == 1) & (rest["n_vel"] == 0) & (rest["n_acc"] == 0) & (rest["n_eff"] == 0)
            m = len(good) if good.all() else int(np.argmin(good))
            if m:
                block = rest[:m]
                values.extend(block["pos"].astype(float).tolist())
                offsets.extend((block["sec"].astype(np.int64) * 1_000_000_000 + block["nsec"]).tolist())
                r.pos += 32 * m
                k += m
                continue
        pos = r.f64_seq()
        r.f64_seq()
        r.f64_seq()
        eff = r.f64_seq()
        offsets.append(r.stamp_ns())
        values.append(float(pos[0]) if len(pos) else math.nan)
        if k == 0:
            meta = eff.tolist()
        k += 1
    return StanceWire(stamp_ns=stamp, offsets_ns=offsets, values=values, meta=meta), frame


_WRENCH = struct.Struct("<6d")


@functools.lru_cache(maxsize=16)
def _frame_then_align8(frame_id: str) -> bytes:
    """A header's ``frame_id`` string after its stamp, padded to the 8-byte alignment of the next doubles."""
    data = frame_id.encode("utf-8")
    string = _U32.pack(len(data) + 1) + data + b"\x00"
    return string + b"\x00" * (-(8 + len(string)) % 8)  # 8: the stamp before it


def encode_wrench(stamp_ns: int, force_z_n: float, frame_id: str) -> bytes:
    """``geometry_msgs/WrenchStamped`` bytes with only ``force.z`` set (N).

    One concatenation of fixed parts (the frame's string cached): an output bag holds one of these
    per model sample, and on so small a message the general writer's alignment steps would cost
    several times the concatenation.
    """
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return (
        _HEADER
        + _I32U32.pack(sec, nsec)
        + _frame_then_align8(frame_id)
        + _WRENCH.pack(0.0, 0.0, float(force_z_n), 0.0, 0.0, 0.0)
    )


def encode_joint_state(stamp_ns: int, frame_id: str, names: list[str], values: np.ndarray) -> bytes:
    """``sensor_msgs/JointState`` bytes with ``name`` and ``position`` (velocity and effort empty)."""
    w = _Writer()
    w.header(stamp_ns, frame_id)
    w.u32(len(names))
    for name in names:
        w.string(name)
    w.f64_seq(np.asarray(values, dtype=float))
    w.f64_seq(np.empty(0))
    w.f64_seq(np.empty(0))
    return bytes(w.buf)


_STAMP_LEN = struct.Struct("<iII")  # header.stamp.sec, header.stamp.nanosec, frame_id length (after the encapsulation)
_F64 = struct.Struct("<d")


def decode_wrench_force(raw: bytes | memoryview) -> tuple[int, float] | None:
    """``(header stamp ns, wrench.force.z)`` of little-endian CDR ``geometry_msgs/WrenchStamped`` bytes.

    Why: a force plate's reference comes at the IMU's rate, and rosbags' ``deserialize_cdr`` of
    a WrenchStamped builds its message objects, at many times the cost of these unpacks. Returns
    None for anything but a little-endian message whose six doubles end it where its ``frame_id``
    length puts them: the caller then asks rosbags, so malformed bytes are rosbags' error, never a
    number from here.
    """
    n = len(raw)
    if n < 16 or raw[0] != 0 or raw[1] != 1:
        return None
    sec, nsec, slen = _STAMP_LEN.unpack_from(raw, 4)
    start = 4 + ((12 + slen + 7) // 8) * 8  # the doubles, 8-aligned from byte 4, after the string
    if start + 48 != n:
        return None
    return sec * 1_000_000_000 + nsec, _F64.unpack_from(raw, start + 16)[0]
