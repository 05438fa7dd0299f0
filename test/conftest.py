"""Shared fixtures. DDS stays on this machine and every test session picks its own domain."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# Before anything imports rclpy: loopback-only discovery and a per-session domain id (0-101 are
# valid with the default port mapping; derive one from the pid so parallel sessions do not meet).
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ["ROS_DOMAIN_ID"] = str(1 + os.getpid() % 100)

REPO = Path(__file__).resolve().parents[1]
SAMPLE_DIR = REPO / "data" / "sample"


from shared_data import hamner, shared_alcantara2022, shared_trials  # noqa: E402, F401 (fixtures for every test)


@pytest.fixture
def harness():
    """A test node over loopback DDS (see ``live_harness``), with rclpy initialised around it."""
    rclpy = pytest.importorskip("rclpy")
    from live_harness import Harness

    rclpy.init()
    h = Harness()
    try:
        yield h
    finally:
        h.close()
        rclpy.try_shutdown()
