"""Fast decoding of sensor_msgs/Imu from its CDR bytes (rosbag2's storage format).

rosbags' per-message ``deserialize_cdr`` of an Imu builds its message objects; the Imu layout is
fixed after its ``frame_id`` string (37 float64 values), so reading the stamp, the string's length
and the doubles directly is much faster (``lab/benchmarks/bench_reprocess.py`` times both).
Anything that does not match the expected length or encapsulation goes through rosbags'
deserializer instead, so a malformed message is an error from rosbags, never a wrong number from
here.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

_LE = struct.Struct("<iiI")  # header.stamp.sec, header.stamp.nanosec, frame_id length (after the 4-byte encapsulation)
_N_DOUBLES = 4 + 9 + 3 + 9 + 3 + 9  # orientation, cov, angular velocity, cov, linear acceleration, cov
_ORIENT = struct.Struct("<5d")  # orientation x y z w, orientation_covariance[0]
_ACCEL = struct.Struct("<4d")  # linear_acceleration x y z, linear_acceleration_covariance[0]
_ACCEL_OFFSET = 8 * 25
_GYRO = struct.Struct("<4d")  # angular_velocity x y z, angular_velocity_covariance[0]
_GYRO_OFFSET = 8 * 13


@dataclass(frozen=True)
class ImuSample:
    """What the detector needs from one Imu message.

    Attributes:
        stamp_ns: header stamp (ns).
        accel: linear acceleration (x, y, z).
        accel_cov0: ``linear_acceleration_covariance[0]`` (-1: not reported).
        orientation: (x, y, z, w).
        orientation_cov0: ``orientation_covariance[0]`` (-1: not reported; see
            :mod:`running_load.messages.input_gate`).
        gyro: angular velocity (x, y, z, rad/s).
        gyro_cov0: ``angular_velocity_covariance[0]`` (-1: not reported).
    """

    stamp_ns: int
    accel: tuple[float, float, float]
    accel_cov0: float
    orientation: tuple[float, float, float, float]
    orientation_cov0: float
    gyro: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gyro_cov0: float = -1.0


class ImuDecodeError(ValueError):
    """The bytes are not a sensor_msgs/Imu."""


def imu_frame_id(raw: bytes | memoryview, max_chars: int = 256) -> str:
    """The ``header.frame_id`` of a CDR Imu, cut to ``max_chars`` without copying a long string."""
    buf = memoryview(raw)
    if len(buf) < 16:
        return ""
    (slen,) = struct.unpack_from("<I", buf, 12)
    text = bytes(buf[16 : 16 + max(0, min(slen - 1, 4 * max_chars))])  # the length counts the NUL
    return text.decode("utf-8", "replace")[:max_chars]


def decode_imu(raw: bytes | memoryview, typestore: Any) -> ImuSample:
    """Decode one CDR-encoded Imu (little-endian fast path, rosbags otherwise)."""
    buf = bytes(raw)
    if len(buf) >= 16 and buf[0] == 0 and buf[1] == 1:  # CDR_LE encapsulation
        sec, nsec, slen = _LE.unpack_from(buf, 4)
        # payload offsets are relative to byte 4; the doubles start 8-aligned after the string
        end = 12 + slen
        start = 4 + ((end - 4 + 7) // 8) * 8
        if start + 8 * _N_DOUBLES == len(buf):
            ox, oy, oz, ow, ocov = _ORIENT.unpack_from(buf, start)
            ax, ay, az, acov = _ACCEL.unpack_from(buf, start + _ACCEL_OFFSET)
            wx, wy, wz, wcov = _GYRO.unpack_from(buf, start + _GYRO_OFFSET)
            return ImuSample(sec * 1_000_000_000 + nsec, (ax, ay, az), acov, (ox, oy, oz, ow), ocov, (wx, wy, wz), wcov)
    try:
        msg = typestore.deserialize_cdr(buf, "sensor_msgs/msg/Imu")
    except Exception as exc:  # rosbags raises several types for malformed bytes
        raise ImuDecodeError(f"not a sensor_msgs/Imu ({type(exc).__name__}: {exc})") from exc
    a, o, w = msg.linear_acceleration, msg.orientation, msg.angular_velocity
    return ImuSample(
        stamp_ns=msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec,
        accel=(float(a.x), float(a.y), float(a.z)),
        accel_cov0=float(msg.linear_acceleration_covariance[0]),
        orientation=(float(o.x), float(o.y), float(o.z), float(o.w)),
        orientation_cov0=float(msg.orientation_covariance[0]),
        gyro=(float(w.x), float(w.y), float(w.z)),
        gyro_cov0=float(msg.angular_velocity_covariance[0]),
    )


@dataclass(frozen=True)
class ImuBatch:
    """The fields of a chunk of Imu messages, one row per message (what :class:`ImuSample` holds).

    Attributes:
        decoded: whether the row was read here; a False row needs :func:`decode_imu` (its other
            fields are meaningless).
        stamp_ns: header stamps (ns, int64).
        accel, orientation, gyro: (N, 3), (N, 4), (N, 3) float64.
        accel_cov0, orientation_cov0, gyro_cov0: the covariances' first elements (N,).
    """

    decoded: npt.NDArray[np.bool_]
    stamp_ns: npt.NDArray[np.int64]
    accel: npt.NDArray[np.float64]
    accel_cov0: npt.NDArray[np.float64]
    orientation: npt.NDArray[np.float64]
    orientation_cov0: npt.NDArray[np.float64]
    gyro: npt.NDArray[np.float64]
    gyro_cov0: npt.NDArray[np.float64]


def decode_imu_batch(raws: list[bytes]) -> ImuBatch | None:
    """Decode a chunk of CDR Imu messages at once: one numpy view of their joined bytes.

    Why: :func:`decode_imu` runs Python code per message (struct calls and the sample's
    object); a bag's messages almost always share one length (one ``frame_id``), and then the
    chunk is one (N, length) byte array whose columns are the fields
    (``lab/benchmarks/bench_reprocess.py`` times both). A row is read here under exactly the
    conditions of :func:`decode_imu`'s fast path (little-endian encapsulation, the doubles ending
    the message where its string length puts them), so it gives the same numbers; any other row
    is marked not decoded for the caller to hand to :func:`decode_imu`.

    Returns:
        None when the messages differ in length or are too short (decode them one by one).
    """
    n = len(raws)
    if n == 0:
        return None
    length = len(raws[0])
    start = length - 8 * _N_DOUBLES
    if start < 16 or any(len(r) != length for r in raws):
        return None
    joined = b"".join(raws)

    def column(offset: int, dtype: str, width: int = 0) -> np.ndarray:
        # a field of every message, read in place: a strided view of the joined bytes in the
        # field's own type (faster than copying the byte rows first, element by element)
        if width:
            return np.ndarray((n, width), dtype=dtype, buffer=joined, offset=offset, strides=(length, 8))
        return np.ndarray((n,), dtype=dtype, buffer=joined, offset=offset, strides=(length,))

    slen = column(12, "<u4").astype(np.int64)
    # decode_imu's test: the doubles start 8-aligned (from byte 4) after the string, and end the message
    fast = (column(0, "u1") == 0) & (column(1, "u1") == 1) & (4 + ((8 + slen + 7) // 8) * 8 == start)
    d = column(start, "<f8", _N_DOUBLES).copy()  # writable: the caller fills rows decoded one by one
    stamp = column(4, "<i4").astype(np.int64) * 1_000_000_000 + column(8, "<u4").astype(np.int64)
    return ImuBatch(
        decoded=fast,
        stamp_ns=stamp,
        accel=d[:, 25:28],
        accel_cov0=d[:, 28],
        orientation=d[:, 0:4],
        orientation_cov0=d[:, 4],
        gyro=d[:, 13:16],
        gyro_cov0=d[:, 16],
    )
