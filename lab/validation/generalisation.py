"""Every runner, speed and site, with one runner left out: stance events, foot labels, load.

Writes the ``generalisation`` section of ``lab/results/validation.md``. Data: the six Hamner & Delp
(2013) runners at 2-5 m/s (a virtual IMU from the pelvis markers, ``sacrum``, and from the upper
trunk, ``c7``, see :mod:`running_load.io.trc`; per-foot force) and the Alcantara et al. (2022)
runner (a real sacral accelerometer, 21 trials; one force plate).

What is tuned, and how it is held out: the detector's population offsets (``td_offset_s``,
``edge_toeoff_lag_s``) are the median over runners of each runner's median lag; every runner's
figures here use the offsets of the *other six* runners. The calibrated figures calibrate on the
first half of the stances of each of a runner's trials (every speed, as a lab session would) and
score the second half.

Usage::

    python -m lab.validation.generalisation --hamner ../shared/data/hamner2013_running \
        --alcantara ../shared/data/alcantara2022_sacral_accel_grf --out lab/results/validation.md
"""

from __future__ import annotations

import argparse
import collections
import csv
import dataclasses
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import scipy.stats

from running_load.calibration import (
    TIMING_WINDOW_S,
    CalibrationError,
    CalibrationSettings,
    calibrate,
    paired_differences,
    paired_rhythms,
    timing_from_differences,
)
from running_load.pipeline.config import load_model
from running_load.constants import (
    CONTACT_THRESHOLD_N,
    MATCH_TOLERANCE_S,
    MERGED_REFERENCE_CONTACT_S,
    STANDARD_GRAVITY_MPS2,
)
from running_load.errors import DataFormatError, RunningLoadError
from lab.datasets.alcantara import load_trials
from running_load.io.trc import read_mot_grf, read_trc, virtual_imu
from running_load.evaluation.matching import EventTally, match_contacts
from running_load.model import make_model
from running_load.evaluation.reference import ReferenceContact, reference_contacts
from running_load.segmentation import DetectedStance, DetectorSettings, StanceDetector
from running_load.segmentation.settings import EDGE_LAG_REF_STEP_S
from running_load.signal.filters import level_crossing
from running_load.evaluation import ReferenceStance, score_model
from lab.validation.report import replace_section

#: events this far from a contact still tell the lag when the offsets are fitted
LAG_PAIRING_S = 0.08
#: contacts longer than this in a single-plate force are two merged contacts (no flight between)
MAX_REFERENCE_CONTACT_S = MERGED_REFERENCE_CONTACT_S
#: a contact this close to either end of the IMU stream cannot be seen whole by any detector (the
#: flight before it or after it is missing): it is left out of the reference
IMU_SPAN_MARGIN_S = 0.05
SITE_OF = {"sacrum": "pelvis", "c7": "upper_back"}


@dataclass
class Recording:
    """One trial at one sensor site, with its reference contacts.

    Attributes:
        runner / speed_mps / site: what it is (site ``sacrum`` or ``c7``).
        t_s / accel_mps2 / gyro_radps: the IMU stream (gyro None: accelerometer only).
        body_mass_kg: the runner's mass.
        contacts: reference contacts with the foot (``L``, ``R``, None: one plate) and the
            force over the contact per kg.
        label: trial label for the tables.
    """

    runner: str
    speed_mps: float
    site: str
    t_s: np.ndarray
    accel_mps2: np.ndarray
    gyro_radps: np.ndarray | None
    body_mass_kg: float
    contacts: list[tuple[ReferenceContact, str | None, np.ndarray, np.ndarray]]
    label: str


def hamner_masses(folder: Path) -> dict[str, float]:
    """Each Hamner runner's body mass (kg, ``subjects.csv``: the scaled model's)."""
    masses = {}
    with open(folder / "subjects.csv", newline="") as fh:
        for row in csv.DictReader(fh):
            masses[row["subject"]] = float(row["body_mass_kg_scaled_model"])
    return masses


def hamner_recordings(
    folder: Path,
    subjects: Sequence[str] | None = None,
    speeds: Sequence[float] | None = None,
    cutoff_hz: float = 12.0,
) -> list[Recording]:
    """Both sites of every Hamner trial (per-foot contacts from each belt, 20 N); ``subjects``/``speeds`` select some.

    Trials are the ``Run_<speed>.trc`` files beside their ``_grf.mot`` (every speed found, unless
    ``speeds`` names some). A trial or site that cannot be read (a missing marker or file, a header
    that does not match) is left out with a one-line note on stderr, so one odd file does not stop
    a validation; a force file without the split per belt gives contacts without a foot. ``cutoff_hz``:
    the markers' low-pass (:func:`running_load.io.trc.virtual_imu`).
    """
    masses = hamner_masses(folder)
    out = []
    for sub in sorted(masses):
        if subjects is not None and sub not in subjects:
            continue
        found = {}
        for trc in sorted((folder / sub).glob("Run_*.trc")):
            try:
                found[float(trc.stem.split("_", 1)[1])] = trc
            except ValueError:
                continue
        for speed in sorted(found) if speeds is None else [float(v) for v in speeds]:
            if speed not in found:
                continue
            trc = found[speed]
            mot = trc.with_name(trc.stem + "_grf.mot")
            try:
                markers, force = read_trc(trc), read_mot_grf(mot)
            except DataFormatError as exc:
                print(f"note: {sub} {speed:g} m/s left out: {exc}", file=sys.stderr)
                continue
            if force.left_n is not None and force.right_n is not None:
                contacts = _per_foot_contacts(force.t_s, force.left_n, force.right_n, masses[sub])
            else:
                contacts = [
                    (
                        c,
                        None,
                        force.t_s[c.start_index : c.stop_index],
                        force.total_n[c.start_index : c.stop_index] / masses[sub],
                    )
                    for c in reference_contacts(force.t_s, force.total_n, threshold_n=CONTACT_THRESHOLD_N)
                ]
            for site in ("sacrum", "c7"):
                try:
                    imu = virtual_imu(markers, site, cutoff_hz=cutoff_hz)
                except DataFormatError as exc:
                    print(f"note: {sub} {speed:g} m/s {site} left out: {exc}", file=sys.stderr)
                    continue
                out.append(
                    Recording(
                        sub,
                        speed,
                        site,
                        imu.t_s,
                        imu.accel_mps2,
                        imu.gyro_radps,
                        masses[sub],
                        _within(contacts, imu.t_s),
                        f"{sub} {speed:g} m/s {site}",
                    )
                )
    return out


