"""How stances and step summaries travel in standard ROS 2 messages (no ROS import here).

The package is ament_python and cannot define messages, so it uses standard types; this module
holds the encoding as plain data, so that the rclpy nodes and the rosbags-based offline tools
write exactly the same fields.

``stance`` -- ``trajectory_msgs/JointTrajectory`` (a stamped time series with exact offsets):

* ``header.stamp``: touch-down, sensor time; ``header.frame_id``: the IMU's frame;
* ``joint_names``: ``["f_vertical_mps2"]``;
* ``points[k]``: one per sample of the stance window; ``time_from_start`` is the sample's stamp
  minus touch-down (negative for the samples kept before touch-down), ``positions[0]`` the
  gravity-aligned vertical specific force (m/s^2);
* ``points[0].effort``: the stance metadata, in the order of :data:`STANCE_META`.

``step`` -- ``sensor_msgs/JointState`` (a stamped vector of named float64 values):
``header.stamp`` is touch-down (sensor time); ``name[i]``/``position[i]`` are the features of
:data:`SUMMARY_FIELDS` and then the model's parameters as ``param.<name>``; NaN where a value is
unknown (first step: no step time; no body mass: the newton fields).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from running_load.features.loading import StepFeatures
from running_load.model.base import StepEstimate
from running_load.signal.stance import Stance, StanceFlag
from running_load.features.step_metrics import METRIC_FIELDS, StepMetrics

STANCE_JOINT = "f_vertical_mps2"
#: ``points[0].effort`` of a stance message
STANCE_META: tuple[str, ...] = (
    "toeoff_from_touchdown_s",
    "step_time_s",
    "flags",
    "saturated_fraction",
    "tilt_deg",
    "index",
    "declared_from_touchdown_s",
    "foot_left",
    "foot_confidence",
    "vertical_oscillation_m",
    "impulse_period_s",
    "rhythm_s",
    "sensor_site_code",
    "toeoff_cue_code",
    "cue_spread_s",
)
#: fixed leading fields of a step summary
SUMMARY_FIELDS: tuple[str, ...] = (
    "contact_time_s",
    "flight_time_s",
    "step_time_s",
    "step_frequency_hz",
    "impact_peak_n",
    "impact_peak_per_kg",
    "impact_peak_bw",
    "impact_peak_time_s",
    "has_impact_transient",
    "active_peak_n",
    "active_peak_per_kg",
    "active_peak_bw",
    "active_peak_time_s",
    "impulse_ns",
    "impulse_nskg",
    "impulse_bws",
    "loading_rate_avg_bwps",
    "loading_rate_peak_bwps",
    "loading_rate_over_impact",
    "body_mass_kg",
    "trunk_rmse_mps2",
    "trunk_mse_mps2sq",
    "fit_time_s",
    "flags",
    "toeoff_stamp_s",
    "declared_stamp_s",
    "foot_left",
    "foot_confidence",
    *METRIC_FIELDS,
)


def to_ns(t_s: float) -> int:
    """Sensor time in seconds to integer nanoseconds (rounded)."""
    return int(round(t_s * 1e9))


def split_ns(ns: int) -> tuple[int, int]:
    """Integer nanoseconds to ``(sec, nanosec)`` with ``0 <= nanosec < 1e9`` (sec may be negative)."""
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return int(sec), int(nsec)


def join_ns(sec: int, nanosec: int) -> int:
    """``(sec, nanosec)`` to integer nanoseconds."""
    return int(sec) * 1_000_000_000 + int(nanosec)


@dataclass(frozen=True)
class StanceWire:
    """A stance as message fields.

    Attributes:
        stamp_ns: touch-down (sensor time, ns).
        offsets_ns: sample stamps minus touch-down (ns).
        values: vertical specific force per sample (m/s^2).
        meta: :data:`STANCE_META` values.
    """

    stamp_ns: int
    offsets_ns: list[int]
    values: list[float]
    meta: list[float]


def stance_to_wire(stance: Stance, tilt_deg: float = math.nan, index: int = -1) -> StanceWire:
    """Encode a stance."""
    td_ns = to_ns(stance.touchdown_s)
    t_s = np.asarray(stance.t_s, dtype=float)
    if np.all(np.isfinite(t_s)):
        # to_ns per sample in one pass: np.rint rounds half to even as round() does, and the
        # rounded float64 converts to int64 exactly (a 1.7e18 ns stamp included): the same ints
        # (a per-sample to_ns call is a large share of a step's Python outside the fit)
        offsets = (np.rint(t_s * 1e9).astype(np.int64) - td_ns).tolist()
    else:
        offsets = [to_ns(t) - td_ns for t in t_s]
    meta = [
        stance.toeoff_s - stance.touchdown_s,
        stance.step_time_s if stance.step_time_s is not None else math.nan,
        float(int(stance.flags)),
        float(stance.extra.get("saturated_fraction", 0.0)),
        float(tilt_deg),
        float(index),
        float(stance.extra.get("declared_at_s", math.nan)) - stance.touchdown_s,
        float(stance.extra.get("foot_left", math.nan)),
        float(stance.extra.get("foot_confidence", 0.0)),
        float(stance.extra.get("vertical_oscillation_m", math.nan)),
        stance.impulse_period_s if stance.impulse_period_s is not None else math.nan,
        float(stance.extra.get("rhythm_s", math.nan)),
        float(stance.extra.get("sensor_site_code", 0.0)),
        float(stance.extra.get("toeoff_cue_code", 0.0)),
        float(stance.extra.get("cue_spread_s", math.nan)),
    ]
    return StanceWire(td_ns, offsets, np.asarray(stance.f_vertical_mps2, dtype=float).tolist(), meta)


class StanceDecodeError(ValueError):
    """A stance message does not follow the documented encoding."""


def stance_from_wire(wire: StanceWire) -> Stance:
    """Decode a stance (raises :class:`StanceDecodeError` naming the bad field)."""
    if len(wire.meta) < 3:
        raise StanceDecodeError(f"points[0].effort must hold {len(STANCE_META)} values, got {len(wire.meta)}")
    if len(wire.offsets_ns) != len(wire.values) or not wire.values:
        raise StanceDecodeError(f"stance has {len(wire.offsets_ns)} offsets and {len(wire.values)} values")
    td_s = wire.stamp_ns * 1e-9
    contact = float(wire.meta[0])
    step = float(wire.meta[1])
    if not (math.isfinite(contact) and contact > 0):
        raise StanceDecodeError(f"toeoff_from_touchdown_s must be finite and > 0, got {contact!r}")
    try:
        # int64 sums, then to float64 (exact conversion, correctly rounded as Python's int -> float)
        t = (np.asarray(wire.offsets_ns, dtype=np.int64) + np.int64(wire.stamp_ns)) * 1e-9
    except (OverflowError, TypeError, ValueError):
        t = np.array([(wire.stamp_ns + o) * 1e-9 for o in wire.offsets_ns])
    # a shorter effort has no impulse period: the models then balance over the step time
    period = float(wire.meta[10]) if len(wire.meta) > 10 else math.nan
    return Stance(
        t_s=t,
        f_vertical_mps2=np.asarray(wire.values, dtype=float),
        touchdown_s=td_s,
        toeoff_s=(wire.stamp_ns + to_ns(contact)) * 1e-9,
        step_time_s=step if math.isfinite(step) and step > 0 else None,
        flags=StanceFlag(int(wire.meta[2]) if math.isfinite(wire.meta[2]) else 0),
        extra={
            "saturated_fraction": float(wire.meta[3]) if len(wire.meta) > 3 else 0.0,
            "declared_at_s": td_s + float(wire.meta[6]) if len(wire.meta) > 6 else math.nan,
            # a shorter effort has no foot fields: unknown
            "foot_left": float(wire.meta[7]) if len(wire.meta) > 7 else math.nan,
            "foot_confidence": float(wire.meta[8]) if len(wire.meta) > 8 else 0.0,
            "vertical_oscillation_m": float(wire.meta[9]) if len(wire.meta) > 9 else math.nan,
            # the rhythm that scaled the toe-off lags (calibrate_athlete's slope); absent: unknown
            "rhythm_s": float(wire.meta[11]) if len(wire.meta) > 11 else math.nan,
            # where the sensor is worn and what timed the toe-off (signal.stance codes; absent: not told)
            "sensor_site_code": float(wire.meta[12]) if len(wire.meta) > 12 else 0.0,
            "toeoff_cue_code": float(wire.meta[13]) if len(wire.meta) > 13 else 0.0,
            "cue_spread_s": float(wire.meta[14]) if len(wire.meta) > 14 else math.nan,
        },
        impulse_period_s=period if math.isfinite(period) and period > 0 else None,
    )


def foot_letter(stance: Stance) -> str:
    """``L``, ``R``, or empty when the foot is unknown (the ``foot`` column of ``steps.csv``)."""
    v = stance.extra.get("foot_left", math.nan)
    return "" if not math.isfinite(v) else ("L" if v >= 0.5 else "R")


def summary_fields(
    features: StepFeatures,
    estimate: StepEstimate,
    flags: StanceFlag,
    stance: Stance | None = None,
    metrics: StepMetrics | None = None,
) -> tuple[list[str], list[float]]:
    """Names and values of a step summary (:data:`SUMMARY_FIELDS`, then ``param.*``; metrics NaN when None)."""
    f = features.as_dict() | (metrics.as_dict() if metrics is not None else dict.fromkeys(METRIC_FIELDS, math.nan))
    extra = {
        "trunk_rmse_mps2": estimate.trunk_rmse_mps2,
        "trunk_mse_mps2sq": estimate.trunk_mse_mps2sq,
        "fit_time_s": estimate.fit_time_s,
        "flags": float(int(flags)),
        "toeoff_stamp_s": features.toeoff_s,
        "declared_stamp_s": stance.extra.get("declared_at_s", math.nan) if stance is not None else math.nan,
        "foot_left": stance.extra.get("foot_left", math.nan) if stance is not None else math.nan,
        "foot_confidence": stance.extra.get("foot_confidence", 0.0) if stance is not None else 0.0,
    }
    names = list(SUMMARY_FIELDS)
    values = [float(f[n]) if n in f else float(extra[n]) for n in names]
    for k, v in estimate.params.items():
        names.append(f"param.{k}")
        values.append(float(v))
    return names, values


def grf_samples(estimate: StepEstimate, body_mass_kg: float) -> list[tuple[int, float]]:
    """``(stamp_ns, force_n)`` of each model sample of the stance."""
    return [(to_ns(t), float(f) * body_mass_kg) for t, f in zip(estimate.t_s, estimate.grf_per_kg)]
