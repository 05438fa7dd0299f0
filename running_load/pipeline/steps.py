"""Detector -> model -> features: the one path that the live nodes and the offline tools share."""

from __future__ import annotations

import functools
import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from running_load import compiled
from running_load.messages.encoding import grf_samples, stance_from_wire, stance_to_wire, summary_fields, to_ns
from running_load.errors import FitError, StanceInputError
from running_load.features.loading import StepFeatures, compute_features
from running_load.messages.topics import ACTIVE_PEAK, GRF, IMPACT_PEAK, STEP
from running_load.messages.cdr import encode_joint_state, encode_wrench
from running_load.model.base import LoadModel, StepEstimate
from running_load.segmentation import DetectedStance, StanceDetector
from running_load.signal.stance import Stance, StanceFlag
from running_load.features.step_metrics import RunnerGeometry, StepMetrics, compute_step_metrics


@dataclass(frozen=True)
class StepResult:
    """One step: the stance, the model's estimate (None when it failed) and the features.

    Attributes:
        stance: the detected stance.
        estimate: the force estimate, or None.
        features: loading features of the estimate, or None.
        error: why the estimate failed (empty when it did not).
        flags: quality flags of stance and estimate.
        metrics: the runner-facing figures (:mod:`running_load.features.step_metrics`), None without an estimate.
    """

    stance: Stance
    estimate: StepEstimate | None
    features: StepFeatures | None
    error: str
    flags: StanceFlag
    metrics: StepMetrics | None = None

    @functools.cached_property
    def summary(self) -> tuple[list[str], list[float]] | None:
        """The step summary's names and values, None without an estimate.

        As :func:`running_load.messages.encoding.summary_fields` gives them. Computed once (the
        ``step`` message, steps.csv and the session all read it; a fit process computes it before
        the step is sent back). Read-only by contract.
        """
        if self.estimate is None or self.features is None:
            return None
        return summary_fields(self.features, self.estimate, self.flags, self.stance, self.metrics)


def estimate_step(
    stance: Stance, model: LoadModel, body_mass_kg: float | None, geometry: RunnerGeometry | None = None
) -> StepResult:
    """Fit one stance and compute its features; a bad stance is a reported failure, not an exception."""
    try:
        est = model.estimate(stance)
    except (StanceInputError, FitError) as exc:
        return StepResult(stance, None, None, f"{type(exc).__name__}: {exc}", stance.flags | StanceFlag.FIT_FAILED)
    t_rel = est.t_s - stance.touchdown_s
    feats = compute_features(
        t_rel, est.grf_per_kg, stance.contact_time_s, stance.step_time_s, body_mass_kg, stance.touchdown_s
    )
    flags = est.flags
    if not feats.has_impact_transient:
        flags |= StanceFlag.NO_IMPACT_TRANSIENT
    if implausible(feats):
        flags |= StanceFlag.IMPLAUSIBLE
    if not (
        np.all(np.isfinite(est.grf_per_kg))
        and all(np.isfinite(v) or k in _MAY_BE_NAN for k, v in feats.as_dict().items())
    ):
        return StepResult(stance, None, None, "non-finite estimate", stance.flags | StanceFlag.FIT_FAILED)
    metrics = compute_step_metrics(stance, feats, flags, est.trunk_rmse_mps2, geometry)
    return StepResult(stance, est, feats, "", flags, metrics)


#: what running produces (BW, BW/s): a step's feature outside its range flags the step IMPLAUSIBLE,
#: and the summaries leave it out. Running at 2-7 m/s on the level or on slopes gives impact peaks of
#: 1-3 BW, active peaks of 1.5-3.5 BW and average loading rates of 20-200 BW/s; the limits leave
#: room around that. (A stance window cut short, such as a recording's last, fits a fast spike.)
PLAUSIBLE: dict[str, tuple[float, float]] = {
    "impact_peak_bw": (0.0, 4.5),
    "active_peak_bw": (0.8, 5.0),
    "loading_rate_avg_bwps": (0.0, 400.0),
}