def _within(contacts: list[Any], t_s: np.ndarray) -> list[Any]:
    """The contacts that the IMU stream holds whole, with flight on both sides (see ``IMU_SPAN_MARGIN_S``)."""
    lo, hi = float(t_s[0]) + IMU_SPAN_MARGIN_S, float(t_s[-1]) - IMU_SPAN_MARGIN_S
    return [c for c in contacts if c[0].touchdown_s >= lo and c[0].toeoff_s <= hi]


def _per_foot_contacts(
    t_s: np.ndarray, left_n: np.ndarray | None, right_n: np.ndarray | None, mass_kg: float
) -> list[tuple[ReferenceContact, str | None, np.ndarray, np.ndarray]]:
    """Contacts of each belt, a foot that straddles both belts counted once.

    Running has no double support: when a contact of one belt overlaps the other belt's by more
    than half the shorter one, one foot landed on the split of the treadmill (subject03 at 2 m/s,
    twice). It is one contact: the union of the two, the force of both belts, and no foot (the split
    of its force between the belts does not tell which foot it was).
    """
    assert left_n is not None and right_n is not None
    feet = []
    for foot, f in (("L", left_n), ("R", right_n)):
        feet += [(c, foot) for c in reference_contacts(t_s, f, threshold_n=CONTACT_THRESHOLD_N)]
    feet.sort(key=lambda x: x[0].touchdown_s)
    total = left_n + right_n
    out: list[tuple[ReferenceContact, str | None, np.ndarray, np.ndarray]] = []
    for c, foot in feet:
        if out:
            p, p_foot, *_ = out[-1]
            overlap_s = min(p.toeoff_s, c.toeoff_s) - c.touchdown_s
            if p_foot != foot and overlap_s > 0.5 * min(p.contact_time_s, c.contact_time_s):
                u = ReferenceContact(
                    p.touchdown_s, max(p.toeoff_s, c.toeoff_s), p.start_index, max(p.stop_index, c.stop_index)
                )
                sl = slice(u.start_index, u.stop_index)
                out[-1] = (u, None, t_s[sl], total[sl] / mass_kg)
                continue
        f = left_n if foot == "L" else right_n
        sl = slice(c.start_index, c.stop_index)
        out.append((c, foot, t_s[sl], f[sl] / mass_kg))
    return out


def alcantara_recordings(folder: Path) -> list[Recording]:
    """The Alcantara trials (sacral accelerometer, vertical and AP; one force plate)."""
    out = []
    for tr in load_trials(folder):
        contacts = []
        for c in reference_contacts(tr.t_s, tr.force_n, threshold_n=CONTACT_THRESHOLD_N):
            sl = slice(c.start_index, c.stop_index)
            contacts.append((c, None, tr.t_s[sl], tr.force_n[sl] / tr.body_mass_kg))
        acc = np.c_[tr.ap_mps2, np.zeros_like(tr.ap_mps2), tr.vertical_mps2]
        out.append(
            Recording(
                "alcantara",
                tr.speed_mps,
                "sacrum",
                tr.t_s,
                acc,
                None,
                tr.body_mass_kg,
                _within(contacts, tr.t_s),
                f"alcantara trial {tr.index} {tr.speed_mps:.2f} m/s {tr.slope_deg:+.0f} deg",
            )
        )
    return out


def detect(rec: Recording, settings: DetectorSettings) -> list[DetectedStance]:
    """Stream the recording through the detector (its site declared for the foot labels)."""
    det = StanceDetector(dataclasses.replace(settings, sensor_site=SITE_OF[rec.site]))
    return det.push_many(rec.t_s, rec.accel_mps2, gyro=rec.gyro_radps) + det.flush()


def _timed(rec: Recording) -> list[ReferenceContact]:
    """Reference contacts that can time events (a merged double contact of one plate cannot)."""
    return [c for c, *_ in rec.contacts if c.contact_time_s <= MAX_REFERENCE_CONTACT_S]


def runner_lags(recs: Sequence[Recording], base: DetectorSettings) -> dict[str, dict[str, float]]:
    """Each runner's median (force minus raw event) lags.

    ``td``: the touch-down lag over all the runner's recordings; ``td_sacrum`` / ``td_c7``: the
    touch-down lag at each site (absent without that site). ``to`` and ``to_gain``: the
    unloading edge's lag at the reference step time and its slope against the step time (s/s), a
    line through the runner's trials (each trial's median lag at its median step time);
    ``to_centre`` and ``to_centre_gain``: the same line through the trials timed at the pelvis'
    centre only; ``to_level`` and ``to_level_gain``: the same line for the pelvis' centre's
    free-fall level cue (its stances alone).
    """
    raw = dataclasses.replace(
        base,
        td_offset_s=0.0,
        upper_back_td_shift_s=0.0,
        to_offset_s=0.0,
        edge_toeoff_lag_s=0.0,
        edge_toeoff_lag_step_gain=0.0,
        toeoff_cue="edge",
        pelvis_centre_td_shift_s=0.0,
        pelvis_centre_edge_lag_shift_s=0.0,
        pelvis_centre_edge_gain_shift=0.0,
        level_toeoff_lag_s=0.0,
        level_toeoff_lag_step_gain=0.0,
    )
    at_sensor = dataclasses.replace(raw, pelvis_lever_arm_m=0.0)
    by_level = dataclasses.replace(raw, toeoff_cue="free_fall_level")
    lags: dict[str, dict[str, list[float]]] = collections.defaultdict(lambda: collections.defaultdict(list))
    trial_to: dict[str, list[tuple[float, float]]] = collections.defaultdict(
        list
    )  # (median step, median lag) per trial
    trial_to_centre: dict[str, list[tuple[float, float]]] = collections.defaultdict(
        list
    )  # the trials timed at the pelvis' centre
    trial_to_level: dict[str, list[tuple[float, float]]] = collections.defaultdict(list)  # their free-fall level cue
    for rec in recs:
        refs = _timed(rec)
        centre = rec.site == "sacrum" and rec.gyro_radps is not None and base.pelvis_lever_arm_m > 0
        # the pelvis offset is the sensor's own lag; the centre's differs by pelvis_centre_td_shift_s
        site_key = "td_c7" if rec.site == "c7" else "td_centre" if centre else "td_sacrum"
        found = detect(rec, raw)
        to_lags = []
        for i, j in match_contacts([d.stance.touchdown_s for d in found], refs, LAG_PAIRING_S).pairs:
            td_lag = refs[j].touchdown_s - found[i].stance.touchdown_s
            lags[rec.runner]["td"].append(td_lag)
            to_lags.append(refs[j].toeoff_s - found[i].stance.toeoff_s)
            lags[rec.runner][site_key].append(td_lag)
        steps = [d.stance.step_time_s for d in found if d.stance.step_time_s is not None]
        if to_lags and steps:
            trial_to[rec.runner].append((float(np.median(steps)), float(np.median(to_lags))))
            if centre:
                trial_to_centre[rec.runner].append((float(np.median(steps)), float(np.median(to_lags))))
        if centre and base.level_toeoff_g > 0:
            level_found = detect(rec, by_level)
            level_lags = [
                refs[j].toeoff_s - level_found[i].stance.toeoff_s
                for i, j in match_contacts([d.stance.touchdown_s for d in level_found], refs, LAG_PAIRING_S).pairs
                if level_found[i].toeoff_cue == "free_fall_level"
            ]
            level_steps = [d.stance.step_time_s for d in level_found if d.stance.step_time_s is not None]
            if len(level_lags) >= 3 and level_steps:
                trial_to_level[rec.runner].append((float(np.median(level_steps)), float(np.median(level_lags))))
        if centre:
            at_sensor_found = detect(rec, at_sensor)
            for i, j in match_contacts([d.stance.touchdown_s for d in at_sensor_found], refs, LAG_PAIRING_S).pairs:
                lags[rec.runner]["td_sacrum"].append(refs[j].touchdown_s - at_sensor_found[i].stance.touchdown_s)
    out = {r: {k: float(np.median(v)) for k, v in d.items()} for r, d in lags.items()}
    for r, pts in trial_to.items():
        out[r]["to"], out[r]["to_gain"] = _lag_line(pts)
    for r, pts in trial_to_centre.items():
        out[r]["to_centre"], out[r]["to_centre_gain"] = _lag_line(pts)
    for r, pts in trial_to_level.items():
        out[r]["to_level"], out[r]["to_level_gain"] = _lag_line(pts)
    for v in out.values():
        if "td_centre" in v:
            v["centre_shift"] = v.pop("td_centre") - v["td_sacrum"]
    return out


