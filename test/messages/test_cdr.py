"""The hand-written CDR of the output messages: byte for byte what rosbags writes, read by rclpy."""

from __future__ import annotations

import math
import random
import struct

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
from builtin_interfaces.msg import Duration

from running_load.messages.encoding import STANCE_JOINT, StanceDecodeError, StanceWire, split_ns
from running_load.io.bags import TYPESTORE, WRENCH_TYPE, header_message, wrench_message
from running_load.messages.cdr import (
    decode_stance,
    decode_wrench_force,
    encode_joint_state,
    encode_stance,
    encode_wrench,
)

JT = "trajectory_msgs/msg/JointTrajectory"


def _wire(n: int, seed: int, meta: int = 7) -> StanceWire:
    rng = np.random.default_rng(seed)
    offsets = sorted(int(v) for v in rng.integers(-40_000_000, 400_000_000, n))
    values = [float(v) for v in rng.normal(10, 8, n)]
    m = [0.25, math.nan, 3.0, 0.0, 12.5, float(seed), 0.29][:meta]
    return StanceWire(1_700_000_000_123_456_789 + seed, offsets, values, m)


def _rosbags_stance(wire: StanceWire, frame: str) -> bytes:
    types = TYPESTORE.types
    points = []
    for k, (off, v) in enumerate(zip(wire.offsets_ns, wire.values)):
        sec, nsec = split_ns(off)
        points.append(
            types["trajectory_msgs/msg/JointTrajectoryPoint"](
                positions=np.array([v]),
                velocities=np.array([]),
                accelerations=np.array([]),
                effort=np.asarray(wire.meta if k == 0 else [], dtype=float),
                time_from_start=types["builtin_interfaces/msg/Duration"](sec=sec, nanosec=nsec),
            )
        )
    msg = types[JT](header=header_message(wire.stamp_ns, frame), joint_names=[STANCE_JOINT], points=points)
    return bytes(TYPESTORE.serialize_cdr(msg, JT))


@pytest.mark.parametrize("frame", ["", "imu", "imu_link", "vest/imu/data_frame_7"])
@pytest.mark.parametrize(("n", "meta"), [(1, 7), (2, 7), (3, 0), (154, 7), (155, 3), (400, 7)])
def test_stance_bytes_equal_rosbags_and_read_back(frame: str, n: int, meta: int) -> None:
    wire = _wire(n, n + meta, meta)
    raw = encode_stance(wire, frame)
    assert raw == _rosbags_stance(wire, frame)
    back, frame_back = decode_stance(raw)
    assert frame_back == frame and back.stamp_ns == wire.stamp_ns and back.offsets_ns == wire.offsets_ns
    assert back.values == wire.values and np.array_equal(back.meta, wire.meta, equal_nan=True)
    # rclpy reads the same bytes into the same message
    msg = deserialize_message(raw, JointTrajectory)
    assert msg.header.frame_id == frame and list(msg.joint_names) == [STANCE_JOINT] and len(msg.points) == n
    assert [p.positions[0] for p in msg.points] == wire.values
    assert [p.time_from_start.sec * 10**9 + p.time_from_start.nanosec for p in msg.points] == wire.offsets_ns


def test_reads_what_rclpy_writes_including_other_point_layouts() -> None:
    wire = _wire(60, 3)
    msg = JointTrajectory()
    msg.header.frame_id = "imu"
    msg.header.stamp.sec, msg.header.stamp.nanosec = split_ns(wire.stamp_ns)
    msg.joint_names = [STANCE_JOINT]
    pts = []
    for k, (off, v) in enumerate(zip(wire.offsets_ns, wire.values)):
        sec, nsec = split_ns(off)
        # another writer may fill velocities on some points: the reader must not lose step
        pts.append(
            JointTrajectoryPoint(
                positions=[v],
                velocities=[1.0, 2.0] if k % 17 == 5 else [],
                time_from_start=Duration(sec=sec, nanosec=nsec),
            )
        )
    pts[0].effort = wire.meta
    msg.points = pts
    back, frame = decode_stance(serialize_message(msg))
    assert frame == "imu" and back.values == wire.values and back.offsets_ns == wire.offsets_ns


