"""The shared research recordings as fixtures (``../shared/data`` beside the repository): required on CI."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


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
