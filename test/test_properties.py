"""Property-based streams (hypothesis): hostile input never breaks the core's invariants."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.model import make_model
from running_load.pipeline import StepPipeline
from running_load.segmentation import DetectorSettings, StanceDetector
from running_load.synthetic import rotation_matrix, running_stream

BASE = running_stream(duration_s=6.0, seed=21)
MODEL = make_model("msd")


@st.composite
def hostile_streams(draw):
    t = BASE.t_s.copy()
    acc = BASE.accel_mps2.copy()
    n = len(t)
    rng = np.random.default_rng(draw(st.integers(0, 2**31 - 1)))
    if draw(st.booleans()):  # a NaN / Inf burst
        k = draw(st.integers(0, n - 50))
        acc[k : k + draw(st.integers(1, 40)), draw(st.integers(0, 2))] = draw(st.sampled_from([np.nan, np.inf, -np.inf]))
    if draw(st.booleans()):  # duplicated stamps
        idx = rng.choice(n, size=draw(st.integers(1, 30)), replace=False)
        t = np.insert(t, idx, t[idx])
        acc = np.insert(acc, idx, acc[idx], axis=0)
    if draw(st.booleans()):  # locally permuted stamps
        k = draw(st.integers(0, len(t) - 10))
        perm = rng.permutation(draw(st.integers(2, 10)))
        t[k : k + len(perm)] = t[k : k + len(perm)][perm]
    if draw(st.booleans()):  # a gap
        k = draw(st.integers(100, len(t) - 300))
        keep = np.ones(len(t), bool)
        keep[k : k + draw(st.integers(5, 250))] = False
        t, acc = t[keep], acc[keep]
    if draw(st.booleans()):  # units in g
        acc = acc / G
    if draw(st.booleans()):  # mounting (rotating an Inf burst makes NaN: intended)
        with np.errstate(invalid="ignore"):
            acc = acc @ rotation_matrix(draw(st.sampled_from("xyz")), draw(st.floats(-180, 180))).T
    if draw(st.booleans()):  # a backwards jump (looped replay)
        k = draw(st.integers(1000, len(t) - 100))
        t = np.concatenate([t[:k], t[k:] - 2.0])
    chunk = draw(st.sampled_from([1, 3, 50, 499, 10000]))
    return t, acc, chunk


def _run(t, acc, chunk):
    pipe = StepPipeline(StanceDetector(DetectorSettings()), MODEL, 70.0)
    out = []
    for k in range(0, len(t), chunk):
        out += pipe.push_many(t[k : k + chunk], acc[k : k + chunk])
    return out + pipe.flush(), pipe.detector


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(hostile_streams())
def test_hostile_streams_keep_the_invariants(stream) -> None:
    t, acc, chunk = stream
    steps, det = _run(t, acc, chunk)  # no exception escapes
    c = det.counters
    assert c.samples_received == len(t)
    last_td = -math.inf
    reset_seen = c.time_resets > 0
    for s in steps:
        assert math.isfinite(s.stance.touchdown_s) and s.stance.toeoff_s > s.stance.touchdown_s
        if not reset_seen:
            assert s.stance.touchdown_s > last_td  # step stamps strictly increasing
        last_td = s.stance.touchdown_s
        if s.features is None:
            assert s.error  # a failure is named, never silent
            continue
        assert np.all(np.isfinite(s.estimate.grf_per_kg))
        for name, value in s.features.as_dict().items():
            assert not math.isinf(value), name
        assert 0.0 <= s.features.active_peak_bw <= 8.0 and 0.0 <= s.features.impact_peak_bw <= 8.0
    # the result does not depend on how the stream is chunked
    ref, _ = _run(t, acc, 10000)
    assert [s.stance.touchdown_s for s in steps] == [s.stance.touchdown_s for s in ref]
