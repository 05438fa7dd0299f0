"""The streaming stance detector: synthetic streams with known contacts, faults, real recordings."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from helpers import zero_lag_settings

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.errors import SettingsError
from running_load.segmentation import DetectorSettings, StanceDetector
from running_load.signal.stance import StanceFlag
from running_load.segmentation.settings import EDGE_LAG_REF_STEP_S, EDGE_LAG_STEP_RANGE_S
from running_load.signal.synthetic import (
    rotation_matrix,
    running_stream,
    standing_stream,
    walking_stream,
)


def _run(t, acc, settings=None, chunk=None):
    det = StanceDetector(settings or zero_lag_settings())
    if chunk is None:
        out = det.push_many(t, acc)
    else:
        out = []
        for k in range(0, len(t), chunk):
            out += det.push_many(t[k : k + chunk], acc[k : k + chunk])
    return det, out + det.flush()


def _match(found, truth, tol=0.01):
    found = np.asarray(found)
    return [float(np.min(np.abs(found - x))) <= tol for x in truth] if len(found) else [False] * len(truth)


def test_finds_every_synthetic_contact_on_time() -> None:
    s = running_stream(duration_s=12.0)
    det, out = _run(s.t_s, s.accel_mps2)
    td = [o.stance.touchdown_s for o in out]
    to = [o.stance.toeoff_s for o in out]
    assert len(out) == len(s.touchdowns_s)
    assert all(_match(td, s.touchdowns_s, 0.01)) and all(_match(to, s.toeoffs_s, 0.015))
    assert det.status.running
    # stance samples: gravity-aligned vertical, about zero in flight and body-weight-sized in stance
    st = out[5].stance
    inside = (st.t_s > st.touchdown_s + 0.05) & (st.t_s < st.toeoff_s - 0.05)
    assert np.mean(st.f_vertical_mps2[inside]) > 1.5 * G
    # step time from the previous touch-down
    assert out[5].stance.step_time_s == pytest.approx(td[5] - td[4])
    assert out[0].stance.step_time_s is None


@pytest.mark.parametrize("step_s", [0.30, 0.40, 0.55])
def test_the_toe_off_lag_follows_the_rhythm(step_s: float) -> None:
    """The unloading edge's lag grows with the stream's median step time, clamped to the range it was measured over."""
    s = running_stream(duration_s=8.0, step_s=step_s, jitter_s=0.0)
    gain = 0.3
    _, flat = _run(s.t_s, s.accel_mps2, zero_lag_settings(toeoff_cue="edge"))
    _, scaled = _run(s.t_s, s.accel_mps2, zero_lag_settings(toeoff_cue="edge", edge_toeoff_lag_step_gain=gain))
    assert len(flat) == len(scaled) >= 10
    assert [o.stance.touchdown_s for o in flat] == [o.stance.touchdown_s for o in scaled]
    shift = np.array([b.stance.toeoff_s - a.stance.toeoff_s for a, b in zip(flat, scaled)])
    lo, hi = EDGE_LAG_STEP_RANGE_S
    want = gain * (min(max(step_s, lo), hi) - EDGE_LAG_REF_STEP_S)
    # the first stance knows no step: the reference step's lag; the second its own step time
    assert shift[0] == pytest.approx(0.0, abs=1e-12)
    assert shift[1:] == pytest.approx(want, abs=1e-3)
    assert abs(want) > 0.01  # the three rhythms: below the reference, above it, beyond the range


def test_at_the_upper_back_the_toe_off_is_the_unloading_edge() -> None:
    """``toeoff_cue: auto`` picks per stream at the pelvis, and takes the unloading edge at the upper back."""
    s = running_stream(duration_s=10.0)

    def toeoffs(**kw: object) -> list[float]:
        _, out = _run(s.t_s, s.accel_mps2, zero_lag_settings(**kw))
        return [o.stance.toeoff_s for o in out]

    pelvis_auto, pelvis_edge = toeoffs(sensor_site="pelvis"), toeoffs(sensor_site="pelvis", toeoff_cue="edge")
    assert len(pelvis_auto) == len(pelvis_edge) >= 20
    assert pelvis_auto != pelvis_edge  # this stream's AP minimum is the steadier cue on some stances
    assert toeoffs(sensor_site="upper_back") == toeoffs(sensor_site="upper_back", toeoff_cue="edge")
    assert toeoffs(sensor_site="upper_back", toeoff_cue="ap_minimum") != toeoffs(sensor_site="upper_back")


def test_declared_soon_after_toe_off() -> None:
    s = running_stream()
    _, out = _run(s.t_s, s.accel_mps2)
    latency = [o.declared_at_s - o.stance.toeoff_s for o in out]
    assert max(latency) < 0.06 and np.median(latency) < 0.04


@pytest.mark.parametrize("chunk", [1, 7, 100, 1000])
def test_chunk_size_does_not_change_the_stances(chunk: int) -> None:
    s = running_stream(duration_s=6.0, seed=2)
    _, ref = _run(s.t_s, s.accel_mps2)
    _, out = _run(s.t_s, s.accel_mps2, chunk=chunk)
    assert [o.stance.touchdown_s for o in out] == [o.stance.touchdown_s for o in ref]
    assert [o.stance.toeoff_s for o in out] == [o.stance.toeoff_s for o in ref]
    np.testing.assert_array_equal(out[3].stance.f_vertical_mps2, ref[3].stance.f_vertical_mps2)


@pytest.mark.parametrize(
    "rotation",
    [rotation_matrix("y", 30), rotation_matrix("x", 180), rotation_matrix("z", 90) @ rotation_matrix("y", 25)],
    ids=["tilt30", "upside_down", "yaw90_tilt25"],
)
def test_mounting_does_not_change_the_steps(rotation) -> None:
    s = running_stream(seed=4)
    r = running_stream(seed=4, rotation=rotation)
    _, ref = _run(s.t_s, s.accel_mps2)
    det, out = _run(r.t_s, r.accel_mps2)
    assert len(out) == len(ref)
    np.testing.assert_allclose([o.stance.touchdown_s for o in out], [o.stance.touchdown_s for o in ref], atol=2e-3)
    up = np.array(det.status.gravity_direction)
    assert up @ (rotation @ np.array([0, 0, 1.0])) > 0.99  # it found the true "up"


def test_tilt_and_upside_down_are_reported() -> None:
    r = running_stream(rotation=rotation_matrix("x", 180))
    det, _ = _run(r.t_s, r.accel_mps2)
    assert det.status.upside_down
    r = running_stream(rotation=rotation_matrix("y", 30))
    det, _ = _run(r.t_s, r.accel_mps2)
    assert det.status.tilt_deg == pytest.approx(30, abs=6)


def test_noise_does_not_invent_or_lose_steps() -> None:
    s = running_stream(noise_g=0.15, seed=9)
    _, out = _run(s.t_s, s.accel_mps2)
    assert len(out) == len(s.touchdowns_s)


@pytest.mark.parametrize(
    "maker",
    [walking_stream, standing_stream, lambda: standing_stream(tilt_deg=80)],
    ids=["walking", "standing", "table"],
)
def test_not_running_gives_no_steps(maker) -> None:
    s = maker()
    det, out = _run(s.t_s, s.accel_mps2)
    assert out == [] and not det.status.running


def test_units_in_g_are_converted_with_a_flag_or_refused() -> None:
    s = running_stream(duration_s=6.0)
    _, ref = _run(s.t_s, s.accel_mps2)
    det, out = _run(s.t_s, s.accel_mps2 / G)
    assert det.status.units == "g" and det.status.units_converted
    assert [o.stance.touchdown_s for o in out] == pytest.approx([o.stance.touchdown_s for o in ref], abs=1e-9)
    det, out = _run(s.t_s, s.accel_mps2 / G, DetectorSettings(accel_units="mps2"))
    assert out == [] and det.status.units_refused
    assert det.counters.dropped_units_refused == len(s.t_s)
    det, out = _run(s.t_s, s.accel_mps2 / G, DetectorSettings(accel_units="g"))
    assert len(out) == len(ref)


def test_nan_samples_are_dropped_and_counted() -> None:
    s = running_stream(duration_s=8.0)
    acc = s.accel_mps2.copy()
    acc[1000:1003] = np.nan
    acc[2000, 1] = np.inf
    det, out = _run(s.t_s, acc)
    assert det.counters.dropped_non_finite == 4
    assert len(out) == len(s.touchdowns_s)


def test_a_gap_aborts_the_open_stance_and_is_counted() -> None:
    s = running_stream(duration_s=8.0)
    # remove 200 ms from the middle of the 10th stance
    td = s.touchdowns_s[10]
    keep = ~((s.t_s > td + 0.05) & (s.t_s < td + 0.25))
    det, out = _run(s.t_s[keep], s.accel_mps2[keep])
    assert det.counters.gaps == 1
    found = [o.stance.touchdown_s for o in out]
    assert not any(abs(x - td) < 0.02 for x in found)
    assert len(out) >= len(s.touchdowns_s) - 2  # the gapped stance (and at most the next) lost
    after = [o for o in out if o.stance.touchdown_s > td + 0.3]
    assert after[0].stance.step_time_s is None  # no step time across a gap


@pytest.mark.parametrize("gap_s", [0.1, 0.5, 2.0])
def test_a_dropout_costs_only_the_stances_it_cuts(gap_s: float) -> None:
    """Gaps cut into steady running: every stance that no gap touches is found as without the gaps.

    A gap ending in the flight before a contact cost that contact (its touch-down search was
    refused with the filter's padding), and after a long gap the first sample moved the gravity
    estimate as if it stood for the whole gap (the vertical wrong for seconds).
    """
    s = running_stream(duration_s=14.0, seed=5)
    _, whole = _run(s.t_s, s.accel_mps2)
    gaps = [(t0, t0 + gap_s) for t0 in np.arange(2.0, 11.0, 3.0) + 0.123]
    keep = np.ones(len(s.t_s), dtype=bool)
    for a, b in gaps:
        keep &= ~((s.t_s >= a) & (s.t_s < b))
    det, out = _run(s.t_s[keep], s.accel_mps2[keep])
    assert det.counters.gaps == len(gaps)
    found = np.array([o.stance.touchdown_s for o in out])
    uncut = [
        o.stance
        for o in whole
        if not any(a < o.stance.toeoff_s + 0.03 and b > o.stance.touchdown_s - 0.03 for a, b in gaps)
    ]
    assert len(uncut) >= len(whole) - len(gaps) * (2 + gap_s / 0.36)
    missed = [st.touchdown_s for st in uncut if not np.any(np.abs(found - st.touchdown_s) < 0.005)]
    assert missed == []


def test_duplicates_and_reordering() -> None:
    s = running_stream(duration_s=6.0)
    t, acc = s.t_s.copy(), s.accel_mps2.copy()
    order = np.arange(len(t))
    order[500], order[501] = 501, 500  # swapped within the reorder window: still used
    t2, a2 = t[order], acc[order]
    t2 = np.insert(t2, 800, t2[799])  # a duplicate
    a2 = np.insert(a2, 800, a2[799], axis=0)
    t2 = np.insert(t2, 1200, t2[1100])  # 200 ms late: dropped
    a2 = np.insert(a2, 1200, a2[1100], axis=0)
    _, ref = _run(t, acc)
    det, out = _run(t2, a2)
    assert det.counters.dropped_duplicate == 1
    assert det.counters.dropped_out_of_order == 1
    assert [o.stance.touchdown_s for o in out] == [o.stance.touchdown_s for o in ref]


def test_backwards_time_jump_resets() -> None:
    s = running_stream(duration_s=6.0)
    t = np.concatenate([s.t_s, s.t_s])  # a looped replay
    acc = np.concatenate([s.accel_mps2, s.accel_mps2])
    det, out = _run(t, acc)
    _, once = _run(s.t_s, s.accel_mps2)
    assert det.counters.time_resets == 1
    assert len(out) == 2 * len(once)


def test_saturation_flags_the_stance() -> None:
    s = running_stream(duration_s=6.0, peak_bw=2.6)
    rng = 2.0
    acc = np.clip(s.accel_mps2, -rng * G, rng * G)
    det, out = _run(s.t_s, acc, DetectorSettings(accel_range_g=rng))
    assert det.counters.saturated_samples > 0
    assert all(o.stance.flags & StanceFlag.CLIPPED for o in out)
    assert all(o.stance.extra["saturated_fraction"] > 0 for o in out)


def test_memory_is_bounded_by_time() -> None:
    s = running_stream(duration_s=30.0)
    det, _ = _run(s.t_s, s.accel_mps2)
    assert len(det._ks) <= det.settings.buffer_s * 500 + 2


@pytest.mark.parametrize(
    "kw,match",
    [
        ({"accel_units": "furlongs"}, "accel_units"),
        ({"min_contact_s": 0.5, "max_contact_s": 0.3}, "min_contact_s"),
        ({"on_fraction": 0.2, "off_fraction": 0.3}, "off_fraction"),
        ({"warmup_s": float("nan")}, "warmup_s"),
        ({"ap_axis": "w"}, "ap_axis"),
        ({"edge_toeoff_lag_step_gain": 2.0}, "edge_toeoff_lag_step_gain"),
        ({"edge_toeoff_lag_step_gain": float("nan")}, "edge_toeoff_lag_step_gain"),
    ],
)
def test_bad_settings_are_refused(kw, match) -> None:
    with pytest.raises(SettingsError, match=match):
        DetectorSettings(**kw)


def test_events_are_timed_at_the_pelvis_centre_from_the_gyro() -> None:
    """A sensor 8 cm behind the pelvis' centre, the pelvis pitching.

    The gyro's rigid-body transfer gives the centre's events.
    """
    from running_load.signal.synthetic import running_stream

    s = running_stream(duration_s=12.0, noise_g=0.0, seed=3, jitter_s=0.0)
    t, centre = s.t_s, s.accel_mps2
    theta = 0.12 * np.sin(2 * np.pi * t / 0.36 + 2.4)  # pitch (about y, left), once per step
    gyro = np.zeros_like(centre)
    gyro[:, 1] = np.gradient(theta, t)
    alpha = np.gradient(gyro, t, axis=0)
    r = np.array([-0.08, 0.0, 0.0])  # the sensor from the centre: 8 cm behind it
    sensor = centre + np.cross(alpha, r) + np.cross(gyro, np.cross(gyro, r))

    def events(acc: np.ndarray, lever_m: float, site: str = "pelvis", with_gyro: bool = True) -> np.ndarray:
        det = StanceDetector(zero_lag_settings(pelvis_lever_arm_m=lever_m, sensor_site=site, toeoff_cue="edge"))
        out = det.push_many(t, acc, gyro=gyro if with_gyro else None) + det.flush()
        return np.array([[d.stance.touchdown_s, d.stance.toeoff_s] for d in out])

    at_centre, transferred, at_sensor = events(centre, 0.0), events(sensor, 0.08), events(sensor, 0.0)
    assert len(at_centre) == len(transferred) == len(at_sensor) == 33
    assert np.max(np.abs(transferred - at_centre)) < 0.5e-3  # the centre's events, from the sensor's reading
    td_moved, to_moved = np.mean(np.abs(at_sensor - at_centre), axis=0)
    assert td_moved > 2e-3 and to_moved > 5e-3  # the sensor's own edges are elsewhere
    # not at the upper back, and not without a gyro: there the sensor's own events
    np.testing.assert_array_equal(events(sensor, 0.08, site="upper_back"), events(sensor, 0.0, site="upper_back"))
    np.testing.assert_array_equal(events(sensor, 0.08, with_gyro=False), events(sensor, 0.0, with_gyro=False))
    # a gyro field that reads exactly zero (a driver without a gyro filling it) is no gyro: no transfer, no shift
    det = StanceDetector(DetectorSettings(sensor_site="pelvis"))
    zeros = det.push_many(t, sensor, gyro=np.zeros_like(gyro)) + det.flush()
    det = StanceDetector(DetectorSettings(sensor_site="pelvis"))
    none = det.push_many(t, sensor) + det.flush()
    assert [d.stance.touchdown_s for d in zeros] == [d.stance.touchdown_s for d in none] and len(none) == 33
    # a gyro in deg/s sent as rad/s (peaks of 120 "rad/s"): no transfer, each such stance counted
    det = StanceDetector(DetectorSettings(sensor_site="pelvis"))
    degrees = det.push_many(t, sensor, gyro=np.degrees(gyro)) + det.flush()
    assert [d.stance.touchdown_s for d in degrees] == [d.stance.touchdown_s for d in none]
    assert det.counters.stances_at_sensor_gyro_implausible == 33


def _limping_stream(
    steps: tuple[float, float] = (0.33, 0.39), n_steps: int = 30, gains: tuple[float, float] = (1.0, 1.0)
) -> tuple[np.ndarray, np.ndarray]:
    """Steady running whose two feet's steps differ (touch-down to touch-down alternates ``steps``).

    ``gains`` scale each foot's specific force (its stance impulse with it).
    """
    parts, t0 = [], 0.0
    for k in range(n_steps):
        step = steps[k % 2]
        seg = running_stream(duration_s=1.0, step_s=0.7, contact_s=0.22, seed=k, jitter_s=0.0)
        keep = (seg.t_s >= 0.13) & (seg.t_s < 0.13 + step)
        parts.append((seg.t_s[keep] - 0.13 + t0, gains[k % 2] * seg.accel_mps2[keep]))
        t0 += step
    t = np.concatenate([p[0] for p in parts])
    keep = np.r_[True, np.diff(t) > 0]
    return t[keep], np.concatenate([p[1] for p in parts])[keep]


def test_impulse_period_is_half_the_stride_for_both_feet() -> None:
    from running_load.model import make_model

    t, acc = _limping_stream()
    _, found = _run(t, acc)
    assert len(found) >= 25
    steps = np.array([d.stance.step_time_s for d in found[3:]], dtype=float)
    periods = np.array([d.stance.impulse_period_s for d in found[3:]], dtype=float)
    # the step alternates with the feet; the period the impulse balances over does not
    assert np.ptp(steps) > 0.05
    np.testing.assert_allclose(periods, 0.36, atol=0.004)
    first = [d.stance for d in found if d.stance.step_time_s is None]
    assert first and all(s.impulse_period_s is None and s.balance_period_s is None for s in first)
    # so the two feet's estimated impulses agree (0.02 %), where touch-down to touch-down split them by 15 %
    model = make_model("msd")
    impulse = np.array(
        [float(np.trapezoid(e.grf_per_kg, e.t_s)) for e in (model.estimate(d.stance) for d in found[3:])]
    )
    odd, even = impulse[1::2].mean(), impulse[0::2].mean()
    assert abs(odd - even) / (0.5 * (odd + even)) < 0.03
    by_step = np.array([
        float(np.trapezoid(e.grf_per_kg, e.t_s))
        for e in (model.estimate(dataclasses.replace(d.stance, impulse_period_s=None)) for d in found[3:])
    ])
    assert abs(by_step[1::2].mean() - by_step[0::2].mean()) / by_step.mean() > 0.08


def _balance_pct(values: np.ndarray) -> float:
    """(odd - even) / mean of alternate stances, in %."""
    odd, even = values[1::2].mean(), values[0::2].mean()
    return float(100 * (odd - even) / (0.5 * (odd + even)))


def test_the_stride_impulse_is_shared_as_the_trunk_shares_it() -> None:
    from running_load.model import make_model

    # the same step for both feet; one foot's stances 12 % stronger in the trunk signal than the other's
    t, acc = _limping_stream(steps=(0.36, 0.36), gains=(0.94, 1.06))
    _, found = _run(t, acc)
    assert len(found) >= 25
    stances = [d.stance for d in found[3:]]
    trunk = np.array([
        float(
            np.trapezoid(
                s.f_vertical_mps2[(s.t_s >= s.touchdown_s) & (s.t_s <= s.toeoff_s)],
                s.t_s[(s.t_s >= s.touchdown_s) & (s.t_s <= s.toeoff_s)],
            )
        )
        for s in stances
    ])
    periods = np.array([s.impulse_period_s for s in stances], dtype=float)
    assert abs(_balance_pct(trunk)) > 10
    # the periods share the stride (their mean is half of it) as the trunk's impulses do
    assert np.mean(periods) == pytest.approx(0.36, abs=0.004)
    assert _balance_pct(periods) == pytest.approx(_balance_pct(trunk), abs=1.0)
    # so the estimate keeps the asymmetry, where half the stride alone drew both feet alike
    model = make_model("msd")
    shared = np.array([float(np.trapezoid(e.grf_per_kg, e.t_s)) for e in (model.estimate(s) for s in stances)])
    assert _balance_pct(shared) == pytest.approx(_balance_pct(trunk), abs=2.0)
    alike = np.array([
        float(np.trapezoid(e.grf_per_kg, e.t_s))
        for e in (model.estimate(dataclasses.replace(s, impulse_period_s=0.36)) for s in stances)
    ])
    assert abs(_balance_pct(alike)) < 0.5 * abs(_balance_pct(trunk))


def test_the_share_of_the_stride_is_bounded_and_needs_two_impulses() -> None:
    from running_load.signal.stance import MAX_IMPULSE_SPLIT, shared_impulse_period, trunk_impulse

    assert shared_impulse_period(0.36, 2.0, 2.0) == 0.36
    assert shared_impulse_period(0.36, 2.2, 1.8) == pytest.approx(0.36 * 1.1)
    # a stance with three times its neighbour's impulse (a merged or a broken one) gets no more than the bound
    assert shared_impulse_period(0.36, 3.0, 1.0) == pytest.approx(0.36 * MAX_IMPULSE_SPLIT)
    assert shared_impulse_period(0.36, 1.0, 3.0) == pytest.approx(0.36 / MAX_IMPULSE_SPLIT)
    for bad in (math.nan, 0.0, -1.0):
        assert shared_impulse_period(0.36, bad, 2.0) == 0.36 and shared_impulse_period(0.36, 2.0, bad) == 0.36
    # the trunk's impulse: the integral from touch-down to toe-off, NaN with fewer than two samples inside
    t = np.linspace(0.0, 1.0, 101)
    assert trunk_impulse(t, np.full(101, 9.81), 0.2, 0.5) == pytest.approx(9.81 * 0.3)
    assert math.isnan(trunk_impulse(t, np.full(101, 9.81), 0.201, 0.205))


def test_impulse_period_crosses_the_wire_and_old_writers_fall_back_to_the_step() -> None:
    from running_load.messages.encoding import stance_from_wire, stance_to_wire

    t, acc = _limping_stream(n_steps=8)
    _, found = _run(t, acc)
    stance = found[-1].stance
    assert stance.impulse_period_s is not None
    back = stance_from_wire(stance_to_wire(stance))
    assert back.impulse_period_s == stance.impulse_period_s and back.balance_period_s == stance.impulse_period_s
    wire = stance_to_wire(stance)
    old = stance_from_wire(dataclasses.replace(wire, meta=wire.meta[:10]))  # a writer before the field
    assert old.impulse_period_s is None and old.balance_period_s == back.step_time_s


def test_a_declaration_is_pending_from_the_unloading_to_the_stance() -> None:
    """The live node stays awake while ``declaration_pending``: every stance is declared inside such a run."""
    s = running_stream(duration_s=12.0, seed=4)
    det = StanceDetector()
    pending, declared_while_pending, declared, run_s = False, 0, 0, []
    run_start = math.nan
    for k in range(len(s.t_s)):
        out = det.push(s.t_s[k], s.accel_mps2[k])
        if out and det.status.warmed_up and s.t_s[k] > s.t_s[0] + det.settings.warmup_s + 0.5:
            declared += len(out)
            declared_while_pending += int(pending)
            run_s.append(s.t_s[k] - run_start)
        now = det.declaration_pending
        if now and not pending:
            run_start = s.t_s[k]
        pending = now
    assert declared >= 20 and declared_while_pending == declared
    # a run lasts the toe-off search and the filter's settling (tens of ms), a small share of each step
    assert 0.02 <= min(run_s) and max(run_s) <= det.settings.to_search_s + 0.03
    # no stance pending after the flush
    det.flush()
    assert not det.declaration_pending
