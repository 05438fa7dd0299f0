"""Readers and writers: recordings on disk (no ROS import)."""
