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
def hamner() -> Path:
    """The Hamner & Delp (2013) runners (markers and per-foot force); required on CI."""
    path = _shared_data_dir() / "hamner2013_running"
    if not (path / "subjects.csv").exists():
        if os.environ.get("CI"):
            pytest.fail(f"shared recordings not found at {path} (CI must have them)")
        pytest.skip(f"shared recordings not found at {path}")
    return path


@pytest.fixture(scope="session")
def shared_trials(shared_alcantara2022: Path):
    from lab.datasets.alcantara import load_trials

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


#: tests of more than ~5 s each here (pytest --durations): ``make test-fast`` (RUNNING_LOAD_FAST=1)
#: leaves them out, ``make test`` runs them all
SLOW_TESTS = {
    "test_readme.py::test_every_readme_command_runs_as_typed",
    "test_streaming_report.py::test_memory_does_not_grow_with_the_bag",
    "test_faults_offline.py::test_killed_runs_leave_a_complete_output_or_none",
    "test_faults_offline.py::test_byte_flips_never_crash_nor_damage",
    "test_faults_live.py::test_every_parameter_set_out_of_range_or_nan_is_rejected_and_changes_nothing",
    "test_faults_live.py::test_detector_restarted_mid_stream_discards_the_partial_stance",
    "test_faults_live.py::test_refused_samples_bursts_jumps_and_huge_frames",
    "test_faults_live.py::test_a_stream_in_g_upside_down_tilted_and_clipped_live_as_offline",
    "test_calibration.py::test_fixed_dynamics_calibration_recovers_known_parameters",
    "test_calibration.py::test_athlete_file_holds_models_and_provenance",
    "test_calibration.py::test_refinement_keeps_only_the_changes_that_pay",
    "test_nodes.py::test_athlete_file_drives_the_live_nodes_like_reprocess",
    "test_nodes.py::test_bag_replay_with_sim_time",
    "test_nodes.py::test_replay_bag_refuses_what_it_cannot_replay",
    "test_nodes.py::test_without_body_mass_no_newtons",
    "test_nodes.py::test_incompatible_qos_is_logged_and_diagnostics_report_drops",
    "test_nodes.py::test_params_file_is_applied_and_live_changes_take_effect",
    "test_node_startup.py::test_log_steps_false_keeps_only_start_and_exit",
    "test_colcon.py::test_colcon_build_installs_executables_and_index",
    "test_calibration.py::test_reprocess_with_athlete_file_equals_the_core",
    "test_nodes.py::test_live_nodes_give_the_offline_steps",  # test_trial13_live_offline.py stays
    # test_node_startup.py stays
    "test_faults_live.py::test_a_node_started_with_invalid_parameters_says_why_and_exits_2",
    "test_cluster.py::test_cluster_run_equals_serial_with_a_lost_worker_and_a_failing_bag",
    "test_session_live.py::test_live_session_topic_equals_session_json",
    "test_node_startup.py::test_the_demo_that_gets_no_step_fails",
    "test_node_startup.py::test_the_demo_names_the_node_that_did_not_start",
}


def pytest_collection_modifyitems(config, items) -> None:
    """``RUNNING_LOAD_FAST=1``: leave out :data:`SLOW_TESTS` (the quick loop while working)."""
    if not os.environ.get("RUNNING_LOAD_FAST"):
        return
    keep, slow = [], []
    for item in items:
        name = f"{Path(str(item.fspath)).name}::{item.originalname}"
        (slow if name in SLOW_TESTS else keep).append(item)
    if slow:
        config.hook.pytest_deselected(items=slow)
        items[:] = keep
