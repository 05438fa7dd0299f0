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


def _shared_data_dir() -> Path:
    env = os.environ.get("RUNNING_LOAD_SHARED_DATA")
    return Path(env) if env else REPO.parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_alcantara2022() -> Path:
    """The shared treadmill recordings; required on CI, skipped only on a machine without them."""
    path = _shared_data_dir() / "alcantara2022_sacral_accel_grf"
    if not (path / "GRF_one_sub.csv").exists():
        if os.environ.get("CI"):
            pytest.fail(f"shared recordings not found at {path} (CI must have them)")
        pytest.skip(f"shared recordings not found at {path}")
    return path


@pytest.fixture(scope="session")
def shared_trials(shared_alcantara2022: Path):
    from running_load.io.alcantara import load_trials

    return load_trials(shared_alcantara2022)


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
