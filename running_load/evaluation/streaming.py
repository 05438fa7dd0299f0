"""Agreement with a reference force, computed while a bag streams: memory bounded by time, not length.

:class:`ReferenceScorer` takes the reference samples and the steps in the order a bag yields them
and holds only what is not settled yet: reference samples newer than the settling horizon (both
streams' progress minus ``horizon_s``), the reference contact still open, and the steps waiting
for their contact. The keys of ``metrics.json`` are documented in :mod:`running_load.offline.report`.

Definitions (as in the papers and :func:`running_load.evaluation.reference.reference_contacts`): reference
contacts are runs of force above 20 N, runs closer than 30 ms merged, shorter than 80 ms dropped,
runs touching the recording's first or last sample left out; a detection matches a contact when
their touch-downs are within 20 ms (nearest first, one to one).
"""

from __future__ import annotations

import collections
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, Generic, Protocol, TypeVar

import numpy as np

from running_load.constants import (
    CONTACT_MERGE_GAP_S,
    CONTACT_THRESHOLD_N,
    MATCH_TOLERANCE_S,
    MIN_REFERENCE_CONTACT_S,
    STANDARD_GRAVITY_MPS2 as G,
)
from running_load.evaluation.impact import ImpactAgreement
from running_load.evaluation.matching import match_contacts
from running_load.evaluation.metrics import bland_altman, mape, stance_agreement
from running_load.evaluation.reference import ReferenceContact, reference_contacts
from running_load.features.loading import compute_features
from running_load.model.base import StepEstimate
from running_load.signal.stance import Stance
from running_load.signal.filters import FloatArray

T = TypeVar("T")

FEATURE_KEYS = ("impact_peak_bw", "active_peak_bw", "impulse_bws", "contact_time_s", "loading_rate_avg_bwps")


class ScoredStep(Protocol):
    """What the scorer reads of a step: the pipeline's ``StepResult`` is one."""

    @property
    def stance(self) -> Stance: ...

    @property
    def estimate(self) -> StepEstimate | None: ...


@dataclass(frozen=True)
class ContactSamples:
    """A complete reference contact with its samples above the threshold.

    Attributes:
        contact: stamps of the contact (indices refer to ``t_s``/``force_n`` here, 0 and len).
        t_s: stamps of the samples above the threshold (s).
        force_n: their force (N).
    """

    contact: ReferenceContact
    t_s: FloatArray
    force_n: FloatArray


class ContactStream:
    """:func:`reference_contacts` over a stream, chunk by chunk, with the same contacts.

    A run is final once the samples seen after its end span the merge gap (no later run can be
    merged into it); the buffer keeps only the samples from the sample before the first run that
    is not final yet.
    """

    def __init__(
        self,
        threshold_n: float = CONTACT_THRESHOLD_N,
        min_contact_s: float = MIN_REFERENCE_CONTACT_S,
        merge_gap_s: float = CONTACT_MERGE_GAP_S,
    ) -> None:
        self.threshold_n = threshold_n
        self.min_contact_s = min_contact_s
        self.merge_gap_s = merge_gap_s
        self._t = np.empty(0)
        self._f = np.empty(0)
        self._at_start = True  # the buffer begins with the recording's first sample

    def push(self, t_s: FloatArray, force_n: FloatArray, final: bool = False) -> list[ContactSamples]:
        """Add samples (in time order); return the contacts completed. ``final``: the recording ends."""
        t = np.concatenate([self._t, t_s])
        f = np.concatenate([self._f, force_n])
        n = len(t)
        if n == 0:
            return []
        above = np.nan_to_num(f, nan=-np.inf) > self.threshold_n
        edges = np.diff(np.r_[0, above.astype(np.int8), 0])
        runs: list[list[int]] = []
        for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
            if runs and t[a] - t[runs[-1][1] - 1] < self.merge_gap_s:
                runs[-1][1] = int(b)
            else:
                runs.append([int(a), int(b)])
        out: list[ContactSamples] = []
        keep_from = max(n - 1, 0)
        for a, b in runs:
            settled = final or (b < n and t[-1] - t[b - 1] >= self.merge_gap_s)
            if not settled:
                keep_from = max(a - 1, 0)
                break
            if (a == 0 and self._at_start) or b >= n:
                continue  # touches the recording's first or last sample: incomplete
            c = reference_contacts(t[a - 1 : b + 1], f[a - 1 : b + 1], self.threshold_n, 0.0, self.merge_gap_s)
            if c and c[0].contact_time_s >= self.min_contact_s:
                out.append(
                    ContactSamples(
                        ReferenceContact(c[0].touchdown_s, c[0].toeoff_s, 0, b - a), t[a:b].copy(), f[a:b].copy()
                    )
                )
        if final:
            keep_from = n
        if keep_from > 0:
            self._at_start = False
        self._t, self._f = t[keep_from:], f[keep_from:]
        return out


