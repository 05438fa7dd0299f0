"""Every runner, speed and site: marker import, stance events, foot labels, event timing calibration."""

from __future__ import annotations

from pathlib import Path


from running_load.evaluation.matching import match_contacts

REPO = Path(__file__).resolve().parents[2]
SAMPLES = sorted((REPO / "data" / "sample").glob("*.csv"))


def test_a_merged_double_contact_holds_a_second_step() -> None:
    from running_load.evaluation.reference import ReferenceContact

    refs = [ReferenceContact(0.0, 0.25, 0, 1), ReferenceContact(0.35, 0.95, 1, 2), ReferenceContact(1.05, 1.30, 2, 3)]
    found = [0.005, 0.352, 0.66, 1.04]  # the middle reference is two steps with no flight between
    plain = match_contacts(found, refs, 0.02)
    assert (plain.true_positives, plain.false_positives, plain.false_negatives) == (3, 1, 0)
    merged = match_contacts(found, refs, 0.02, merged_longer_than_s=0.45)
    assert (merged.true_positives, merged.false_positives, merged.false_negatives) == (4, 0, 0)
    assert merged.pairs == plain.pairs  # the second step has no reference time
    missed = match_contacts([0.005, 0.352, 1.04], refs, 0.02, merged_longer_than_s=0.45)
    assert (missed.true_positives, missed.false_positives, missed.false_negatives) == (3, 0, 1)
