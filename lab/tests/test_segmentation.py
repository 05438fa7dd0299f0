"""The streaming stance detector: synthetic streams with known contacts, faults, real recordings."""

from __future__ import annotations


from running_load.segmentation import DetectorSettings


def test_real_recordings(shared_trials) -> None:
    """Regression guard at the measured level (lab/results/validation.md has the full table)."""
    from lab.validation.segmentation import EventScore, detect

    score = EventScore("default")
    for tr in shared_trials:
        score.add_trial(tr, detect(tr, DetectorSettings()))
    row = score.row()
    # free_fall_edges (the default since the generalisation work): F1 0.987, touch-down 5.9 ms and
    # toe-off 10.1 ms median error, contact-time MAPE 7.5 % (ap_extrema, tuned on this runner:
    # 0.922, 6.5 ms, 9.2 ms, 5.7 %)
    assert row["f1"] >= 0.97
    assert row["td_medabs"] <= 8.0
    assert row["to_medabs"] <= 12.0
    assert row["ct_mape"] <= 8.5
    assert row["latency_median"] <= 40.0
