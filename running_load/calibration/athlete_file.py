"""The athlete file: the calibration as a parameter file of both nodes, with its provenance."""

from __future__ import annotations

import datetime
import json
from typing import Any

from running_load.calibration.models import CalibrationResult
from running_load.io import strict_json
from running_load.calibration.timing import TIMING_WINDOW_S, TimingCalibration
from running_load.pipeline.config import ESTIMATOR_PARAMS
from running_load.segmentation.settings import EDGE_LAG_REF_STEP_S


def _yaml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(repr(float(x)) for x in v) + "]"  # floats only: a DOUBLE_ARRAY
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, int):
        return str(v)
    return json.dumps(str(v))


def calibration_yaml(
    result: CalibrationResult,
    body_mass_kg: float,
    provenance: dict[str, Any],
    timing: TimingCalibration | None = None,
    detector_params: dict[str, Any] | None = None,
) -> str:
    """The athlete file: ``load_estimator`` parameters with the calibration's provenance.

    Only parameters of the catalogue are written (so the nodes and ``reprocess_bag`` accept the
    file), plus ``calibration_body_mass_kg`` and ``calibration_provenance`` (JSON: inputs,
    stance count, date, cross-validated figures); a comment block repeats it for people.
    """
    record = {
        "created_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "n_stances": result.n_stances,
        "groups": result.groups,
        "chosen_model": result.chosen_model,
        "kept_uncalibrated": result.kept_uncalibrated,
        "fit_settings_refined": result.refined,
        "cross_validated": result.cv,
        "calibration_fit": result.train,
    } | provenance
    params = dict(result.params)
    params["body_mass_kg"] = float(body_mass_kg)
    params["calibration_body_mass_kg"] = float(body_mass_kg)
    params["calibration_provenance"] = strict_json.dumps(record, sort_keys=True)
    known = [s.name for s in ESTIMATOR_PARAMS]
    lines = [
        "# Athlete calibration written by calibrate_athlete. Load with:",
        "#   ros2 run running_load load_estimator --ros-args --params-file THIS_FILE",
        "#   reprocess_bag BAG -o OUT --params-file THIS_FILE",
        "#",
    ]
    for k in ("created_utc", "n_stances", "chosen_model"):
        lines.append(f"# {k}: {record[k]}")
    for k, v in provenance.items():
        lines.append(f"# {k}: {v}")
    refined = ", ".join(f"{k} {v:g}" for k, v in result.refined.items()) or "none"
    lines.append(f"# msd fit settings changed by the calibration: {refined}")
    for m, row in result.cv.items():
        lines.append(
            f"# cross-validated {m}: median {row['rmse_bw_median']:.3f} BW, mean {row['rmse_bw_mean']:.3f} BW, "
            f"active-peak MAPE {row['active_peak_mape']:.1f} %, impulse MAPE {row['impulse_mape']:.1f} %"
        )
    if timing is not None:
        lines.append(
            f"# event timing: touch-down {timing.td_shift_s * 1e3:+.1f} ms, toe-off {timing.to_shift_s * 1e3:+.1f} ms"
            + (
                f" at a {EDGE_LAG_REF_STEP_S:g} s step and {timing.to_gain_shift * 10:+.1f} ms per 10 ms of step time"
                if timing.to_gain_shift != 0.0
                else ""
            )
            + f" from {timing.n_paired} stances paired within {TIMING_WINDOW_S * 1e3:.0f} ms"
        )
    # the detector as it ran for the calibration: the starting parameters and the athlete's timing
    det = dict(detector_params or {})
    if timing is not None:
        det.update(
            td_offset_s=timing.td_offset_s,
            to_offset_s=timing.to_offset_s,
            to_offset_step_gain=timing.to_offset_step_gain,
        )
    if det:
        lines += ["stance_detector:", "  ros__parameters:"]
        lines += [f"    {k}: {_yaml_value(v)}" for k, v in det.items()]
    lines += ["load_estimator:", "  ros__parameters:"]
    for k in known:
        if k in params:
            lines.append(f"    {k}: {_yaml_value(params[k])}")
    return "\n".join(lines) + "\n"
