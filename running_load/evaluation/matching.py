"""Pairing detected contacts with reference contacts (one to one, nearest touch-downs first)."""

from __future__ import annotations

import bisect
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from running_load.constants import MATCH_TOLERANCE_S
from running_load.evaluation.reference import ReferenceContact


@dataclass(frozen=True)
class ContactMatch:
    """The pairing of detections with references.

    Attributes:
        pairs: ``(detection index, reference index)``, touch-downs within the tolerance.
        false_positives: unpaired detections between the first and the last reference contact
            (outside that span the reference cannot judge).
        false_negatives: unpaired references (and second contacts of merged references that no
            detection found).
        second_of_merged: detections paired with the second contact inside a merged double
            contact (see :func:`match_contacts`): true positives with no reference time.
    """

    pairs: list[tuple[int, int]]
    false_positives: int
    false_negatives: int
    second_of_merged: int = 0

    @property
    def true_positives(self) -> int:
        return len(self.pairs) + self.second_of_merged


def match_contacts(
    touchdowns_s: Sequence[float],
    refs: Sequence[ReferenceContact],
    tolerance_s: float = MATCH_TOLERANCE_S,
    merged_longer_than_s: float | None = None,
) -> ContactMatch:
    """Pair detections (their touch-downs) with reference contacts.

    Args:
        touchdowns_s: the detections' touch-downs (s).
        refs: the reference contacts.
        tolerance_s: largest touch-down difference of a pair (s).
        merged_longer_than_s: a reference longer than this is two contacts merged on one plate (no
            flight between): an unpaired detection inside it, past its first touch-down, is its
            second contact (a true positive, :attr:`ContactMatch.second_of_merged`), and a
            missing one a false negative. None: every reference is one contact.
    """
    # candidates from the references near each detection (touch-downs in time order): O(n log m),
    # where all pairs would cost O(n m) comparisons, millions for a long run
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
    second = missed_second = 0
    if merged_longer_than_s is not None:
        for r in refs:
            if r.contact_time_s <= merged_longer_than_s:
                continue
            inside = [
                i
                for i, td in enumerate(touchdowns_s)
                if i not in used_i and r.touchdown_s + tolerance_s < td < r.toeoff_s
            ]
            if inside:
                used_i.add(inside[0])
                second += 1
            else:
                missed_second += 1
    fp = 0
    if refs:
        lo, hi = refs[0].touchdown_s - tolerance_s, refs[-1].touchdown_s + tolerance_s
        fp = sum(1 for i, td in enumerate(touchdowns_s) if i not in used_i and lo <= td <= hi)
    return ContactMatch(sorted(pairs), fp, len(refs) - len(used_j) + missed_second, second)


@dataclass
class EventTally:
    """Detected events paired with reference contacts, pooled over recordings.

    Attributes:
        label: what is tallied.
        tp / fp / fn: paired detections, unpaired detections within the references' span,
            unpaired references (see :class:`ContactMatch`).
        td_err / to_err: touch-down and toe-off of each timed pair minus the reference's (s).
        ct_ape: absolute contact-time error of each timed pair, % of the reference's.
        ct_ref_s: the reference's contact time of each timed pair (s).
    """

    label: str
    tp: int = 0
    fp: int = 0
    fn: int = 0
    td_err: list[float] = field(default_factory=list)
    to_err: list[float] = field(default_factory=list)
    ct_ape: list[float] = field(default_factory=list)
    ct_ref_s: list[float] = field(default_factory=list)

    def add_pairs(
        self,
        match: ContactMatch,
        events: Sequence[tuple[float, float]],
        refs: Sequence[ReferenceContact],
        timed: Callable[[ReferenceContact], bool] = lambda _c: True,
    ) -> None:
        """Count one recording's pairing; ``events[i]`` is ``(touchdown, toeoff)`` of detection ``i``.

        Pairs whose reference ``timed`` rejects (a merged double contact, say) count for F1 only.
        """
        self.tp += match.true_positives
        self.fp += match.false_positives
        self.fn += match.false_negatives
        for i, j in match.pairs:
            td, to = events[i]
            r = refs[j]
            if timed(r):
                self.td_err.append(td - r.touchdown_s)
                self.to_err.append(to - r.toeoff_s)
                self.ct_ape.append(abs((to - td) - r.contact_time_s) / r.contact_time_s * 100)
                self.ct_ref_s.append(r.contact_time_s)

    @property
    def ct_err(self) -> list[float]:
        """Contact-time error of each timed pair (s): its toe-off's error minus its touch-down's."""
        return [to - td for td, to in zip(self.td_err, self.to_err)]

    @property
    def precision(self) -> float:
        return self.tp / max(self.tp + self.fp, 1)

    @property
    def recall(self) -> float:
        return self.tp / max(self.tp + self.fn, 1)

    @property
    def f1(self) -> float:
        p, r = self.precision, self.recall
        return 2 * p * r / max(p + r, 1e-12)
