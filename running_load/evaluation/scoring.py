"""Stances against a recorded force: reference contacts -> matching -> scoring, in one chain.

:func:`match_reference` finds the force's contacts (:data:`~running_load.constants.CONTACT_THRESHOLD_N`)
and pairs detected touch-downs with them (:data:`~running_load.constants.MATCH_TOLERANCE_S`);
the result turns the pairs into :class:`ReferenceStance` (a trunk stance with the force over its
reference contact) or scores estimates on them. :func:`reference_stances` builds stances from
the force alone (validating the models without the detector), :func:`score_model` runs a model
over reference stances.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from running_load.constants import CONTACT_THRESHOLD_N, MATCH_TOLERANCE_S
from running_load.errors import FitError, SettingsError, StanceInputError
from running_load.evaluation.impact import ImpactAgreement
from running_load.evaluation.matching import ContactMatch, match_contacts
from running_load.evaluation.metrics import bland_altman, mape, stance_agreement
from running_load.evaluation.reference import ReferenceContact, reference_contacts
from running_load.features.loading import compute_features
from running_load.model.base import LoadModel, StepEstimate
from running_load.signal.filters import FloatArray
from running_load.signal.stance import Stance, shared_impulse_period, trunk_impulse

#: samples kept on each side of a contact, so the zero-phase filter settles before touch-down
WINDOW_PAD_S = 0.04


@dataclass
class ReferenceStance:
    """A stance with the recorded force to compare against.

    Attributes:
        trial: where it comes from (a trial index, a bag path).
        contact: the reference contact.
        stance: the trunk stance (from the force's events, or the detector's).
        t_ref_s: stamps of the force samples above the threshold (s).
        force_ref_per_kg: their force per body mass (N/kg).
    """

    trial: Any
    contact: ReferenceContact
    stance: Stance
    t_ref_s: np.ndarray
    force_ref_per_kg: np.ndarray


@dataclass(frozen=True)
class MatchedForce:
    """The force over one reference contact that a detection matched.

    Attributes:
        detection: index of the detection (in the touch-downs handed to :func:`match_reference`).
        contact: the reference contact.
        t_s: stamps of the force samples above the threshold (s).
        force_per_kg: their force per body mass (N/kg).
    """

    detection: int
    contact: ReferenceContact
    t_s: FloatArray
    force_per_kg: FloatArray


@dataclass(frozen=True)
class ReferenceMatch:
    """Detections paired with the contacts of a recorded force.

    Attributes:
        contacts: every complete reference contact.
        match: the pairing (pairs, false positives, false negatives).
        forces: the force of each pair, in pair order.
    """

    contacts: list[ReferenceContact]
    match: ContactMatch
    forces: list[MatchedForce]

    def stances(self, trial: Any, stances: Sequence[Stance]) -> list[ReferenceStance]:
        """Return each matched detection's stance with its force; ``stances[k]`` belongs to touch-down ``k``."""
        return [ReferenceStance(trial, m.contact, stances[m.detection], m.t_s, m.force_per_kg) for m in self.forces]

    def score(self, label: str, estimates: Sequence[StepEstimate]) -> ModelScore:
        """Score estimates (``estimates[k]`` belongs to touch-down ``k``) on the matched contacts."""
        score = ModelScore(label)
        for m in self.forces:
            score.add(estimates[m.detection], m.contact, m.t_s, m.force_per_kg)
        return score