def _lag_line(pts: list[tuple[float, float]]) -> tuple[float, float]:
    """A runner's unloading-edge lag at the reference step and its slope against the step time, from.

    (step, lag) per trial.
    """
    step, lag = np.array(pts).T
    if len(pts) >= 3 and np.ptp(step) > 0.02:
        # Theil-Sen: a trial whose edge cue failed (the clipped Alcantara signal has two) does not tilt it
        gain = float(scipy.stats.theilslopes(lag, step).slope)
        return float(np.median(lag - gain * (step - EDGE_LAG_REF_STEP_S))), gain
    return float(np.median(lag)), math.nan  # no spread of rhythms to tell a slope


def held_out_settings(lags: dict[str, dict[str, float]], runner: str, base: DetectorSettings) -> DetectorSettings:
    """The detector with the population offsets of every runner but ``runner``.

    The pelvis offset is the median of the other runners' sacral lags, the upper-back shift the
    median of their C7 lags minus that, the unloading-edge lag and its gain per second of step
    time the medians of theirs.
    """
    others = [v for r, v in lags.items() if r != runner]
    sacrum = float(np.median([v["td_sacrum"] for v in others if "td_sacrum" in v]))
    c7s = [v["td_c7"] for v in others if "td_c7" in v]
    c7 = float(np.median(c7s)) if c7s else sacrum + base.upper_back_td_shift_s  # none timed at C7: the base's shift
    shifts = [v["centre_shift"] for v in others if "centre_shift" in v]
    to_lag, to_gain = float(np.median([v["to"] for v in others])), float(np.nanmedian([v["to_gain"] for v in others]))
    centre = [v for v in others if "to_centre" in v]
    centre_gains = [v["to_centre_gain"] for v in centre if math.isfinite(v["to_centre_gain"])]
    level = [v for v in others if "to_level" in v]
    level_gains = [v["to_level_gain"] for v in level if math.isfinite(v["to_level_gain"])]
    return dataclasses.replace(
        base,
        td_offset_s=sacrum,
        upper_back_td_shift_s=c7 - sacrum,
        edge_toeoff_lag_s=to_lag,
        pelvis_centre_td_shift_s=float(np.median(shifts)) if shifts else 0.0,
        edge_toeoff_lag_step_gain=to_gain,
        # the pelvis' centre's own edge lag and slope, as shifts from every runner's and site's
        pelvis_centre_edge_lag_shift_s=float(np.median([v["to_centre"] for v in centre])) - to_lag if centre else 0.0,
        # (none when no runner's centre trials span rhythms enough to tell a slope)
        pelvis_centre_edge_gain_shift=float(np.median(centre_gains)) - to_gain if centre_gains else 0.0,
        # the free-fall level cue's lag line (the base's where no other runner was timed at the centre)
        level_toeoff_lag_s=float(np.median([v["to_level"] for v in level])) if level else base.level_toeoff_lag_s,
        level_toeoff_lag_step_gain=float(np.median(level_gains)) if level_gains else base.level_toeoff_lag_step_gain,
    )


@dataclass
class EventRow(EventTally):
    """Event and foot figures of a group of recordings (F1 also per recording)."""

    foot_ok: int = 0
    foot_labelled: int = 0
    foot_total: int = 0
    f1_trials: list[float] = field(default_factory=list)

    def add(self, rec: Recording, found: list[DetectedStance]) -> list[tuple[int, int]]:
        refs = [c for c, *_ in rec.contacts]
        match = match_contacts(
            [d.stance.touchdown_s for d in found], refs, MATCH_TOLERANCE_S, MERGED_REFERENCE_CONTACT_S
        )
        one = EventTally(rec.label)
        for tally in (self, one):
            tally.add_pairs(
                match,
                [(d.stance.touchdown_s, d.stance.toeoff_s) for d in found],
                refs,
                timed=lambda c: c.contact_time_s <= MAX_REFERENCE_CONTACT_S,
            )
        self.f1_trials.append(one.f1)
        for i, j in match.pairs:
            foot = rec.contacts[j][1]
            if foot is not None:
                self.foot_total += 1
                if found[i].foot.foot is not None:
                    self.foot_labelled += 1
                    self.foot_ok += int(found[i].foot.foot == foot)
        return match.pairs


def _stats(x: list[float]) -> tuple[float, float, float]:
    """Bias and 95 % limits of agreement, in ms, of errors in s."""
    a = np.asarray(x) * 1e3
    if a.size < 2:
        return math.nan, math.nan, math.nan
    bias, sd = float(np.mean(a)), float(np.std(a, ddof=1))
    return bias, bias - 1.96 * sd, bias + 1.96 * sd


