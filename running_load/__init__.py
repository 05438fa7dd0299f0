"""running_load: step-by-step running load estimation from one trunk-worn IMU.

The core (``running_load.model``, ``running_load.features``, ``running_load.evaluation``,
``running_load.segmentation``, ``running_load.io``) imports no ROS module; the rclpy nodes in
``running_load.nodes`` are thin wrappers around it.
"""

__version__ = "0.1.0"
