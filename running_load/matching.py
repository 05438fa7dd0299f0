"""Pairing detected contacts with reference contacts (one to one, nearest touch-downs first)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from running_load.reference import ReferenceContact


@dataclass(frozen=True)
class ContactMatch:
    """The pairing of detections with references.

    Attributes:
        pairs: ``(detection index, reference index)``, touch-downs within the tolerance.
        false_positives: unpaired detections between the first and the last reference contact
            (outside that span the reference cannot judge).
        false_negatives: unpaired references.
    """

    pairs: list[tuple[int, int]]
    false_positives: int
    false_negatives: int


def match_contacts(touchdowns_s: Sequence[float], refs: Sequence[ReferenceContact], tolerance_s: float = 0.02) -> ContactMatch:
    """Pair detections (their touch-downs) with reference contacts."""
    cand = sorted(
        (abs(td - r.touchdown_s), i, j) for i, td in enumerate(touchdowns_s) for j, r in enumerate(refs)
        if abs(td - r.touchdown_s) <= tolerance_s
    )
    used_i: set[int] = set()
    used_j: set[int] = set()
    pairs = []
    for _, i, j in cand:
        if i in used_i or j in used_j:
            continue
        used_i.add(i)
        used_j.add(j)
        pairs.append((i, j))
    fp = 0
    if refs:
        lo, hi = refs[0].touchdown_s - tolerance_s, refs[-1].touchdown_s + tolerance_s
        fp = sum(1 for i, td in enumerate(touchdowns_s) if i not in used_i and lo <= td <= hi)
    return ContactMatch(sorted(pairs), fp, len(refs) - len(used_j))