def _load_stances(rec: Recording, found: list[DetectedStance], pairs: list[tuple[int, int]]) -> list[ReferenceStance]:
    out = []
    for i, j in pairs:
        c, _, t_ref, f_ref = rec.contacts[j]
        if c.contact_time_s <= MAX_REFERENCE_CONTACT_S:
            out.append(ReferenceStance(0, c, found[i].stance, t_ref, f_ref))
    return out


def _fmt(v: float, nd: int = 1) -> str:
    return "n/a" if not np.isfinite(v) else f"{v:.{nd}f}"


def trial_halves(
    rec: Recording, found: list[DetectedStance]
) -> tuple[tuple[list[Any], list[DetectedStance]], tuple[list[Any], list[DetectedStance]]]:
    """The trial's first and second half: its reference contacts and the detections, split in the flight between."""
    half = len(rec.contacts) // 2
    if half == 0:
        return (([], []), (list(rec.contacts), list(found)))
    split_s = 0.5 * (rec.contacts[half - 1][0].toeoff_s + rec.contacts[half][0].touchdown_s)
    early = [d for d in found if d.stance.touchdown_s < split_s]
    late = [d for d in found if d.stance.touchdown_s >= split_s]
    return (list(rec.contacts[:half]), early), (list(rec.contacts[half:]), late)


def _timing_differences(
    contacts: list[Any], found: list[DetectedStance]
) -> tuple[list[float], list[float], list[float]]:
    """Force minus trunk at touch-down and toe-off.

    And the stances' rhythms, paired as ``calibrate_athlete`` pairs them (within 150 ms).
    """
    refs = [c for c, *_ in contacts]
    match = match_contacts([d.stance.touchdown_s for d in found], refs, TIMING_WINDOW_S, MERGED_REFERENCE_CONTACT_S)
    d_td, d_to = paired_differences([(d.stance.touchdown_s, d.stance.toeoff_s) for d in found], refs, match.pairs)
    return d_td, d_to, paired_rhythms([d.stance for d in found], refs, match.pairs)


def timing_calibrated_events(
    recs: Sequence[Recording], held_out: dict[str, DetectorSettings], found: dict[str, list[DetectedStance]]
) -> dict[str, dict[str, EventRow]]:
    """Events on the second half of every trial, before and after the athlete's timing calibration.

    The first half of each of a runner's trials at one site (all its speeds, as one lab session
    would cover them) gives the athlete's offsets (:func:`running_load.calibration.timing_from_differences`,
    what ``calibrate_athlete`` applies); the second halves are scored with the held-out population
    offsets (``before``) and with the athlete's (``after``), grouped like the section's table.
    """
    timings = athlete_timings(recs, held_out, found)
    out: dict[str, dict[str, EventRow]] = {"before": {}, "after": {}}
    for rec in recs:
        if rec.label not in timings:
            continue  # too few paired stances in the first halves: no calibration, no row
        label = " ".join(_group_key(rec))
        for which, stances in (("before", found[rec.label]), ("after", detect(rec, timings[rec.label]))):
            _, (contacts, late) = trial_halves(rec, stances)
            out[which].setdefault(label, EventRow(label)).add(dataclasses.replace(rec, contacts=contacts), late)
    return out


def athlete_timings(
    recs: Sequence[Recording], held_out: dict[str, DetectorSettings], found: dict[str, list[DetectedStance]]
) -> dict[str, DetectorSettings]:
    """Each recording's detector with its athlete's timing, calibrated on the first halves of the runner's trials.

    The timing is per runner and site.

    What ``calibrate_athlete`` does with a lab session (:func:`running_load.calibration.timing_from_differences`
    on the pairs within 150 ms, with the stances' rhythms); a runner and site with too few pairs has no entry.
    """
    pairs: dict[tuple[str, str], tuple[list[float], list[float], list[float]]] = collections.defaultdict(
        lambda: ([], [], [])
    )
    for rec in recs:
        (contacts, early), _ = trial_halves(rec, found[rec.label])
        for kept, new in zip(pairs[rec.runner, rec.site], _timing_differences(contacts, early)):
            kept.extend(new)
    out = {}
    for rec in recs:
        try:
            out[rec.label] = timing_from_differences(held_out[rec.label], *pairs[rec.runner, rec.site]).settings(
                held_out[rec.label]
            )
        except CalibrationError:
            continue
    return out


def _group_key(rec: Recording) -> tuple[str, str]:
    return (
        rec.site if rec.runner != "alcantara" else "alcantara sacrum",
        f"{rec.speed_mps:.0f}" if rec.runner != "alcantara" else "all",
    )


#: the force level (body weights) down to which a trunk cue reads the unloading: the pelvis' centre's
#: free-fall level cue (``level_toeoff_g``); the force's toe-off (20 N) comes after a tail below it
TAIL_FROM_BW = 0.3


def force_tail_s(t_s: np.ndarray, f_per_kg: np.ndarray, toeoff_s: float, from_bw: float = TAIL_FROM_BW) -> float:
    """Time from the contact force's last fall through ``from_bw`` body weights to ``toeoff_s`` (s).

    NaN if it never exceeds it.
    """
    level = from_bw * STANDARD_GRAVITY_MPS2
    above = np.flatnonzero(f_per_kg > level)
    if not len(above) or above[-1] + 1 >= len(f_per_kg):
        return math.nan
    k = int(above[-1])
    return toeoff_s - level_crossing(
        float(t_s[k]), float(t_s[k + 1]), float(f_per_kg[k]), float(f_per_kg[k + 1]), level
    )


def force_tails(recs: Sequence[Recording]) -> dict[tuple[str, str], dict[str, Any]]:
    """The force's tail below ``TAIL_FROM_BW`` per group of trials (each trial once: its sacrum recording).

    Per group: ``mean_s``, ``runner_means_s`` (each runner's mean), ``between_sd_s`` (their SD),
    ``within_sd_s`` (the median over trials of the SD within a trial).
    """
    by_group: dict[tuple[str, str], dict[tuple[str, str], list[float]]] = collections.defaultdict(
        lambda: collections.defaultdict(list)
    )
    for rec in recs:
        if rec.site != "sacrum":
            continue
        for c, _, t, f in rec.contacts:
            if c.contact_time_s <= MAX_REFERENCE_CONTACT_S:
                tail = force_tail_s(t, f, c.toeoff_s)
                if math.isfinite(tail):
                    by_group[_group_key(rec)][rec.runner, rec.label].append(tail)
    out: dict[tuple[str, str], dict[str, Any]] = {}
    for key, trials in sorted(by_group.items()):
        by_runner: dict[str, list[float]] = collections.defaultdict(list)
        for (runner, _), tails in trials.items():
            by_runner[runner] += tails
        means = {runner: float(np.mean(v)) for runner, v in sorted(by_runner.items())}
        out[key] = {
            "mean_s": float(np.mean([x for v in trials.values() for x in v])),
            "runner_means_s": means,
            "between_sd_s": float(np.std(list(means.values()), ddof=1)) if len(means) > 1 else math.nan,
            "within_sd_s": float(np.median([np.std(v, ddof=1) for v in trials.values() if len(v) > 2])),
        }
    return out


