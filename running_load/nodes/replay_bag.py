"""``replay_bag``: publish a recorded bag's IMU topic with its original timing (``ros2 bag play`` stand-in).

``replay_bag BAG [--topic imu] [--out-topic imu] [--rate 1.0] [--clock] [--best-effort]`` publishes
the raw CDR of each message (no re-serialisation) on ``--out-topic``, paced by the bag's record
time divided by ``--rate``; with ``--clock`` it also publishes /clock from the record time, for
nodes run with ``use_sim_time``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosbags.highlevel import AnyReaderError
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu

from running_load.io.bags import IMU_TYPE, BagError, bag_reader, require_bag
from running_load.nodes.common import ns_to_stamp
from running_load.nodes.shutdown import EXIT_WATCHDOG_S, exit_watchdog

EXIT_OK, EXIT_USAGE, EXIT_DATA = 0, 2, 3


def replay(node: Node, bag: Path, topic: str | None, rate: float, clock: bool, out_topic: str, reliable: bool) -> int:
    """Publish the bag; return the number of messages published."""
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT)
    pub = node.create_publisher(Imu, out_topic, qos)
    clock_pub = node.create_publisher(Clock, "/clock", 10) if clock else None
    with bag_reader(bag) as reader:
        conns = [c for c in reader.connections if c.msgtype == IMU_TYPE and (topic is None or c.topic == topic)]
        if not conns:
            listing = ", ".join(f"{c.topic} ({c.msgtype})" for c in reader.connections)
            raise AnyReaderError(
                f"no {IMU_TYPE} topic{'' if topic is None else ' ' + topic} in {bag}; topics: {listing}"
            )
        if topic is None and len({c.topic for c in conns}) > 1:
            raise AnyReaderError(
                f"several IMU topics in {bag}: {sorted({c.topic for c in conns})}; choose with --topic"
            )
        # wait (up to 10 s) for the subscriber so that the first samples are not lost
        deadline = time.monotonic() + 10.0
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        start_wall = time.monotonic()
        first_ns = None
        n = 0
        for conn, t_ns, raw in reader.messages(connections=conns):
            if first_ns is None:
                first_ns = t_ns
            due = start_wall + (t_ns - first_ns) * 1e-9 / rate
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            if clock_pub is not None:
                clock_pub.publish(Clock(clock=ns_to_stamp(t_ns)))
            pub.publish(bytes(raw))
            n += 1
    return n


def main(args: list[str] | None = None) -> int:
    argv = rclpy.utilities.remove_ros_args(sys.argv if args is None else args)[1:]
    parser = argparse.ArgumentParser(prog="replay_bag", description=__doc__.splitlines()[0])
    parser.add_argument("bag", type=Path, help="the rosbag2 folder (mcap, sqlite3) to replay")
    parser.add_argument("--topic", default=None, help="IMU topic in the bag (default: the only one)")
    parser.add_argument("--out-topic", default="imu", help="topic to publish on (relative; remappable)")
    parser.add_argument("--rate", type=float, default=1.0, help="replay speed factor (2: twice as fast; default 1)")
    parser.add_argument("--clock", action="store_true", help="also publish /clock from the record time")
    parser.add_argument("--best-effort", action="store_true", help="publish best effort (default reliable)")
    opts = parser.parse_args(argv)
    if not (opts.rate > 0 and opts.rate < 1000):
        print(f"error: --rate must be within (0, 1000), got {opts.rate}", file=sys.stderr)
        return EXIT_USAGE
    try:
        require_bag(opts.bag)  # before rclpy starts, in reprocess_bag's words (rosbags' own says "paths are missing")
    except BagError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_DATA
    rclpy.init(args=args)
    node = None
    code = EXIT_OK
    try:
        node = Node("replay_bag")
        n = replay(node, opts.bag, opts.topic, opts.rate, opts.clock, opts.out_topic, not opts.best_effort)
        node.get_logger().info(f"replayed {n} messages from {opts.bag}")
        time.sleep(0.5)  # let the last messages leave
    except (AnyReaderError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        code = EXIT_DATA
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        with exit_watchdog(EXIT_WATCHDOG_S, code):  # the middleware's teardown can hang (nodes.shutdown)
            if node is not None:
                node.destroy_node()
            rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
