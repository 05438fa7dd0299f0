"""The nodes' topics: names, message types and queue depths, in one place (no ROS import).

What travels in each message is :mod:`running_load.messages.encoding`; this module says where. The
stance detector, the load estimator, the offline reprocessing (which writes the same topics into
a bag) and :func:`running_load.pipeline.steps.step_messages` all read it, so a topic renamed or added
here is renamed or added everywhere.
"""

from __future__ import annotations

from dataclasses import dataclass

IMU_TYPE = "sensor_msgs/msg/Imu"
JOINT_TRAJECTORY_TYPE = "trajectory_msgs/msg/JointTrajectory"
JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"
WRENCH_TYPE = "geometry_msgs/msg/WrenchStamped"
TWIST_TYPE = "geometry_msgs/msg/TwistStamped"


@dataclass(frozen=True)
class Topic:
    """One topic of the nodes.

    Attributes:
        name: relative topic name (remappable).
        msgtype: ROS 2 message type (``package/msg/Name``).
        depth: queue depth of its publisher or subscription (reliable QoS).
    """

    name: str
    msgtype: str
    depth: int = 100


#: the detector's input (sensor-data QoS, depth from the ``qos_depth`` parameter)
IMU = Topic("imu", IMU_TYPE)
#: detector -> estimator: one message per contact
STANCE = Topic("stance", JOINT_TRAJECTORY_TYPE)
#: estimator: one summary per step, every feature by name
STEP = Topic("step", JOINT_STATE_TYPE)
#: estimator: one force sample per model grid point (N)
GRF = Topic("grf", WRENCH_TYPE, depth=1000)
#: estimator: the peaks, stamped at their time (N)
IMPACT_PEAK = Topic("grf/impact_peak", WRENCH_TYPE)
ACTIVE_PEAK = Topic("grf/active_peak", WRENCH_TYPE)

#: estimator: the session's figures by name (running_load.features.session), one per session_period_s
SESSION = Topic("session", JOINT_STATE_TYPE, depth=10)
#: estimator's optional input: the running speed (twist.linear, m/s), e.g. a treadmill's or a GPS's
SPEED = Topic("speed", TWIST_TYPE, depth=10)

#: what the load estimator publishes, in the order a step's messages go out (then the session's)
ESTIMATOR_OUTPUTS: tuple[Topic, ...] = (STEP, IMPACT_PEAK, ACTIVE_PEAK, GRF, SESSION)
#: every topic the nodes publish, as the offline reprocessing writes them into a bag
OUTPUT_TOPICS: tuple[Topic, ...] = (STANCE, GRF, IMPACT_PEAK, ACTIVE_PEAK, STEP)

__all__ = [
    "ACTIVE_PEAK",
    "ESTIMATOR_OUTPUTS",
    "GRF",
    "IMPACT_PEAK",
    "IMU",
    "IMU_TYPE",
    "JOINT_STATE_TYPE",
    "JOINT_TRAJECTORY_TYPE",
    "OUTPUT_TOPICS",
    "SESSION",
    "SPEED",
    "STANCE",
    "STEP",
    "TWIST_TYPE",
    "Topic",
    "WRENCH_TYPE",
]