def contact_time_spread(trials: Sequence[dict[str, Any]]) -> dict[tuple[str, str], dict[str, Any]]:
    """Each group's contact-time error (detected minus the force's) split into each runner's own offset and the rest.

    ``trials`` are :func:`run`'s per-trial rows (``group``, ``runner``, ``ct_err_s``, ``ct_ref_s``).
    Per group: ``mape_pct``; ``bias_s``; ``runner_means_s`` (each runner's mean error);
    ``between_sd_s`` (their SD; NaN with one runner); ``within_sd_s`` (the median over trials of the
    SD within one); ``offset_removed_mape_pct``, the MAPE once each runner's own mean error is taken
    off its stances: in-sample, what one constant per athlete (its own mean error) would leave; the
    athlete's timing calibration, held out, is measured in its own table.
    """
    by_group: dict[tuple[str, str], list[dict[str, Any]]] = collections.defaultdict(list)
    for t in trials:
        if len(t["ct_err_s"]) > 2:
            by_group[tuple(t["group"])].append(t)
    out: dict[tuple[str, str], dict[str, Any]] = {}
    for key, rows in sorted(by_group.items()):
        err = {
            r: np.concatenate([t["ct_err_s"] for t in rows if t["runner"] == r])
            for r in sorted({t["runner"] for t in rows})
        }
        ref = {r: np.concatenate([t["ct_ref_s"] for t in rows if t["runner"] == r]) for r in err}
        means = {r: float(np.mean(e)) for r, e in err.items()}
        all_err, all_ref = np.concatenate(list(err.values())), np.concatenate(list(ref.values()))
        removed = np.concatenate([err[r] - means[r] for r in err])
        out[key] = {
            "mape_pct": float(np.mean(np.abs(all_err) / all_ref) * 100),
            "bias_s": float(np.mean(all_err)),
            "runner_means_s": means,
            "between_sd_s": float(np.std(list(means.values()), ddof=1)) if len(means) > 1 else math.nan,
            "within_sd_s": float(np.median([np.std(t["ct_err_s"], ddof=1) for t in rows])),
            "offset_removed_mape_pct": float(np.mean(np.abs(removed) / all_ref) * 100),
        }
    return out


def force_as_signal(rec: Recording) -> Recording:
    """The recording with its force as the signal: GRF / m as the vertical specific force, no rotation.

    What a perfect centre-of-mass accelerometer would read (in flight zero, in stance the force per
    kg); through the same detector it shows what the cues and one population lag can do with a
    signal that carries the force exactly, and so what of the error the trunk signal adds.
    """
    f = np.zeros_like(rec.t_s)
    for _, _, t, fk in rec.contacts:
        inside = (rec.t_s >= t[0]) & (rec.t_s <= t[-1])
        f[inside] += np.interp(rec.t_s[inside], t, fk)
    acc = np.zeros((len(rec.t_s), 3))
    acc[:, 2] = f
    # a gyro reading no rotation: the events are timed as at the pelvis' centre, which is then the sensor
    return dataclasses.replace(
        rec, accel_mps2=acc, gyro_radps=np.zeros((len(rec.t_s), 3)), label=rec.label + " (force)"
    )


def force_signal_events(recs: Sequence[Recording], base: DetectorSettings) -> dict[tuple[str, str], EventRow]:
    """Event figures per group of the detector on ``force_as_signal`` of each trial, lags held out by runner."""
    forced = [force_as_signal(rec) for rec in recs if rec.site == "sacrum"]
    lags = runner_lags(forced, base)
    groups: dict[tuple[str, str], EventRow] = {}
    for rec in forced:
        key = _group_key(rec)
        groups.setdefault(key, EventRow(" ".join(key))).add(rec, detect(rec, held_out_settings(lags, rec.runner, base)))
    return groups


