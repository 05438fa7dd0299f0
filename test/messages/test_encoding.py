"""The vectorised encodings of the hot path against the per-element definitions they replace (exact)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from running_load.messages.encoding import StanceWire, stance_from_wire, stance_to_wire, to_ns
from running_load.model import make_model
from running_load.pipeline.steps import estimate_step
from running_load.segmentation import DetectorSettings, StanceDetector
from running_load.signal.stance import Stance
from running_load.signal.synthetic import running_stream


def _stances() -> list[Stance]:
    s = running_stream(duration_s=6.0, start_s=1_700_000_000.0, seed=4)
    return [d.stance for d in StanceDetector(DetectorSettings()).push_many(s.t_s, s.accel_mps2)]


def test_wire_offsets_are_the_per_sample_rounding() -> None:
    stances = _stances()
    assert len(stances) > 10
    rng = np.random.default_rng(1)
    # sensor stamps of 2026 (1.7e18 ns: past float64's integers), small ones with exact half nanoseconds
    half = Stance(
        t_s=np.array([0.5e-9, 1.5e-9, 2.5e-9, 3.0e-9, 1.0e-3]),
        f_vertical_mps2=np.ones(5),
        touchdown_s=0.5e-9,
        toeoff_s=1e-3,
    )
    jittered = dataclasses.replace(stances[0], t_s=stances[0].t_s + rng.uniform(-1e-6, 1e-6, len(stances[0].t_s)))
    for stance in [*stances, half, jittered]:
        wire = stance_to_wire(stance, 3.0, 7)
        td_ns = to_ns(stance.touchdown_s)
        assert wire.offsets_ns == [to_ns(t) - td_ns for t in stance.t_s]
        assert all(type(o) is int for o in wire.offsets_ns)
        assert wire.values == [float(v) for v in stance.f_vertical_mps2]
        back = stance_from_wire(wire)
        expected = np.array([(wire.stamp_ns + o) * 1e-9 for o in wire.offsets_ns])
        assert back.t_s.tobytes() == expected.tobytes()


def test_wire_decoding_of_odd_offsets_keeps_the_definition() -> None:
    # offsets beyond int64 (a corrupt message) take the per-element path rather than wrap around
    wire = StanceWire(10**18, [0, 2**70], [1.0, 2.0], [0.2, math.nan, 0.0])
    assert stance_from_wire(wire).t_s[1] == (10**18 + 2**70) * 1e-9


def test_feature_dict_is_every_field_in_order() -> None:
    stance = _stances()[3]
    step = estimate_step(stance, make_model("msd"), 70.0)
    assert step.features is not None
    reference = {k: float(v) for k, v in dataclasses.asdict(step.features).items()}
    got = step.features.as_dict()
    assert list(got) == list(reference)
    assert all(got[k] == v or (math.isnan(got[k]) and math.isnan(v)) for k, v in reference.items())


def test_the_stance_message_carries_what_the_step_intervals_read() -> None:
    """Site, toe-off cue and the cues' spread reach the estimator, so live and offline steps get the same interval."""
    s = running_stream(duration_s=6.0, start_s=1_700_000_000.0, seed=4)
    found = StanceDetector(DetectorSettings(sensor_site="upper_back")).push_many(s.t_s, s.accel_mps2)
    assert len(found) > 10
    model = make_model("msd")
    for d in found[2:5]:
        back = stance_from_wire(stance_to_wire(d.stance))
        for key in ("sensor_site_code", "toeoff_cue_code", "cue_spread_s"):
            a, b = d.stance.extra[key], back.extra[key]
            assert a == b or (math.isnan(a) and math.isnan(b)), key
        assert back.extra["sensor_site_code"] == 2.0 and back.extra["toeoff_cue_code"] >= 1.0
        here, there = estimate_step(d.stance, model, 70.0), estimate_step(back, model, 70.0)
        assert here.metrics is not None and there.metrics is not None
        # the same to the nanosecond rounding of the stamps
        assert here.metrics.active_peak_bw_ci95_lo == pytest.approx(there.metrics.active_peak_bw_ci95_lo, rel=1e-5)
    # a stance message of an older detector (12 metadata values) decodes to "not told"
    wire = stance_to_wire(found[3].stance)
    old = stance_from_wire(dataclasses.replace(wire, meta=wire.meta[:12]))
    assert old.extra["sensor_site_code"] == 0.0 and math.isnan(old.extra["cue_spread_s"])
