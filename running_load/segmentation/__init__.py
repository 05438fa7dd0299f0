"""Stance segmentation from a streaming trunk IMU (no ROS import)."""

from running_load.segmentation.detector import (
    DetectedStance,
    DetectorCounters,
    DetectorSettings,
    DetectorStatus,
    StanceDetector,
)

__all__ = ["DetectedStance", "DetectorCounters", "DetectorSettings", "DetectorStatus", "StanceDetector"]
