"""The rclpy nodes: thin wrappers around the core (the only modules that import ROS)."""
