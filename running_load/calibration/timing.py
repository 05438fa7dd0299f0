"""The athlete's event timing: the lag between the trunk's events and the force's contacts."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.stats

from running_load.calibration.data import detected_and_matched
from running_load.constants import CONTACT_THRESHOLD_N, MERGED_REFERENCE_CONTACT_S
from running_load.errors import CalibrationError
from running_load.evaluation.reference import ReferenceContact
from running_load.segmentation import DetectorSettings
from running_load.segmentation.settings import EDGE_LAG_REF_STEP_S
from running_load.signal.stance import Stance

#: the trunk's events are paired with the force's contacts this far apart before the offsets are known
TIMING_WINDOW_S = 0.15
#: fewest paired stances for a timing calibration
MIN_TIMING_STANCES = 10
#: the calibration's stances must span rhythms this far apart (s) before it fits the athlete's
#: toe-off slope against the rhythm: at a typical toe-off scatter and a session's few dozen
#: stances, a slope over a narrower span carries a standard error as large as the population's
#: gain itself (``edge_toeoff_lag_step_gain``, 0.30 s/s)
MIN_RHYTHM_SPAN_S = 0.05


@dataclass(frozen=True)
class TimingCalibration:
    """The athlete's lag between the trunk's events and the force's contacts.

    Attributes:
        td_offset_s / to_offset_s: the detector's offsets with the athlete's lag applied.
        td_shift_s / to_shift_s: what the calibration added to the starting offsets (median of
            force minus trunk over the paired stances; the toe-off's at the reference rhythm).
        td_spread_s / to_spread_s: median absolute deviation of those differences (the
            toe-off's about the athlete's line in the rhythm).
        n_paired: stances paired within :data:`TIMING_WINDOW_S`.
        to_offset_step_gain: the detector's ``to_offset_step_gain`` with the athlete's slope
            applied (s/s).
        to_gain_shift: the athlete's slope of the toe-off difference against the stream's rhythm
            (s/s, Theil-Sen), added to the starting gain; 0 when the stances' rhythms span less
            than :data:`MIN_RHYTHM_SPAN_S`.
        rhythm_range_s: the rhythms the stances spanned (s), NaN when not known.
    """

    td_offset_s: float
    to_offset_s: float
    td_shift_s: float
    to_shift_s: float
    td_spread_s: float
    to_spread_s: float
    n_paired: int
    to_offset_step_gain: float = 0.0
    to_gain_shift: float = 0.0
    rhythm_range_s: tuple[float, float] = (math.nan, math.nan)

    def settings(self, detector: DetectorSettings) -> DetectorSettings:
        """``detector`` with the athlete's offsets."""
        return dataclasses.replace(
            detector,
            td_offset_s=self.td_offset_s,
            to_offset_s=self.to_offset_s,
            to_offset_step_gain=self.to_offset_step_gain,
        )


def calibrate_timing(
    bags: Sequence[Path],
    reference_topic: str,
    body_mass_kg: float,
    detector: DetectorSettings,
    imu_topic: str | None = None,
    threshold_n: float = CONTACT_THRESHOLD_N,
) -> TimingCalibration:
    """The offsets that put the detector's events on the force's contacts, for this athlete.

    The detector's stances are paired with the force's contacts over a wide window
    (:data:`TIMING_WINDOW_S`: a touch-down 40 ms off is still paired), the median difference of
    touch-downs and of toe-offs is added to the starting offsets, and the result is clipped to the
    parameters' range. Only ``free_fall_edges`` applies offsets.

    Raises:
        CalibrationError: another event method, or fewer than :data:`MIN_TIMING_STANCES` pairs.
    """
    if detector.event_method != "free_fall_edges":
        raise CalibrationError(f"timing calibration needs event_method free_fall_edges, not {detector.event_method}")
    d_td: list[float] = []
    d_to: list[float] = []
    rhythm: list[float] = []
    for bag in bags:
        res, matched = detected_and_matched(
            bag, reference_topic, body_mass_kg, detector, imu_topic, threshold_n, TIMING_WINDOW_S
        )
        a, b = paired_differences(
            [(s.stance.touchdown_s, s.stance.toeoff_s) for s in res.steps], matched.contacts, matched.match.pairs
        )
        d_td += a
        d_to += b
        rhythm += paired_rhythms([s.stance for s in res.steps], matched.contacts, matched.match.pairs)
    if len(d_td) < MIN_TIMING_STANCES:
        raise CalibrationError(
            f"{len(d_td)} detected stances lie within {TIMING_WINDOW_S * 1e3:.0f} ms of a force contact; "
            f"at least {MIN_TIMING_STANCES} are needed to calibrate the timing"
        )
    return timing_from_differences(detector, d_td, d_to, rhythm)


def _timing_pairs(contacts: Sequence[ReferenceContact], pairs: Sequence[tuple[int, int]]) -> list[tuple[int, int]]:
    """The pairs whose contact can time events: not a merged double contact of one plate."""
    return [(i, j) for i, j in pairs if contacts[j].contact_time_s <= MERGED_REFERENCE_CONTACT_S]


def paired_rhythms(
    stances: Sequence[Stance], contacts: Sequence[ReferenceContact], pairs: Sequence[tuple[int, int]]
) -> list[float]:
    """Detection ``i``'s rhythm for each pair :func:`paired_differences` keeps, in its order.

    The rhythm is the stance's ``extra["rhythm_s"]``, NaN if absent.
    """
    return [float(stances[i].extra.get("rhythm_s", math.nan)) for i, _ in _timing_pairs(contacts, pairs)]


def paired_differences(
    events: Sequence[tuple[float, float]], contacts: Sequence[ReferenceContact], pairs: Sequence[tuple[int, int]]
) -> tuple[list[float], list[float]]:
    """Force minus trunk at touch-down and at toe-off for each ``(event, contact)`` pair (s).

    ``events[i]`` is detection ``i``'s ``(touch-down, toe-off)``. A contact longer than
    :data:`~running_load.constants.MERGED_REFERENCE_CONTACT_S` is two steps without flight on one
    plate: its toe-off is the second step's, so it times neither event.
    """
    d_td, d_to = [], []
    for i, j in _timing_pairs(contacts, pairs):
        d_td.append(contacts[j].touchdown_s - events[i][0])
        d_to.append(contacts[j].toeoff_s - events[i][1])
    return d_td, d_to


def timing_from_differences(
    detector: DetectorSettings,
    d_td_s: Sequence[float],
    d_to_s: Sequence[float],
    rhythm_s: Sequence[float] | None = None,
) -> TimingCalibration:
    """The athlete's offsets from paired events: the median of force minus trunk added to ``detector``'s.

    ``d_td_s`` / ``d_to_s``: the force's touch-down (toe-off) minus the detector's, one per paired
    stance (s). ``rhythm_s``: each stance's rhythm (the detector's ``extra["rhythm_s"]``, s), or
    None. When the rhythms span at least :data:`MIN_RHYTHM_SPAN_S` (a lab session at several
    speeds), the toe-off difference is a line in the rhythm (Theil-Sen: robust to the stances
    whose cue failed), its slope added to ``to_offset_step_gain`` and its value at the reference
    rhythm to ``to_offset_s``: a runner's toe-off lag changes with the rhythm by its own amount
    (``lab/results/validation.md`` compares the line with one toe-off offset per athlete on the
    Hamner runners). What :func:`calibrate_timing` does with a bag's pairs; the validation calls
    it on recordings.

    Raises:
        CalibrationError: fewer than :data:`MIN_TIMING_STANCES` pairs, or lists of different lengths.
    """
    if (
        len(d_td_s) != len(d_to_s)
        or len(d_td_s) < MIN_TIMING_STANCES
        or (rhythm_s is not None and len(rhythm_s) != len(d_to_s))
    ):
        raise CalibrationError(
            f"{min(len(d_td_s), len(d_to_s))} paired stances; at least {MIN_TIMING_STANCES} are needed to calibrate the"
            " timing"
        )
    d_td, d_to = np.asarray(d_td_s, dtype=float), np.asarray(d_to_s, dtype=float)
    # an unknown rhythm (NaN) is the reference's: the detector then scales nothing by it
    rhythm = np.full(len(d_to), EDGE_LAG_REF_STEP_S) if rhythm_s is None else np.asarray(rhythm_s, dtype=float)
    known = np.isfinite(rhythm)
    rhythm = np.where(known, rhythm, EDGE_LAG_REF_STEP_S)
    span = (float(rhythm[known].min()), float(rhythm[known].max())) if known.any() else (math.nan, math.nan)
    slope = 0.0
    if known.sum() >= MIN_TIMING_STANCES and span[1] - span[0] >= MIN_RHYTHM_SPAN_S:
        slope = float(scipy.stats.theilslopes(d_to[known], rhythm[known]).slope)
    limit = 0.15  # the offsets' parameter range
    gain = float(np.clip(detector.to_offset_step_gain + slope, -1.0, 1.0))
    slope = gain - detector.to_offset_step_gain  # what the clipped gain applies
    to_residual = d_to - slope * (rhythm - EDGE_LAG_REF_STEP_S)
    td_shift, to_shift = float(np.median(d_td)), float(np.median(to_residual))
    return TimingCalibration(
        td_offset_s=float(np.clip(detector.td_offset_s + td_shift, -limit, limit)),
        to_offset_s=float(np.clip(detector.to_offset_s + to_shift, -limit, limit)),
        td_shift_s=td_shift,
        to_shift_s=to_shift,
        td_spread_s=float(np.median(np.abs(d_td - td_shift))),
        to_spread_s=float(np.median(np.abs(to_residual - to_shift))),
        n_paired=len(d_td),
        to_offset_step_gain=gain,
        to_gain_shift=slope,
        rhythm_range_s=span,
    )
