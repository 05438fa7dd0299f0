"""Agreement of the foot labels with a split force plate, streamed (no ROS import).

A bag with ``<reference>/left`` and ``<reference>/right`` (each foot's vertical force, as
``import_trc`` writes for a split treadmill) tells the foot of every contact; each detected step
is paired with the nearest contact of either foot (touch-downs within the matching tolerance) and
its label compared. Memory: the contacts and one (touch-down, label) pair per step.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from running_load.constants import MATCH_TOLERANCE_S
from running_load.evaluation.matching import match_contacts
from running_load.evaluation.reference import ReferenceContact
from running_load.evaluation.streaming import ContactStream

FEET = ("L", "R")
_CHUNK = 4096
#: a reference whose feet alternate as running's do puts about half the contacts on each belt; below this share
#: on one belt it tells no foot
MIN_SHARE_PER_FOOT = 0.25


class FootScorer:
    """``foot_label_accuracy`` (correct of the labelled steps) and ``foot_label_coverage``."""

    def __init__(self, tolerance_s: float = MATCH_TOLERANCE_S) -> None:
        self.tolerance_s = tolerance_s
        self._streams = {foot: ContactStream() for foot in FEET}
        self._pending: dict[str, tuple[list[float], list[float]]] = {foot: ([], []) for foot in FEET}
        self._contacts: list[tuple[ReferenceContact, str]] = []
        self._steps: list[tuple[float, str]] = []
        self.samples = 0

    def add_reference(self, foot: str, t_s: float, force_n: float) -> None:
        """One sample of one foot's force (``L`` or ``R``), in time order per foot."""
        t, f = self._pending[foot]
        t.append(t_s)
        f.append(force_n)
        self.samples += 1
        if len(t) >= _CHUNK:
            self._flush(foot, final=False)

    def add_step(self, touchdown_s: float, foot: str) -> None:
        """A detected step and its label (``L``, ``R`` or empty)."""
        self._steps.append((touchdown_s, foot))

    def _flush(self, foot: str, final: bool) -> None:
        t, f = self._pending[foot]
        for c in self._streams[foot].push(np.asarray(t, dtype=float), np.asarray(f, dtype=float), final=final):
            self._contacts.append((c.contact, foot))
        self._pending[foot] = ([], [])

    def finish(self) -> dict[str, Any]:
        """The figures (empty when no per-foot force arrived)."""
        if not self.samples:
            return {}
        for foot in FEET:
            self._flush(foot, final=True)
        contacts = sorted(self._contacts, key=lambda c: c[0].touchdown_s)
        match = match_contacts([td for td, _ in self._steps], [c for c, _ in contacts], self.tolerance_s)
        labelled = [(self._steps[i][1], contacts[j][1]) for i, j in match.pairs if self._steps[i][1]]
        correct = sum(a == b for a, b in labelled)
        per_foot = {foot: sum(f == foot for _, f in contacts) for foot in FEET}
        out = {
            "n_foot_reference_contacts": len(contacts),
            "foot_label_accuracy": correct / len(labelled) if labelled else math.nan,
            "foot_label_coverage": len(labelled) / len(match.pairs) if match.pairs else math.nan,
            "foot_labelled_steps": len(labelled),
            "foot_reference_contacts_left": per_foot["L"],
            "foot_reference_contacts_right": per_foot["R"],
            "foot_reference_note": "",
        }
        if contacts and min(per_foot.values()) < MIN_SHARE_PER_FOOT * len(contacts):
            # one belt holds (nearly) every contact: a treadmill run on one belt, or the belts' topics swapped for
            # one total; the agreement would score the reference, not the labels
            out["foot_label_accuracy"] = math.nan
            out["foot_reference_note"] = (
                f"not scored: the reference puts {per_foot['L']} contacts on the left belt and {per_foot['R']} on the "
                "right (running alternates feet: one belt, or one belt's topic wrong)"
            )
        return out


__all__ = ["FEET", "FootScorer"]