class EvenlySpread(Generic[T]):
    """At most ``limit`` items of a stream, evenly spread over it.

    Every k-th is kept, and k doubles (every other kept item dropped) when the list is full.
    Bounded however long the stream.
    """

    def __init__(self, limit: int) -> None:
        self.limit = limit
        self.items: list[T] = []
        self._every = 1
        self._n = 0

    def offer(self, make: Callable[[], T]) -> None:
        """The stream's next item; ``make`` builds it only when it is kept."""
        if self._n % self._every == 0:
            self.items.append(make())
            if len(self.items) > self.limit:
                self.items = self.items[::2]
                self._every *= 2
        self._n += 1


@dataclass
class _Chunks:
    """Samples in arrival order, in small arrays (bounded by the caller's settling)."""

    t: list[float] = field(default_factory=list)
    f: list[float] = field(default_factory=list)

    def take_before(self, cut: float) -> tuple[FloatArray, FloatArray]:
        t = np.asarray(self.t)
        f = np.asarray(self.f)
        k = int(np.searchsorted(t, cut, side="left"))
        self.t, self.f = self.t[k:], self.f[k:]
        return t[:k], f[:k]


class ReferenceScorer:
    """Streams a reference force and the detected steps into the metrics of ``metrics.json``.

    Feed :meth:`add_reference` (each sample, bag order), :meth:`add_step` (each step, time order)
    and :meth:`progress` (the IMU stream's newest stamp, now and then); call :meth:`finish` once.

    Attributes:
        body_mass_kg: for the per-kg and BW figures.
        horizon_s: how far behind both streams' progress a time is settled (s); longer than the
            longest reference contact plus the merge gap, and than a stance's declaration delay.
        lag_limit_s: a reference this far behind the IMU stream no longer holds steps back (s).
        tolerance_s: touch-down matching tolerance (s).
        out_of_order: reference samples dropped for an older stamp than the previous one.
    """

    MAX_OVERLAYS = 24  # twice the overlay picture's 12 panels: at least 12 stay after a halving

    def __init__(
        self,
        body_mass_kg: float,
        horizon_s: float = 1.5,
        tolerance_s: float = MATCH_TOLERANCE_S,
        lag_limit_s: float = 30.0,
    ) -> None:
        self.body_mass_kg = body_mass_kg
        self.horizon_s = horizon_s
        self.lag_limit_s = lag_limit_s
        self.tolerance_s = tolerance_s
        self.out_of_order = 0
        self._contacts = ContactStream()
        self._raw = _Chunks()  # samples not settled yet; the contact finder has seen the first _fed
        self._fed = 0
        self._last_ref_t = -math.inf
        self._imu_t = -math.inf
        self._refs: collections.deque[ContactSamples] = collections.deque()
        self._steps: collections.deque[ScoredStep] = collections.deque()  # ok steps not matched yet
        self._cover: collections.deque[ScoredStep] = collections.deque()  # ok steps the whole-trial sum still needs
        self._first_ref_td = math.nan
        self._last_ref_td = math.nan
        self.n_reference = 0
        self.n_detected = 0
        self._unmatched_step_td: list[float] = []
        #: each matched step's reference, by the step's touch-down: (touch-down, toe-off, contact time, active
        #: peak BW, impulse BW s) of its contact
        self.step_reference: dict[float, tuple[float, float, float, float, float]] = {}
        self._fn = 0
        self._lists: dict[str, list[float]] = {k: [] for k in ("td", "to", "ct", "rmse", "mse", "trunk")}
        self.est_features: dict[str, list[float]] = {k: [] for k in FEATURE_KEYS}
        self.impact = ImpactAgreement()
        self.ref_features: dict[str, list[float]] = {k: [] for k in FEATURE_KEYS}
        # (ms from touch-down, reference BW, estimated BW) of a few pairs, for the overlay plot
        self.overlays: EvenlySpread[tuple[FloatArray, FloatArray, FloatArray]] = EvenlySpread(self.MAX_OVERLAYS)
        # whole trial: samples from the first ok stance window's start to the last one's end
        self._lo = math.nan
        self._hi = -math.inf
        self._sum_sq = 0.0
        self._count = 0
        self._tail_sum_sq = 0.0
        self._tail_count = 0

    # ------------------------------------------------------------------------------- input
    def add_reference(self, t_s: float, force_n: float) -> None:
        """One reference sample (sensor stamp, N)."""
        if not t_s > self._last_ref_t:
            self.out_of_order += 1
            return
        self._last_ref_t = t_s
        self._raw.t.append(t_s)
        self._raw.f.append(force_n)
        if len(self._raw.t) - self._fed >= 4096:
            self._settle()

    def add_step(self, step: ScoredStep) -> None:
        """A step, in time order (failed fits are not detections here, as in the batch figures)."""
        if step.estimate is None:
            return
        self.n_detected += 1
        if math.isnan(self._lo):
            self._lo = float(step.stance.t_s[0])
        end = float(step.stance.t_s[-1])
        if end > self._hi:
            # every unsettled-but-counted tail sample lies before this window's end (it was settled
            # behind the IMU stream, this stance was declared ahead of it): it now counts
            self._sum_sq += self._tail_sum_sq
            self._count += self._tail_count
            self._tail_sum_sq, self._tail_count = 0.0, 0
            self._hi = end
        self._steps.append(step)
        self._cover.append(step)

    def progress(self, imu_stamp_s: float) -> None:
        """The IMU stream has reached this stamp (every step before it has been added)."""
        self._imu_t = max(self._imu_t, imu_stamp_s)
        if len(self._steps) > 100:  # the reference is behind: settle what its lag allows
            self._settle()

    # ------------------------------------------------------------------------------ settling
    def _flush_chunk(self, final: bool) -> None:
        t = np.asarray(self._raw.t[self._fed :])
        f = np.asarray(self._raw.f[self._fed :])
        self._fed = len(self._raw.t)
        for c in self._contacts.push(t, f, final=final):
            self._refs.append(c)
            self.n_reference += 1
            if math.isnan(self._first_ref_td):
                self._first_ref_td = c.contact.touchdown_s
            self._last_ref_td = c.contact.touchdown_s

    def _cut(self) -> float:
        # a reference that stopped (or runs more than lag_limit_s behind the IMU in the bag) no
        # longer holds the steps back: what it would bring later is scored as missing
        cut = max(min(self._imu_t, self._last_ref_t), self._imu_t - self.lag_limit_s) - self.horizon_s
        # never between a step and a contact that could pair: move the cut before such a touch-down
        tds = sorted(
            [s.stance.touchdown_s for s in self._steps] + [c.contact.touchdown_s for c in self._refs], reverse=True
        )
        for td in tds:
            if td < cut + self.tolerance_s and td >= cut - self.tolerance_s:
                cut = td - self.tolerance_s - 1e-9
        return cut

    def _settle(self, cut: float | None = None) -> None:
        # every contact before the cut is complete: the reference stream has passed it by the
        # horizon, longer than the longest contact and the merge gap
        self._flush_chunk(final=cut == math.inf)
        cut = self._cut() if cut is None else cut
        refs = list(_pop_while(self._refs, lambda c: c.contact.touchdown_s < cut))
        steps = list(_pop_while(self._steps, lambda s: s.stance.touchdown_s < cut))
        if refs or steps:
            self._score(refs, steps)
        self._whole_trial(*self._raw.take_before(cut))
        self._fed = len(self._raw.t)  # the contact finder saw them all just above

    def _score(self, refs: list[ContactSamples], steps: list[ScoredStep]) -> None:
        match = match_contacts([s.stance.touchdown_s for s in steps], [c.contact for c in refs], self.tolerance_s)
        paired_steps = {i for i, _ in match.pairs}
        self._unmatched_step_td += [s.stance.touchdown_s for i, s in enumerate(steps) if i not in paired_steps]
        self._fn += len(refs) - len(match.pairs)
        m = self.body_mass_kg
        for i, j in match.pairs:
            s, c = steps[i], refs[j]
            r = c.contact
            assert s.estimate is not None
            self._lists["td"].append(abs(s.stance.touchdown_s - r.touchdown_s) * 1e3)
            self._lists["to"].append(abs(s.stance.toeoff_s - r.toeoff_s) * 1e3)
            self._lists["ct"].append(abs(s.stance.contact_time_s - r.contact_time_s) / r.contact_time_s * 100)
            est = s.estimate.evaluate(c.t_s)
            refk = c.force_n / m
            agree = stance_agreement(est, refk)
            self._lists["rmse"].append(agree.rmse_bw)
            self._lists["mse"].append(agree.mse_nkg2)
            self._lists["trunk"].append(s.estimate.trunk_mse_mps2sq)
            t_rel = c.t_s - r.touchdown_s
            ref_peak = ref_impulse = math.nan
            if len(t_rel) >= 4:
                fe = compute_features(t_rel, est, r.contact_time_s)
                fr = compute_features(t_rel, refk, r.contact_time_s)
                ref_peak, ref_impulse = fr.active_peak_bw, fr.impulse_bws
                for key in ("active_peak_bw", "impulse_bws"):
                    self.est_features[key].append(getattr(fe, key))
                    self.ref_features[key].append(getattr(fr, key))
                if fe.has_impact_transient and fr.has_impact_transient:
                    # an impact peak exists only where its curve has a transient (features/loading.py)
                    self.est_features["impact_peak_bw"].append(fe.impact_peak_bw)
                    self.ref_features["impact_peak_bw"].append(fr.impact_peak_bw)
                self.impact.add(fe, fr)
                if math.isfinite(fe.loading_rate_avg_bwps) and math.isfinite(fr.loading_rate_avg_bwps):
                    # NaN where a curve has no rising edge to measure
                    self.est_features["loading_rate_avg_bwps"].append(fe.loading_rate_avg_bwps)
                    self.ref_features["loading_rate_avg_bwps"].append(fr.loading_rate_avg_bwps)
                self.est_features["contact_time_s"].append(s.stance.contact_time_s)
                self.ref_features["contact_time_s"].append(r.contact_time_s)
            self.step_reference[s.stance.touchdown_s] = (
                r.touchdown_s,
                r.toeoff_s,
                r.contact_time_s,
                ref_peak,
                ref_impulse,
            )
            self.overlays.offer(lambda: ((c.t_s - r.touchdown_s) * 1e3, c.force_n / (m * G), est / G))

    def _whole_trial(self, t: FloatArray, f: FloatArray) -> None:
        if len(t) == 0:
            return
        est = np.zeros(len(t))
        while self._cover and self._cover[0].stance.toeoff_s < t[0]:
            self._cover.popleft()
        for s in self._cover:
            if s.stance.touchdown_s > t[-1]:
                break
            sel = (t >= s.stance.touchdown_s) & (t <= s.stance.toeoff_s)
            if sel.any():
                assert s.estimate is not None
                est[sel] = s.estimate.evaluate(t[sel])
        inside = t >= self._lo if not math.isnan(self._lo) else np.zeros(len(t), dtype=bool)
        sq = (est - f / self.body_mass_kg) ** 2
        committed = inside & (t <= self._hi)
        self._sum_sq += float(np.sum(sq[committed]))
        self._count += int(committed.sum())
        tail = inside & (t > self._hi)
        self._tail_sum_sq += float(np.sum(sq[tail]))
        self._tail_count += int(tail.sum())

    # -------------------------------------------------------------------------------- result
    def finish(self) -> dict[str, Any]:
        """Settle everything and return the metrics (the recording has ended)."""
        self._settle(math.inf)
        tol = self.tolerance_s
        fp = 0
        if self.n_reference:
            lo, hi = self._first_ref_td - tol, self._last_ref_td + tol
            fp = sum(1 for td in self._unmatched_step_td if lo <= td <= hi)
        tp = len(self._lists["rmse"])
        prec = tp / max(tp + fp, 1)
        rec = tp / max(tp + self._fn, 1)
        L = self._lists
        ba = {}
        for key in FEATURE_KEYS:
            b = bland_altman(self.est_features[key], self.ref_features[key])
            ba[key] = {"n": b.n, "bias": b.bias, "loa_low": b.loa_low, "loa_high": b.loa_high}
        trunk = L["trunk"]
        imp_e, imp_r = self.est_features["impact_peak_bw"], self.ref_features["impact_peak_bw"]
        return {
            "n_reference_stances": self.n_reference,
            "n_detected_stances": self.n_detected,
            "stance_f1": 2 * prec * rec / max(prec + rec, 1e-12),
            "touchdown_error_ms_median": _median(L["td"]),
            "toeoff_error_ms_median": _median(L["to"]),
            "contact_time_mape": _mean(L["ct"]),
            "grf_rmse_bw_median": _median(L["rmse"]),
            "grf_rmse_bw_mean": _mean(L["rmse"]),
            "whole_trial_rmse_bw": math.sqrt(self._sum_sq / self._count) / G if self._count else math.nan,
            "active_peak_mape": mape(self.est_features["active_peak_bw"], self.ref_features["active_peak_bw"]),
            "impact_peak_bias_bw": float(np.mean(np.subtract(imp_e, imp_r))) if imp_e else math.nan,
            "impulse_mape": mape(self.est_features["impulse_bws"], self.ref_features["impulse_bws"]),
            "grf_mse_nkg2_mean": _mean(L["mse"]),
            "trunk_mse_mps2_mean": float(np.nanmean(trunk)) if trunk and np.any(np.isfinite(trunk)) else math.nan,
            "bland_altman": ba,
        } | self.impact.as_dict()


def _pop_while(dq: collections.deque, keep_popping: Any) -> Iterator[Any]:
    while dq and keep_popping(dq[0]):
        yield dq.popleft()


def _median(x: list[float]) -> float:
    return float(np.median(x)) if x else math.nan


def _mean(x: list[float]) -> float:
    return float(np.mean(x)) if x else math.nan
