"""Calibration stances from a bag: the detector's stances paired with the force plate's contacts."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from running_load.constants import CONTACT_THRESHOLD_N, MATCH_TOLERANCE_S
from running_load.errors import CalibrationError
from running_load.evaluation import ReferenceStance, match_reference
from running_load.evaluation.scoring import ReferenceMatch
from running_load.model import make_model
from running_load.offline.reprocess import ReprocessOptions, ReprocessResult, reprocess
from running_load.segmentation import DetectorSettings


def detected_and_matched(
    bag: Path,
    reference_topic: str,
    body_mass_kg: float,
    detector: DetectorSettings,
    imu_topic: str | None,
    threshold_n: float,
    tolerance_s: float,
) -> tuple[ReprocessResult, ReferenceMatch]:
    """The bag through the detector, paired with the force's contacts; the checks both calibrations need."""
    res = reprocess(
        bag,
        None,
        detector,
        make_model("direct"),
        body_mass_kg,
        ReprocessOptions(imu_topic=imu_topic, reference_topic=reference_topic),
    )
    if res.reference_t_s is None or res.reference_force_n is None or len(res.reference_t_s) == 0:
        raise CalibrationError(f"{bag}: the force topic {reference_topic!r} holds no message")
    ref_t, ref_f = res.reference_t_s, res.reference_force_n
    matched = match_reference(
        [s.stance.touchdown_s for s in res.steps], ref_t, ref_f, body_mass_kg, threshold_n, tolerance_s
    )
    if not matched.contacts:
        raise CalibrationError(
            f"{bag}: the force on {reference_topic!r} has no contact above {threshold_n:g} N "
            f"(largest value {float(np.nanmax(ref_f)):.1f} N): is force.z in newtons?"
        )
    imu_span = (res.steps[0].stance.t_s[0], res.steps[-1].stance.t_s[-1]) if res.steps else None
    if imu_span is None:
        raise CalibrationError(f"{bag}: the detector found no stance in {res.imu_topic} (is the runner running?)")
    if imu_span[1] < ref_t[0] or imu_span[0] > ref_t[-1]:
        raise CalibrationError(
            f"{bag}: no overlap between the IMU stances ({imu_span[0]:.3f}-{imu_span[1]:.3f} s) and the force "
            f"({ref_t[0]:.3f}-{ref_t[-1]:.3f} s, header stamps): are both stamped on the same clock?"
        )
    return res, matched


def stances_from_bag(
    bag: Path,
    reference_topic: str,
    body_mass_kg: float,
    detector: DetectorSettings,
    imu_topic: str | None = None,
    threshold_n: float = CONTACT_THRESHOLD_N,
) -> tuple[list[ReferenceStance], dict[str, Any]]:
    """Calibration stances of one bag: the detector's stances matched (±20 ms) to the force's contacts.

    The trunk side is exactly what the live detector hands the models (its events, its vertical
    signal, its step time), so the calibration learns what it will see in the field; the force side
    is the reference over its own contact (``threshold_n``).

    Returns:
        The stances and a summary (counts, time spans) for the provenance.

    Raises:
        CalibrationError: no force messages, no contact in the force, no time overlap between
            the IMU and the force, or no detected stance matching a contact.
        BagError / InputError: the bag or a topic cannot be read (see :func:`reprocess`).
    """
    res, matched = detected_and_matched(
        bag, reference_topic, body_mass_kg, detector, imu_topic, threshold_n, MATCH_TOLERANCE_S
    )
    contacts = matched.contacts
    out = matched.stances(str(bag), [s.stance for s in res.steps])
    if not out:
        raise CalibrationError(
            f"{bag}: none of {len(res.steps)} detected stances lies within {MATCH_TOLERANCE_S * 1e3:g} ms of one of "
            f"the {len(contacts)} force contacts"
        )
    summary = {
        "bag": str(bag),
        "imu_topic": res.imu_topic,
        "reference_topic": reference_topic,
        "force_contacts": len(contacts),
        "detected_stances": len(res.steps),
        "matched_stances": len(out),
    }
    return out, summary