def fit_flag_text(n_steps: int, n_flagged: int, n_without_estimate: int) -> str:
    """Flag 16 (FIT_FAILED) on a run's steps in words: a search stopped at its budget keeps its estimate."""
    if not n_flagged:
        return f"every fit converged ({n_steps} steps)"
    kept = n_flagged - n_without_estimate
    parts = []
    if kept:
        parts.append(f"{kept} stopped at the evaluation budget (max_nfev) with its estimate kept")
    if n_without_estimate:
        parts.append(f"{n_without_estimate} without an estimate")
    return f"flag 16 on {n_flagged} of {n_steps} steps: " + ", ".join(parts)


def implausible(features: StepFeatures) -> list[str]:
    """The features of a step outside :data:`PLAUSIBLE` (empty: plausible); NaN is not judged."""
    values = features.as_dict()
    return [k for k, (lo, hi) in PLAUSIBLE.items() if np.isfinite(values.get(k, np.nan)) and not lo <= values[k] <= hi]


#: features that are NaN by definition in some steps (no impact transient, first step, no body mass, no rising edge)
_MAY_BE_NAN = {
    "impact_peak_bw",
    "impact_peak_per_kg",
    "impact_peak_n",
    "impact_peak_time_s",
    "step_time_s",
    "flight_time_s",
    "step_frequency_hz",
    "impact_peak_n",
    "active_peak_n",
    "impulse_ns",
    "body_mass_kg",
    "loading_rate_avg_bwps",
    "loading_rate_peak_bwps",
}


def estimate_detected(
    detected: DetectedStance, model: LoadModel, body_mass_kg: float | None, geometry: RunnerGeometry | None = None
) -> StepResult:
    """Estimate a detected stance after the stance message's encoding, as between the live nodes.

    The round trip rounds the stamps to nanoseconds exactly as the ``stance`` message does, so the
    offline tools and the live estimator compute on the same numbers.
    """
    stance = stance_from_wire(stance_to_wire(detected.stance, detected.tilt_deg, detected.index))
    return estimate_step(stance, model, body_mass_kg, geometry)


class StepPipeline:
    """Samples in, steps out: the detector and the model in series.

    Args:
        detector: the stance detector.
        model: the load model.
        body_mass_kg: for newtons, or None (N/kg and BW only).
    """

    def __init__(self, detector: StanceDetector, model: LoadModel, body_mass_kg: float | None) -> None:
        self.detector = detector
        self.model = model
        self.body_mass_kg = body_mass_kg

    def _fit(self, detected: list[DetectedStance]) -> list[StepResult]:
        return [estimate_detected(d, self.model, self.body_mass_kg) for d in detected]

    def push_many(
        self,
        t_s: npt.ArrayLike,
        accel: npt.ArrayLike,
        orientation: npt.ArrayLike | None = None,
        gyro: npt.ArrayLike | None = None,
    ) -> list[StepResult]:
        """Feed samples; return the steps they completed.

        ``gyro`` is the angular velocity, rad/s in the sensor frame, when the IMU has it.
        """
        return self._fit(self.detector.push_many(t_s, accel, orientation, gyro))

    def flush(self) -> list[StepResult]:
        """Release what the detector holds at the end of a stream (what a live node never emits).

        The tools that must give a live node's steps call :meth:`end` instead.
        """
        return self._fit(self.detector.flush())

    def end(self) -> int:
        """End of a recording as the live nodes see it: nothing more is emitted.

        A stance whose declaration the recording's end cut off is not fitted (its window is cut
        short, and a fit of it can give an implausible spike); returns how many there were (see
        :func:`end_of_recording`).
        """
        return end_of_recording(self.detector)


def warm_up(model: LoadModel) -> float:
    """Estimate a few synthetic stances with ``model``; returns the seconds it took.

    A node calls it at start (and after a model change), before the first real stance: the
    compiled kernels are loaded from numba's cache (compiled on the very first run), the fit's
    grid bases are built and scipy's code paths are imported, so the first step of a session
    is not the slowest.
    """
    from running_load.signal.synthetic import running_stream

    from running_load.model.fitting import MsdFitter, load_rare_paths

    start = time.perf_counter()
    s = running_stream(duration_s=2.5, seed=1)
    for detected in StanceDetector().push_many(s.t_s, s.accel_mps2)[:3]:
        estimate_detected(detected, model, 70.0)
    fitter = getattr(model, "fitter", None)
    if isinstance(fitter, MsdFitter):
        load_rare_paths(fitter)  # what the synthetic stances do not reach
    return time.perf_counter() - start