def run(
    recs: Sequence[Recording], base: DetectorSettings, calibrate_load: bool = True, log: Any = print
) -> dict[str, Any]:
    """Every figure of the section, leave one runner out."""
    lags = runner_lags(recs, base)
    log(
        "per-runner lags (touch-down, unloading edge; ms; the edge's gain, ms per 100 ms of step): "
        + ", ".join(f"{r} {v['td'] * 1e3:+.1f}/{v['to'] * 1e3:+.1f}/{v['to_gain'] * 1e2:+.1f}" for r, v in lags.items())
    )
    msd, baseline = make_model("msd"), make_model("direct_balanced")
    per_trial: list[dict[str, Any]] = []
    groups: dict[tuple[str, str], EventRow] = {}
    old_groups: dict[tuple[str, str], EventRow] = {}
    by_runner_site: dict[tuple[str, str], dict[str, list[ReferenceStance]]] = collections.defaultdict(
        lambda: {"first": [], "rest": [], "all": []}
    )
    old = dataclasses.replace(base, event_method="ap_extrema")
    held_out: dict[str, DetectorSettings] = {}
    found_by: dict[str, list[DetectedStance]] = {}
    for rec in recs:
        settings = held_out_settings(lags, rec.runner, base)
        found = detect(rec, settings)
        held_out[rec.label], found_by[rec.label] = settings, found
        row = EventRow(rec.label)
        pairs = row.add(rec, found)
        key = _group_key(rec)
        groups.setdefault(key, EventRow(" ".join(key))).add(rec, found)
        old_groups.setdefault(key, EventRow(" ".join(key))).add(rec, detect(rec, old))
        stances = _load_stances(rec, found, pairs)
        uncal, base_score = score_model("msd", msd, stances), score_model("baseline", baseline, stances)
        rs = by_runner_site[rec.runner, rec.site]
        rs["all"] += stances
        # calibration protocol: the first half of every trial's stances (all speeds, as a lab session
        # would cover them) calibrates, the second half is scored
        half = len(stances) // 2
        rs["first"] += stances[:half]
        rs["rest"] += stances[half:]
        td, to = _stats(row.td_err), _stats(row.to_err)
        per_trial.append({
            "label": rec.label,
            "runner": rec.runner,
            "site": rec.site,
            "speed": rec.speed_mps,
            "f1": row.f1,
            "n_ref": len(rec.contacts),
            "td": td,
            "to": to,
            "ct_mape": float(np.mean(row.ct_ape)) if row.ct_ape else math.nan,
            "foot_acc": row.foot_ok / row.foot_labelled * 100 if row.foot_labelled else math.nan,
            "foot_cov": row.foot_labelled / row.foot_total * 100 if row.foot_total else math.nan,
            "rmse": uncal.row()["rmse_median"],
            "rmse_base": base_score.row()["rmse_median"],
            "active_mape": uncal.row()["active_mape"],
            "impulse_mape": uncal.row()["impulse_mape"],
            "group": key,
            "ct_err_s": row.ct_err,
            "ct_ref_s": list(row.ct_ref_s),
        })
    runner_load: list[dict[str, Any]] = []
    for (runner, site), rs in sorted(by_runner_site.items()):
        u, b = score_model("msd", msd, rs["all"]).row(), score_model("baseline", baseline, rs["all"]).row()
        cal_row: dict[str, Any] = {"rmse_median": math.nan, "chosen": "n/a", "n": 0}
        if calibrate_load and len(rs["first"]) >= 20 and rs["rest"]:
            try:
                result = calibrate(
                    rs["first"],
                    None,
                    CalibrationSettings(cv_folds=0, refine_margin=None, max_evaluations=20, max_msd_stances=30),
                    {"body_mass_kg": 70.0},
                )
                cal_row = score_model("calibrated", load_model(result.params), rs["rest"]).row() | {
                    "chosen": result.chosen_model
                }
                unc_rest = score_model("msd", msd, rs["rest"]).row()
                cal_row["uncal_rest"] = unc_rest["rmse_median"]
            except RunningLoadError as exc:
                log(f"{runner} {site}: calibration failed: {exc}")
        runner_load.append({
            "runner": runner,
            "site": site,
            "n": u["n"],
            "rmse": u["rmse_median"],
            "rmse_base": b["rmse_median"],
            "active_mape": u["active_mape"],
            "impulse_mape": u["impulse_mape"],
            "cal": cal_row,
        })
        log(
            f"{runner} {site}: uncalibrated {u['rmse_median']:.3f} BW, baseline {b['rmse_median']:.3f}, calibrated"
            f" {cal_row['rmse_median']:.3f}"
        )
    return {
        "lags": lags,
        "trials": per_trial,
        "groups": groups,
        "old_groups": old_groups,
        "runner_load": runner_load,
        "timing_calibrated": timing_calibrated_events(recs, held_out, found_by),
        "force_tails": force_tails(recs),
        "force_events": force_signal_events(recs, base),
        "ct_spread": contact_time_spread(per_trial),
    }


def _event_figures(g: EventRow) -> dict[str, Any]:
    td, to = _stats(g.td_err), _stats(g.to_err)
    return {
        "f1": g.f1,
        "f1_min": min(g.f1_trials) if g.f1_trials else math.nan,
        "trials": len(g.f1_trials),
        "trials_f1_098": sum(f >= 0.98 for f in g.f1_trials),
        "td_bias_ms": td[0],
        "td_loa_low_ms": td[1],
        "td_loa_high_ms": td[2],
        "to_bias_ms": to[0],
        "to_loa_low_ms": to[1],
        "to_loa_high_ms": to[2],
        "ct_mape": float(np.mean(g.ct_ape)) if g.ct_ape else math.nan,
        "feet_correct_pct": g.foot_ok / g.foot_labelled * 100 if g.foot_labelled else math.nan,
        "feet_labelled_pct": g.foot_labelled / g.foot_total * 100 if g.foot_total else math.nan,
    }


def figures(res: dict[str, Any]) -> dict[str, Any]:
    """The section's figures: events by site and speed.

    After the athlete's timing, load by runner and site, every trial.
    """
    out: dict[str, Any] = {"groups": {g.label: _event_figures(g) for _, g in sorted(res["groups"].items())}}
    cal = res.get("timing_calibrated") or {}
    out["timing_calibrated"] = {
        w: {label: _event_figures(t) for label, t in sorted(cal.get(w, {}).items())} for w in ("before", "after")
    }
    out["runner_load"] = {
        f"{r['runner']} {r['site']}": {
            "n": r["n"],
            "rmse_median": r["rmse"],
            "rmse_baseline": r["rmse_base"],
            "active_mape": r["active_mape"],
            "impulse_mape": r["impulse_mape"],
            "rmse_calibrated": r["cal"]["rmse_median"],
            "rmse_uncalibrated_rest": r["cal"].get("uncal_rest"),
        }
        for r in res["runner_load"]
    }
    out["trials"] = {
        t["label"]: {
            "f1": t["f1"],
            "td_bias_ms": t["td"][0],
            "to_bias_ms": t["to"][0],
            "ct_mape": t["ct_mape"],
            "rmse_median": t["rmse"],
        }
        for t in res["trials"]
    }
    f1 = [t["f1"] for t in res["trials"]]
    out["trials_f1_098"] = {"of": len(f1), "n": sum(v >= 0.98 for v in f1), "n_090": sum(v >= 0.90 for v in f1)}
    return out


