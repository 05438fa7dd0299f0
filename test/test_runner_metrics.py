"""Runner figures against the lab on a real Hamner trial: oscillation against the markers, duty factor and stiffness against the force."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from running_load.segmentation import DetectorSettings
from running_load.validation.generalisation import force_as_signal, hamner_recordings
from running_load.validation.runner_metrics import _median_error, render, trial_figures

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def hamner() -> Path:
    env = os.environ.get("RUNNING_LOAD_SHARED_DATA")
    path = (Path(env) if env else REPO.parent / "shared" / "data") / "hamner2013_running"
    if not path.exists():
        pytest.skip(f"shared data not found at {path}")
    return path


def test_oscillation_duty_factor_and_stiffness_on_a_hamner_trial(hamner: Path) -> None:
    # the population offsets (the reported figures in docs/validation.md hold each runner out)
    recs = hamner_recordings(hamner, ["subject01"], [4])
    trials = [trial_figures(hamner, rec, DetectorSettings()) for rec in recs]
    assert [t["site"] for t in trials] == ["sacrum", "c7"]
    for t in trials:
        bias, mae, n = _median_error(t["osc"])
        assert n >= 10 and abs(bias) <= 0.010 and mae < 0.010, t["label"]
        ref_mm = np.median([r for _, r in t["osc"]]) * 1e3
        assert 50 < ref_mm < 120  # a running trunk's excursion: the reference itself is sane
        bias, mae, n = _median_error(t["duty"])
        assert n >= 10 and abs(bias) <= 0.03, t["label"]
        k = np.array(t["stiff"])
        assert abs(np.median(k[:, 0] / k[:, 1]) - 1) < 0.15
        # both feet labelled, balance figures next to the force's
        b = t["balance"]["contact_time_s"]
        assert b[2] >= 4 and b[3] >= 4 and abs(b[0] - b[1]) < 5
    text = render(trials)
    assert "| subject01 4 m/s sacrum |" in text and "Vertical oscillation" in text
    assert "force itself as the signal" not in text  # not computed for these trials: not reported
    # the force itself as the signal (a perfect centre-of-mass accelerometer) through the same detector
    forced = trial_figures(hamner, force_as_signal(recs[0]), DetectorSettings())
    bias, _, n = _median_error(forced["duty"])
    assert n >= 10 and abs(bias) <= 0.01  # +0.0035 measured (the trunk's: +0.0044)
    text = render([trials[0] | {"duty_force_itself": forced["duty"]}, trials[1]])
    assert "force itself as the signal" in text and "within ±0.01 in 1 of 1 trials" in text
