"""Runner figures against the lab on a real Hamner trial.

Oscillation against the markers, duty factor and stiffness against the force.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from running_load.segmentation import DetectorSettings
from lab.validation.generalisation import force_as_signal, hamner_recordings
from lab.validation.runner_metrics import _median_error, balance_floor, render, trial_figures

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def hamner() -> Path:
    env = os.environ.get("RUNNING_LOAD_SHARED_DATA")
    path = (Path(env) if env else REPO.parent / "shared" / "data") / "hamner2013_running"
    if not path.exists():
        pytest.skip(f"shared data not found at {path}")
    return path


def test_oscillation_duty_factor_and_stiffness_on_a_hamner_trial(hamner: Path) -> None:
    # the population offsets (the reported figures in lab/results/validation.md hold each runner out)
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
    assert "per-step scatter alone" not in text  # nor the balance's floor (``run`` computes it)
    # the force itself as the signal (a perfect centre-of-mass accelerometer) through the same detector
    forced = trial_figures(hamner, force_as_signal(recs[0]), DetectorSettings())
    bias, _, n = _median_error(forced["duty"])
    assert n >= 10 and abs(bias) <= 0.01  # +0.0035 measured (the trunk's: +0.0044)
    text = render([trials[0] | {"duty_force_itself": forced["duty"]}, trials[1]])
    assert "force itself as the signal" in text and "within ±0.01 in 1 of 1 trials" in text
    # the balance's floor, once computed for every trial, is reported with its counts
    from running_load.features.session import BALANCE_FEATURES

    floored = [
        t | {
            "floor": {
                f: balance_floor(t["est_steps"], t["ref_steps"], f, np.random.default_rng(0)) for f in BALANCE_FEATURES
            }
        }
        for t in trials
    ]
    assert all(0.0 <= t["floor"]["impulse_bws"]["p_within"] <= 1.0 for t in floored)
    assert "per-step scatter alone" in render(floored) and "of 2 trials (observed" in render(floored)


def _steps(
    values: list[float], feet: list[float], over_impact: list[float] | None = None
) -> list[tuple[float, dict[str, float]]]:
    basis = over_impact or [0.0] * len(values)
    return [
        (
            0.4 * i,
            {
                "active_peak_bw": v,
                "loading_rate_avg_bwps": 50 * v,
                "loading_rate_over_impact": b,
                "foot_left": f,
                "contact_time_s": 0.2,
            },
        )
        for i, (v, f, b) in enumerate(zip(values, feet, basis))
    ]


def test_the_balance_floor_keeps_the_scatter_and_drops_what_differs_by_foot() -> None:
    """Per-step errors dealt at random: a foot's own bias is named but not in the floor; a wide scatter is."""
    rng = np.random.default_rng(1)
    feet = [1.0, 0.0] * 6
    force = list(2.5 + 0.1 * rng.standard_normal(12))
    tight = [f * (1 + 0.01 * rng.standard_normal()) for f in force]
    fl = balance_floor(_steps(tight, feet), _steps(force, feet), "active_peak_bw", np.random.default_rng(0))
    assert fl["p_within"] > 0.99 and fl["scatter_pct"] < 2.0 and abs(fl["foot_difference_pp"]) < 1.5
    assert (fl["n_left"], fl["n_right"]) == (6.0, 6.0)
    # the left steps 6 % high: the trial's balance is 6 points off, but its floor is not
    biased = [v * (1.06 if f else 1.0) for v, f in zip(tight, feet)]
    fl = balance_floor(_steps(biased, feet), _steps(force, feet), "active_peak_bw", np.random.default_rng(0))
    assert fl["foot_difference_pp"] == pytest.approx(6.0, abs=1.5) and fl["p_within"] > 0.7
    # a 15 % scatter with 6 steps a foot: the floor itself is mostly outside 3 points
    wide = [f * (1 + 0.15 * rng.standard_normal()) for f in force]
    fl = balance_floor(_steps(wide, feet), _steps(force, feet), "active_peak_bw", np.random.default_rng(0))
    assert fl["p_within"] < 0.5 and fl["scatter_pct"] > 8.0
    # the loading rate takes each side's majority basis: a minority step is left out
    basis = [1.0] * 11 + [0.0]
    fl = balance_floor(
        _steps(tight, feet, basis), _steps(force, feet, basis), "loading_rate_avg_bwps", np.random.default_rng(0)
    )
    assert (fl["n_left"], fl["n_right"]) == (6.0, 5.0)
    # one foot with one step: no floor
    fl = balance_floor(
        _steps(tight[:3], [1.0, 0.0, 1.0]),
        _steps(force[:3], [1.0, 0.0, 1.0]),
        "active_peak_bw",
        np.random.default_rng(0),
    )
    assert np.isnan(fl["p_within"]) and fl["n_right"] == 1.0