def render(res: dict[str, Any]) -> str:
    lines = [
        "## Generalisation: every runner, speed and site (leave one runner out)",
        "",
        (
            "Generated by `python -m lab.validation.generalisation` (`make validate`). Six Hamner & Delp (2013) runners"
            " at 2-5 m/s with a virtual IMU from the pelvis markers (`sacrum`) and from the upper trunk (`c7`),"
            " per-foot force; and the Alcantara runner's 21 trials (real sacral accelerometer, one plate). Every"
            " runner's figures use the detector offsets fitted on the other six runners (the defaults are the median"
            " over all seven: touch-down -12 ms at the sacrum, 3 ms more at the pelvis' centre and 6 ms more at C7,"
            " unloading-edge lag +31 ms at a 0.35 s step, growing 0.30 ms per ms of the stream's step time; at the"
            " pelvis' centre, over its six runners, 27 ms growing 0.54 ms per ms). At the sacrum the events are timed"
            " at the pelvis' centre (`pelvis_lever_arm_m`, 8 cm forward of the sensor, from the gyro); the Alcantara"
            " sensor has no gyro and is timed at the sensor. Events match a reference contact within 20 ms (F1); bias"
            " and 95 % limits of agreement (bias +- 1.96 SD) of matched events, in ms; contact-time MAPE. Reference"
            " contacts: those the IMU stream holds whole (50 ms from either end); a foot on both belts (overlapping"
            " left and right contacts) is one contact without a foot; a single-plate contact longer than 0.45 s is two"
            " steps without flight (a detection inside it counts as the second, no event timed). Foot labels with the"
            " site declared (`sensor_site`), accuracy over the labelled stances and the share labelled (the first two"
            " stances of a stream have no label: three are needed). Load: median stance RMSE of the default `msd` model"
            " (uncalibrated) and of the impulse-scaled baseline (`direct_balanced`) on the same detected stances,"
            " in BW."
        ),
        "",
        "Held-out runner's lags (force minus the raw event, ms: touch-down at the sacral sensor / the pelvis' centre "
        "minus the sensor / at C7 / the unloading edge at a 0.35 s step, and its gain in ms per 100 ms of step time): "
        + ", ".join(
            f"{r} {_fmt(v.get('td_sacrum', math.nan) * 1e3)} / {_fmt(v.get('centre_shift', math.nan) * 1e3)} / "
            f"{_fmt(v.get('td_c7', math.nan) * 1e3)} / {v['to'] * 1e3:+.1f}, {_fmt(v.get('to_gain', math.nan) * 1e2)}"
            for r, v in res["lags"].items()
        )
        + ".",
        "",
        "### By site and speed (pooled over runners)",
        "",
        (
            "| group | F1 (min per trial) | touch-down bias [95 % LoA] | toe-off bias [95 % LoA] | contact-time MAPE |"
            " feet correct / labelled | F1 of `ap_extrema` |"
        ),
        "|---|---|---|---|---|---|---|",
    ]
    for key in sorted(res["groups"]):
        g, o = res["groups"][key], res["old_groups"][key]
        td, to = _stats(g.td_err), _stats(g.to_err)
        foot = (
            f"{g.foot_ok / g.foot_labelled * 100:.1f} % / {g.foot_labelled / g.foot_total * 100:.0f} %"
            if g.foot_total and g.foot_labelled
            else "n/a (no gyro)"
        )
        lines.append(
            f"| {g.label} | {g.f1:.3f} ({min(g.f1_trials):.2f}) | {_fmt(td[0])} [{_fmt(td[1])}, {_fmt(td[2])}] |"
            f" {_fmt(to[0])} [{_fmt(to[1])}, {_fmt(to[2])}] | {_fmt(float(np.mean(g.ct_ape)))} % | {foot} | {o.f1:.3f}"
            f" ({min(o.f1_trials):.2f}) |"
        )
    lines += _render_toeoff_limit(res)
    lines += _render_contact_time_limit(res)
    cal = res.get("timing_calibrated")
    if cal is not None and cal["after"]:
        lines += [
            "",
            "### Events after the athlete's timing calibration",
            "",
            (
                "The first half of each of a runner's trials at one site (all speeds, as one lab session with a force"
                " plate would cover them) pairs the detector's events with the force's contacts within 150 ms and sets"
                " the athlete's timing as `calibrate_athlete` does (the median force-minus-trunk touch-down difference"
                " added to the population offset; the toe-off difference as a line in the stream's rhythm, Theil-Sen,"
                " when the stances' rhythms span at least 50 ms, its value at a 0.35 s step added to `to_offset_s` and"
                " its slope to `to_offset_step_gain`: a runner's toe-off lag changes with the rhythm by its own amount,"
                " subject10's falls where the population's rises); the second halves are scored, with the held-out"
                " population offsets (before) and with the athlete's (after). Bias [95 % LoA] in ms."
            ),
            "",
            (
                "| group | timed stances | touch-down before | after | toe-off before | after | contact-time MAPE"
                " before | after |"
            ),
            "|---|---|---|---|---|---|---|---|",
        ]
        for label in sorted(cal["after"]):
            b, a = cal["before"][label], cal["after"][label]
            cells = []
            for err in ("td_err", "to_err"):
                for tally in (b, a):
                    m, lo, hi = _stats(getattr(tally, err))
                    cells.append(f"{_fmt(m)} [{_fmt(lo)}, {_fmt(hi)}]")
            lines.append(
                f"| {label} | {len(a.ct_ape)} | "
                + " | ".join(cells)
                + f" | {_fmt(float(np.mean(b.ct_ape)))} % | {_fmt(float(np.mean(a.ct_ape)))} % |"
            )
    lines += [
        "",
        "### Load by runner and site",
        "",
        (
            "| runner | site | stances | msd median RMSE | baseline | active-peak MAPE | impulse MAPE "
            "| calibrated (first half of each trial -> second half) | uncalibrated on the same second halves |"
        ),
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in res["runner_load"]:
        cal = r["cal"]
        cal_txt = f"{_fmt(cal['rmse_median'], 3)} BW ({cal['chosen']})" if np.isfinite(cal["rmse_median"]) else "n/a"
        lines.append(
            f"| {r['runner']} | {r['site']} | {r['n']} | {_fmt(r['rmse'], 3)} BW | {_fmt(r['rmse_base'], 3)} BW |"
            f" {_fmt(r['active_mape'])} % | {_fmt(r['impulse_mape'])} % | {cal_txt} |"
            f" {_fmt(cal.get('uncal_rest', math.nan), 3)} BW |"
        )
    lines += [
        "",
        "### Every trial",
        "",
        (
            "| trial | F1 | contacts | touch-down bias [LoA] | toe-off bias [LoA] | CT MAPE | feet correct / labelled |"
            " msd RMSE | baseline |"
        ),
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for t in res["trials"]:
        foot = f"{_fmt(t['foot_acc'], 0)} % / {_fmt(t['foot_cov'], 0)} %" if np.isfinite(t["foot_cov"]) else "n/a"
        lines.append(
            f"| {t['label']} | {t['f1']:.2f} | {t['n_ref']} | {_fmt(t['td'][0])} [{_fmt(t['td'][1])},"
            f" {_fmt(t['td'][2])}] | {_fmt(t['to'][0])} [{_fmt(t['to'][1])}, {_fmt(t['to'][2])}] | {_fmt(t['ct_mape'])}"
            f" % | {foot} | {_fmt(t['rmse'], 3)} | {_fmt(t['rmse_base'], 3)} |"
        )
    return "\n".join(lines) + "\n"


def _render_toeoff_limit(res: dict[str, Any]) -> list[str]:
    """The subsection on what limits the toe-off.

    The force's tail below the trunk's cue, and the detector on the force itself.
    """
    tails, forced = res.get("force_tails"), res.get("force_events")
    if not tails or not forced:
        return []
    out = [
        "",
        "### What limits the toe-off: the force's tail below the cue",
        "",
        (
            f"A trunk cue reads the unloading down to about {TAIL_FROM_BW:g} BW (the pelvis' centre's free-fall level,"
            " `level_toeoff_g`; below it the pelvis signal carries its own flight-phase motion: measured offline with"
            " the toe-off search widened to 120 ms and each level's own lag line held out by runner, the pelvis'"
            " limits at 4 m/s were -9 / +18 ms at 0.3 g, -17 / +27 at 0.2 g and -31 / +46 at 0.05 g, and wider at"
            f" every speed); the force's toe-off, at {CONTACT_THRESHOLD_N:.0f} N, comes after a tail whose length a"
            f" population lag can only take as typical. The tail: from the force's last fall through {TAIL_FROM_BW:g}"
            " BW to its toe-off, each runner's mean and their SD, and its SD within a trial. Then the same detector,"
            " lags held out by runner, on the force itself (GRF / m as the vertical specific force: a perfect"
            " centre-of-mass signal), and on the trunk signal (the table above). Bias [95 % LoA] in ms."
        ),
        "",
        (
            "| group | force's tail, mean (runner means) | between runners SD | within a trial SD | toe-off on the"
            " force itself | contact-time MAPE | toe-off on the trunk signal | contact-time MAPE |"
        ),
        "|---|---|---|---|---|---|---|---|",
    ]
    for key in sorted(tails):
        tl = tails[key]
        cells = []
        for row in (forced.get(key), res["groups"].get(key)):  # the same group keys
            if row is None or not row.to_err:
                cells += ["n/a", "n/a"]
                continue
            m, lo, hi = _stats(row.to_err)
            cells += [f"{_fmt(m)} [{_fmt(lo)}, {_fmt(hi)}]", f"{_fmt(float(np.mean(row.ct_ape)))} %"]
        means = " ".join(f"{v * 1e3:.0f}" for v in tl["runner_means_s"].values())
        between = f"{tl['between_sd_s'] * 1e3:.1f} ms" if math.isfinite(tl["between_sd_s"]) else "n/a (one runner)"
        out.append(
            f"| {' '.join(key)} | {tl['mean_s'] * 1e3:.1f} ms ({means}) | {between} | "
            f"{_fmt(tl['within_sd_s'] * 1e3)} ms | "
            + " | ".join(cells)
            + " |"
        )
    hamner = {k: v for k, v in tails.items() if k[0] == "sacrum" and math.isfinite(v["between_sd_s"])}
    if hamner:
        worst = max(hamner, key=lambda k: hamner[k]["between_sd_s"])
        sd = hamner[worst]["between_sd_s"] * 1e3
        out += [
            "",
            (
                f"At {worst[1]} m/s the runners' mean tails differ by {sd:.1f} ms SD: with one population lag that"
                f" alone spreads the toe-off's 95 % limits over +-{1.96 * sd:.0f} ms, before any error of the signal."
                " The force itself, through the same cues, shows how much of the trunk's error is the cue and the lag"
                " and how much the trunk's own motion (the difference between the two toe-off columns); per-athlete"
                " timing (`calibrate_athlete`) is what can take a runner's tail."
            ),
        ]
    return out


def _render_contact_time_limit(res: dict[str, Any]) -> list[str]:
    """The subsection on what limits the contact time: how much of its error is each runner's own offset."""
    spread = res.get("ct_spread")
    if not spread:
        return []
    after = res.get("timing_calibrated", {}).get("after", {})
    out = [
        "",
        "### What limits the contact time: each runner's own offset",
        "",
        (
            "The contact-time error of every timed stance (the detector's contact time minus the force's, population"
            " lags held out by runner) split into each runner's mean error and the rest: the SD of the runners' means,"
            " the SD within a trial (median over the group's trials), and the MAPE once each runner's own mean is taken"
            " off its stances (in-sample: what one constant per athlete, its own mean error, would leave), beside what"
            " the athlete's timing calibration gives held out (the second halves, the table above). Errors in ms."
        ),
        "",
        (
            "| group | contact-time MAPE | bias | runner means | SD between runners | SD within a trial "
            "| MAPE less each runner's own mean | MAPE after the athlete's timing (second halves) |"
        ),
        "|---|---|---|---|---|---|---|---|",
    ]
    for key, sp in spread.items():
        means = ", ".join(f"{r.removeprefix('subject')} {v * 1e3:+.0f}" for r, v in sp["runner_means_s"].items())
        between = f"{sp['between_sd_s'] * 1e3:.1f}" if math.isfinite(sp["between_sd_s"]) else "n/a (one runner)"
        cal = after.get(" ".join(key))
        cal_txt = f"{_fmt(float(np.mean(cal.ct_ape)))} %" if cal is not None and cal.ct_ape else "n/a"
        out.append(
            f"| {' '.join(key)} | {_fmt(sp['mape_pct'])} % | {_fmt(sp['bias_s'] * 1e3)} | {means} | {between} | "
            f"{_fmt(sp['within_sd_s'] * 1e3)} | {_fmt(sp['offset_removed_mape_pct'])} % | {cal_txt} |"
        )
    over = [k for k, sp in spread.items() if sp["mape_pct"] > 5.0 and math.isfinite(sp["between_sd_s"])]
    if over:
        out += [
            "",
            "Where the contact time misses 5 % with several runners, the runners' own offsets spread more than "
            "the stances within a trial ("
            + "; ".join(
                f"{' '.join(k)} m/s: {spread[k]['between_sd_s'] * 1e3:.0f} ms SD between runners, "
                f"{spread[k]['within_sd_s'] * 1e3:.0f} within a trial"
                for k in over
            )
            + "): a population lag cannot know a runner's offset; one constant per athlete takes it "
            "(`calibrate_athlete`).",
        ]
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hamner", type=Path, required=True)
    parser.add_argument("--alcantara", type=Path, required=True)
    parser.add_argument("--out", type=Path, default=None, help="markdown file whose generalisation section is replaced")
    parser.add_argument("--no-calibration", action="store_true", help="skip the calibrated load figures (faster)")
    args = parser.parse_args(argv)
    recs = hamner_recordings(args.hamner) + alcantara_recordings(args.alcantara)
    res = run(recs, DetectorSettings(), calibrate_load=not args.no_calibration, log=lambda m: print(m, file=sys.stderr))
    text = render(res)
    if args.out:
        replace_section(args.out, "generalisation", text, figures(res))
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