def warm_up_detector() -> float:
    """Run a few seconds of synthetic running through a throw-away detector; returns the seconds it took.

    The stance detector node calls it at start, before it subscribes: the zero-phase filter's
    kernel is loaded (numba's import and its cache) before the first stance, not while samples
    replayed faster than real time queue behind it.
    """
    from running_load.signal.synthetic import running_stream

    start = time.perf_counter()
    s = running_stream(duration_s=2.5, seed=1)
    # default settings: this stream has stances for them; a small angular velocity takes the pelvis' centre's
    # path too (its free-fall level kernel), as a sacral IMU with a gyro will
    phase = 2.0 * np.pi * 1.4 * s.t_s
    gyro = np.column_stack([0.3 * np.sin(phase), 0.2 * np.cos(phase), 0.1 * np.sin(2.0 * phase)])
    StanceDetector().push_many(s.t_s, s.accel_mps2, gyro=gyro)
    return time.perf_counter() - start


#: what a node says before its warm-up when its kernels are not in numba's cache yet
FIRST_START_NOTE = (
    "first start of this install: compiling the kernels (30-70 s on a 2-core machine; later starts load them "
    "from the cache in about a second; `compile_kernels` compiles them ahead)"
)


def detector_kernels_cached() -> bool:
    """Whether the stance detector's kernels are in numba's cache (False: its next start compiles them)."""
    from running_load.segmentation import kernels

    return compiled.kernels_cached(kernels.run, kernels.free_fall_edges, kernels.free_fall_level)


def estimator_kernels_cached() -> bool:
    """Whether the default model's fit kernels are in numba's cache (False: the next estimator start compiles them)."""
    from running_load.model import lm_kernels, msd_kernels

    return compiled.kernels_cached(lm_kernels.lm_search, msd_kernels.grid_costs)


def end_of_recording(detector: StanceDetector) -> int:
    """The recording ended: count (``stances_unfinished_at_end``) and drop what the detector still holds.

    A live node never ends its stream, so it never emits the stances that only the detector's
    end-of-stream flush would complete; offline runs drop them too, so that both give the same
    steps. The detector's other counters stay as they were before the flush.
    """
    before = detector.counters.as_dict()
    pending = detector.flush()
    for k, v in before.items():
        setattr(detector.counters, k, v)
    return len(pending)


def step_fields(step: StepResult) -> dict[str, float] | None:
    """The step summary by name (the ``step`` message's fields), None without an estimate."""
    if step.summary is None:
        return None
    return dict(zip(*step.summary))


def step_messages(
    step: StepResult, touchdown_ns: int, frame_id: str, body_mass_kg: float | None
) -> Iterator[tuple[str, int, bytes]]:
    """The outputs of a fitted step as the load_estimator node publishes them and reprocess_bag writes them.

    Yields ``(topic, stamp ns, CDR bytes)`` lazily, in publication order: ``step`` first (what most
    consumers wait for), then, with a body mass (newtons by contract), ``grf/impact_peak`` (only
    where the estimate has an impact transient), ``grf/active_peak`` and one ``grf`` message per
    model sample. Nothing for a failed fit.
    ``touchdown_ns`` stamps the summary: the stance message's own stamp (a float second of 1.7e9
    holds the nanoseconds only to about 240 ns).
    """
    if step.summary is None:
        return
    names, values = step.summary
    yield STEP.name, touchdown_ns, encode_joint_state(touchdown_ns, frame_id, names, np.asarray(values))
    if body_mass_kg is None:
        return
    f = step.features
    for topic, t_rel, value in (
        (IMPACT_PEAK, f.impact_peak_time_s, f.impact_peak_n),
        (ACTIVE_PEAK, f.active_peak_time_s, f.active_peak_n),
    ):
        if not np.isfinite(t_rel):
            continue  # no impact transient: no impact peak to publish (the step says so, flag 32)
        ns = to_ns(step.stance.touchdown_s + t_rel)
        yield topic.name, ns, encode_wrench(ns, value, frame_id)
    grf = GRF.name
    for ns, force_n in grf_samples(step.estimate, body_mass_kg):
        yield grf, ns, encode_wrench(ns, force_n, frame_id)