def test_wrench_and_joint_state_bytes_equal_rosbags() -> None:
    for ns, fz, frame in (
        (1_700_000_000_000_000_001, 812.25, "imu"),
        (5, -0.0, ""),
        (-1_500_000_000, 1e4, "a"),
        (7, 1.5, "imu_link"),
        (8, 2.5, "ab"),
    ):
        assert encode_wrench(ns, fz, frame) == bytes(
            TYPESTORE.serialize_cdr(wrench_message(ns, fz, frame), WRENCH_TYPE)
        )
    names, values = ["contact_time_s", "x", "param.w1_sq"], np.array([0.25, math.nan, 400.0])
    js = TYPESTORE.types["sensor_msgs/msg/JointState"](
        header=header_message(77, "imu"), name=names, position=values, velocity=np.array([]), effort=np.array([])
    )
    assert encode_joint_state(77, "imu", names, values) == bytes(
        TYPESTORE.serialize_cdr(js, "sensor_msgs/msg/JointState")
    )


def test_wrench_force_decoding_reads_what_rosbags_reads_or_leaves_it_to_rosbags() -> None:
    for ns, fz, frame in (
        (1_700_000_000_000_000_001, 812.25, "force_plate"),
        (5, -0.0, ""),
        (-1_500_000_000, 1e4, "a"),
        (9, 3.5, "imu"),
    ):
        raw = bytes(TYPESTORE.serialize_cdr(wrench_message(ns, fz, frame), WRENCH_TYPE))
        msg = TYPESTORE.deserialize_cdr(raw, WRENCH_TYPE)
        assert (
            decode_wrench_force(raw)
            == (msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec, msg.wrench.force.z)
            == (ns, fz)
        )
    # a full wrench: force.z is the third double, whatever the others hold
    full = TYPESTORE.types[WRENCH_TYPE](
        header=header_message(7, "plate"),
        wrench=TYPESTORE.types["geometry_msgs/msg/Wrench"](
            force=TYPESTORE.types["geometry_msgs/msg/Vector3"](x=1.0, y=2.0, z=3.0),
            torque=TYPESTORE.types["geometry_msgs/msg/Vector3"](x=4.0, y=5.0, z=6.0),
        ),
    )
    assert decode_wrench_force(bytes(TYPESTORE.serialize_cdr(full, WRENCH_TYPE))) == (7, 3.0)
    raw = encode_wrench(11, 2.0, "imu")
    assert decode_wrench_force(b"\x00\x00" + raw[2:]) is None  # big endian: rosbags' to read
    assert decode_wrench_force(raw[:-1]) is None and decode_wrench_force(raw + b"\x00" * 8) is None
    assert decode_wrench_force(raw[:12] + struct.pack("<I", 900) + raw[16:]) is None
    assert decode_wrench_force(raw[:10]) is None


def test_malformed_bytes_raise_only_the_decode_error() -> None:
    raw = encode_stance(_wire(40, 9), "imu")
    rng = random.Random(5)
    outcomes = {"error": 0, "read": 0}
    for cut in range(len(raw)):
        with pytest.raises(StanceDecodeError):
            decode_stance(raw[:cut])
    for _ in range(2000):
        b = bytearray(raw)
        for _ in range(rng.randint(1, 4)):
            b[rng.randrange(len(b))] = rng.randrange(256)
        try:
            decode_stance(bytes(b))
            outcomes["read"] += 1
        except StanceDecodeError:
            outcomes["error"] += 1
    assert outcomes["error"] > 100 and outcomes["read"] > 100, outcomes  # flips in values still decode
    other = _rosbags_stance(StanceWire(5, [0], [1.0], [0.2]), "imu").replace(
        STANCE_JOINT.encode(), b"x" * len(STANCE_JOINT)
    )
    with pytest.raises(StanceDecodeError, match="joint_names"):
        decode_stance(other)


def test_imu_fast_path_reads_the_angular_velocity_and_its_covariance() -> None:
    from running_load.io.bags import IMU_TYPE, TYPESTORE, imu_full_message
    from running_load.messages.imu_cdr import decode_imu

    for gyro in ((0.1, -0.2, 0.3), None):
        raw = TYPESTORE.serialize_cdr(imu_full_message(5, (1.0, 2.0, 9.8), gyro, None, "imu", 0.1, 0.01, 0.0), IMU_TYPE)
        s = decode_imu(raw, TYPESTORE)
        if gyro is None:
            assert s.gyro_cov0 == -1.0
        else:
            assert s.gyro == gyro and s.gyro_cov0 == 0.01
        msg = TYPESTORE.deserialize_cdr(raw, IMU_TYPE)  # what rosbags reads from the same bytes
        w = msg.angular_velocity
        assert s.gyro == (w.x, w.y, w.z) and s.gyro_cov0 == msg.angular_velocity_covariance[0]