def match_reference(
    touchdowns_s: Sequence[float],
    t_s: npt.ArrayLike,
    force_n: npt.ArrayLike,
    body_mass_kg: float,
    threshold_n: float = CONTACT_THRESHOLD_N,
    tolerance_s: float = MATCH_TOLERANCE_S,
    merged_longer_than_s: float | None = None,
) -> ReferenceMatch:
    """Find the contacts of a recorded force and pair detected touch-downs with them.

    Args:
        touchdowns_s: the detections' touch-downs (s, the force's clock).
        t_s: the recorded vertical force's stamps (s).
        force_n: the recorded vertical force (N).
        body_mass_kg: for the force per kg of the pairs.
        threshold_n: contact threshold (N).
        tolerance_s: largest touch-down difference of a pair (s).
        merged_longer_than_s: see :func:`~running_load.evaluation.matching.match_contacts` (the
            second contact of a merged double contact has no pair and no force).
    """
    t = np.asarray(t_s, dtype=float)
    f = np.asarray(force_n, dtype=float)
    contacts = reference_contacts(t, f, threshold_n=threshold_n)
    match = match_contacts(touchdowns_s, contacts, tolerance_s, merged_longer_than_s)
    forces = []
    for i, j in match.pairs:
        c = contacts[j]
        sl = slice(c.start_index, c.stop_index)
        forces.append(MatchedForce(i, c, t[sl], f[sl] / body_mass_kg))
    return ReferenceMatch(contacts, match, forces)


class Recording(Protocol):
    """A recording with a reference force (:class:`lab.datasets.alcantara.Trial` is one)."""

    index: Any
    t_s: FloatArray
    vertical_mps2: FloatArray
    force_n: FloatArray
    body_mass_kg: float


def reference_stances(trial: Recording, step_time: str = "next") -> list[ReferenceStance]:
    """Stances of one recording from its force, with the step time for the impulse balance.

    Each stance window is padded by :data:`WINDOW_PAD_S` on both sides.

    Args:
        trial: the recording (its ``index`` labels the stances).
        step_time: ``"next"`` (this touch-down to the next, as in the issue; the last stance uses
            the previous step), ``"previous"`` (the previous touch-down to this one, as a live
            detector knows it at toe-off; the first stance then has none) or ``"half_stride"``
            (``"previous"``, with the impulse balanced over half the stride ending at this
            touch-down, shared with the stance before as the trunk's impulses share it, as the
            detector gives it: ``Stance.impulse_period_s``).
    """
    if step_time not in ("next", "previous", "half_stride"):
        raise SettingsError(f"step_time must be 'next', 'previous' or 'half_stride', got {step_time!r}")
    contacts = reference_contacts(trial.t_s, trial.force_n, threshold_n=CONTACT_THRESHOLD_N)
    out = []
    for k, c in enumerate(contacts):
        prev = c.touchdown_s - contacts[k - 1].touchdown_s if k > 0 else None
        nxt = contacts[k + 1].touchdown_s - c.touchdown_s if k + 1 < len(contacts) else None
        step = (nxt if nxt is not None else prev) if step_time == "next" else prev
        period = None
        if step_time == "half_stride" and prev is not None:
            period = 0.5 * (c.touchdown_s - contacts[k - 2].touchdown_s) if k > 1 else prev
            p = contacts[k - 1]
            period = shared_impulse_period(
                period,
                trunk_impulse(trial.t_s, trial.vertical_mps2, c.touchdown_s, c.toeoff_s),
                trunk_impulse(trial.t_s, trial.vertical_mps2, p.touchdown_s, p.toeoff_s),
            )
        m = (trial.t_s >= c.touchdown_s - WINDOW_PAD_S) & (trial.t_s <= c.toeoff_s + WINDOW_PAD_S)
        stance = Stance(trial.t_s[m], trial.vertical_mps2[m], c.touchdown_s, c.toeoff_s, step, impulse_period_s=period)
        sl = slice(c.start_index, c.stop_index)
        out.append(ReferenceStance(trial.index, c, stance, trial.t_s[sl], trial.force_n[sl] / trial.body_mass_kg))
    return out


