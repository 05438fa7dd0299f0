"""Property-based streams (hypothesis): hostile input never breaks the core's invariants.

``make test`` (and so CI) runs 2000 examples (about 5 minutes here); ``make soak`` 20000. Set
``RUNNING_LOAD_PROPERTY_EXAMPLES`` for a quick look.
"""

from __future__ import annotations

import math
import os

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.model import make_model
from running_load.pipeline.steps import StepPipeline
from running_load.segmentation import DetectorSettings, StanceDetector
from running_load.signal.stance import StanceFlag
from running_load.signal.synthetic import rotation_matrix, running_stream

BASE = running_stream(duration_s=3.5, seed=21)
MODELS = {
    "msd": make_model("msd"),
    "direct_balanced": make_model("direct_balanced"),
    "spring_mass": make_model("spring_mass"),
}
EXAMPLES = int(os.environ.get("RUNNING_LOAD_PROPERTY_EXAMPLES", "2000"))


@st.composite
def hostile_streams(draw):
    t = BASE.t_s.copy()
    acc = BASE.accel_mps2.copy()
    n = len(t)
    rng = np.random.default_rng(draw(st.integers(0, 2**31 - 1)))
    if draw(st.booleans()):  # a NaN / Inf burst
        k = draw(st.integers(0, n - 50))
        acc[k : k + draw(st.integers(1, 40)), draw(st.integers(0, 2))] = draw(
            st.sampled_from([np.nan, np.inf, -np.inf])
        )
    if draw(st.booleans()):  # duplicated stamps
        idx = rng.choice(n, size=draw(st.integers(1, 30)), replace=False)
        t = np.insert(t, idx, t[idx])
        acc = np.insert(acc, idx, acc[idx], axis=0)
    if draw(st.booleans()):  # locally permuted stamps
        k = draw(st.integers(0, len(t) - 10))
        perm = rng.permutation(draw(st.integers(2, 10)))
        t[k : k + len(perm)] = t[k : k + len(perm)][perm]
    if draw(st.booleans()):  # a gap
        k = draw(st.integers(100, len(t) - 260))
        keep = np.ones(len(t), bool)
        keep[k : k + draw(st.integers(5, 250))] = False
        t, acc = t[keep], acc[keep]
    if draw(st.booleans()):  # units in g
        acc = acc / G
    if draw(st.booleans()):  # mounting (rotating an Inf burst makes NaN: intended)
        with np.errstate(invalid="ignore"):
            acc = acc @ rotation_matrix(draw(st.sampled_from("xyz")), draw(st.floats(-180, 180))).T
    if draw(st.booleans()):  # a backwards jump (looped replay)
        k = draw(st.integers(600, len(t) - 100))
        t = np.concatenate([t[:k], t[k:] - 2.0])
    chunk = draw(st.sampled_from([1, 3, 50, 499, 10000]))
    model = draw(st.sampled_from(["msd", "msd", "direct_balanced", "spring_mass"]))
    return t, acc, chunk, model


def _run(t, acc, chunk, model="msd"):
    pipe = StepPipeline(StanceDetector(DetectorSettings()), MODELS[model], 70.0)
    out = []
    for k in range(0, len(t), chunk):
        out += pipe.push_many(t[k : k + chunk], acc[k : k + chunk])
    return out + pipe.flush(), pipe.detector


@settings(
    max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large]
)
@given(hostile_streams())
def test_hostile_streams_keep_the_invariants(stream) -> None:
    t, acc, chunk, model = stream
    steps, det = _run(t, acc, chunk, model)  # no exception escapes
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
        assert 0.0 <= s.features.active_peak_bw <= 8.0
        # an impact peak only with a transient, and then a real one (NaN otherwise, flag 32)
        assert s.features.has_impact_transient == bool(np.isfinite(s.features.impact_peak_bw))
        assert not s.features.has_impact_transient or 0.0 <= s.features.impact_peak_bw <= 8.0
        assert s.features.has_impact_transient != bool(s.flags & StanceFlag.NO_IMPACT_TRANSIENT)
    # the result does not depend on how the stream is chunked: one sample at a time (live) or
    # the whole recording at once (offline) give the same stances
    ref = StanceDetector(DetectorSettings())
    ref_stances = ref.push_many(t, acc) + ref.flush()
    # (the pipeline's stances went through the stance message's integer nanoseconds)
    assert (
        [round(s.stance.touchdown_s * 1e9) for s in steps]
        == [round(d.stance.touchdown_s * 1e9) for d in ref_stances]
    )
    assert ref.counters.as_dict() == det.counters.as_dict()
