"""Pairing detected contacts with reference contacts (one to one, nearest touch-downs first)."""

from __future__ import annotations

import bisect
from collections.abc import Sequence
from dataclasses import dataclass

from running_load.constants import MATCH_TOLERANCE_S
from running_load.evaluation.reference import ReferenceContact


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


def match_contacts(touchdowns_s: Sequence[float], refs: Sequence[ReferenceContact], tolerance_s: float = MATCH_TOLERANCE_S) -> ContactMatch:
    """Pair detections (their touch-downs) with reference contacts."""
    # candidates from the references near each detection (touch-downs in time order): O(n log m),
    # where all pairs cost 3 million comparisons for a 10-minute run
    ref_td = [r.touchdown_s for r in refs]
    order = sorted(range(len(refs)), key=ref_td.__getitem__)
    sorted_td = [ref_td[j] for j in order]
    cand = []
    for i, td in enumerate(touchdowns_s):
        k = bisect.bisect_left(sorted_td, td - tolerance_s)
        while k < len(sorted_td) and sorted_td[k] <= td + tolerance_s:
            j = order[k]
            if abs(td - ref_td[j]) <= tolerance_s:
                cand.append((abs(td - ref_td[j]), i, j))
            k += 1
    cand.sort()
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
