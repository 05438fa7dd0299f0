"""Both running_load nodes with one parameter file.

    ros2 launch running_load running_load.launch.py
    ros2 launch running_load running_load.launch.py imu_topic:=/vest/imu/data params_file:=athlete.yaml

Arguments: ``params_file`` (default: the installed ``config/params.yaml``), ``imu_topic`` (the Imu
topic the detector subscribes, default ``imu``) and ``stance_topic`` (between the two nodes,
default ``stance``). Without the ``launch`` package (a PyPI-only machine) start the two
executables by hand: see the README's Live section.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = "running_load"


def generate_launch_description():
    """Return the detector and the estimator, parameter file and topics as launch arguments."""
    default_params = os.path.join(get_package_share_directory(PACKAGE), "config", "params.yaml")
    params_file = LaunchConfiguration("params_file")
    imu_topic = LaunchConfiguration("imu_topic")
    stance_topic = LaunchConfiguration("stance_topic")
    return LaunchDescription([
        DeclareLaunchArgument(
            "params_file",
            default_value=default_params,
            description="parameter YAML of both nodes (config/params.yaml, or an athlete file)",
        ),
        DeclareLaunchArgument("imu_topic", default_value="imu", description="sensor_msgs/Imu topic of the trunk IMU"),
        DeclareLaunchArgument(
            "stance_topic", default_value="stance", description="stance messages, detector to estimator"
        ),
        Node(
            package=PACKAGE,
            executable="stance_detector",
            name="stance_detector",
            output="screen",
            parameters=[params_file],
            remappings=[("imu", imu_topic), ("stance", stance_topic)],
        ),
        Node(
            package=PACKAGE,
            executable="load_estimator",
            name="load_estimator",
            output="screen",
            parameters=[params_file],
            remappings=[("stance", stance_topic)],
        ),
    ])