@dataclass
class ModelScore:
    """Per-stance results of one model over a set of reference stances."""

    label: str
    rmse_bw: list[float] = field(default_factory=list)
    mse_nkg2: list[float] = field(default_factory=list)
    trunk_mse: list[float] = field(default_factory=list)
    fit_ms: list[float] = field(default_factory=list)
    est: dict[str, list[float]] = field(default_factory=lambda: {"impact": [], "active": [], "impulse": []})
    ref: dict[str, list[float]] = field(default_factory=lambda: {"impact": [], "active": [], "impulse": []})
    failures: list[str] = field(default_factory=list)
    impact: ImpactAgreement = field(default_factory=ImpactAgreement)

    def add(
        self, est: StepEstimate, contact: ReferenceContact, t_ref_s: FloatArray, force_ref_per_kg: FloatArray
    ) -> None:
        """Score one estimate against the force over its reference contact."""
        e = est.evaluate(t_ref_s)
        self.rmse_bw.append(stance_agreement(e, force_ref_per_kg).rmse_bw)
        self.mse_nkg2.append(stance_agreement(e, force_ref_per_kg).mse_nkg2)
        self.trunk_mse.append(est.trunk_mse_mps2sq)
        self.fit_ms.append(est.fit_time_s * 1e3)
        tc = contact.contact_time_s
        t_rel = t_ref_s - contact.touchdown_s
        fe = compute_features(t_rel, e, tc)
        fr = compute_features(t_rel, force_ref_per_kg, tc)
        for key, attr in (("impact", "impact_peak_bw"), ("active", "active_peak_bw"), ("impulse", "impulse_bws")):
            # the impact peak is NaN where a curve has no transient: such pairs drop out of its figures
            self.est[key].append(getattr(fe, attr))
            self.ref[key].append(getattr(fr, attr))
        self.impact.add(fe, fr)

    def row(self) -> dict[str, Any]:
        r = np.asarray(self.rmse_bw)
        e = {k: np.asarray(v) for k, v in self.est.items()}
        f = {k: np.asarray(v) for k, v in self.ref.items()}
        return {
            "label": self.label,
            "n": len(r),
            "failed": len(self.failures),
            "rmse_median": float(np.median(r)) if r.size else float("nan"),
            "rmse_mean": float(np.mean(r)) if r.size else float("nan"),
            "active_mape": mape(e["active"], f["active"]),
            "impulse_mape": mape(e["impulse"], f["impulse"]),
            "impact_bias": self.impact.as_dict()["impact_peak_bias_bw"],
            "mse_nkg2": float(np.mean(self.mse_nkg2)) if r.size else float("nan"),
            "trunk_mse": float(np.nanmean(self.trunk_mse)) if np.any(np.isfinite(self.trunk_mse)) else float("nan"),
            "fit_ms_median": float(np.median(self.fit_ms)) if self.fit_ms else float("nan"),
            "ba": {k: bland_altman(e[k], f[k]) for k in e},
            "impact_agreement": self.impact.as_dict(),
        }


def score_model(label: str, model: LoadModel, stances: Sequence[ReferenceStance]) -> ModelScore:
    """Run one model on every stance; failures are counted and named, never dropped."""
    score = ModelScore(label)
    for rs in stances:
        try:
            est = model.estimate(rs.stance)
        except (StanceInputError, FitError) as exc:
            score.failures.append(f"trial {rs.trial} @ {rs.contact.touchdown_s:.3f} s: {exc}")
            continue
        score.add(est, rs.contact, rs.t_ref_s, rs.force_ref_per_kg)
    return score


def merge_scores(scores: Sequence[ModelScore]) -> ModelScore:
    """One score over the stances of several (each stance scored once, by its own fold)."""
    merged = ModelScore(scores[0].label if scores else "")
    for s in scores:
        for name in ("rmse_bw", "mse_nkg2", "trunk_mse", "fit_ms", "failures"):
            getattr(merged, name).extend(getattr(s, name))
        for key in merged.est:
            merged.est[key].extend(s.est[key])
            merged.ref[key].extend(s.ref[key])
        merged.impact.extend(s.impact)
    return merged


__all__ = [
    "WINDOW_PAD_S",
    "MatchedForce",
    "ModelScore",
    "ReferenceMatch",
    "Recording",
    "ReferenceStance",
    "match_reference",
    "merge_scores",
    "reference_stances",
    "score_model",
]
