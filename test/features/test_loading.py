"""Loading features on analytic waveforms, and the agreement statistics."""

from __future__ import annotations

import numpy as np
import pytest

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.errors import StanceInputError
from running_load.features.loading import compute_features
from running_load.evaluation.metrics import bland_altman, mape, stance_agreement


def test_half_sine_peak_impulse_and_times() -> None:
    tc, peak_bw, mass = 0.25, 2.5, 70.0
    t = np.linspace(0, tc, 2001)
    f = peak_bw * G * np.sin(np.pi * t / tc)
    feat = compute_features(t, f, tc, step_time_s=0.36, body_mass_kg=mass)
    assert feat.active_peak_bw == pytest.approx(peak_bw, rel=1e-6)
    assert feat.active_peak_time_s == pytest.approx(tc / 2, abs=2e-4)
    assert feat.active_peak_n == pytest.approx(peak_bw * G * mass, rel=1e-6)
    assert feat.impulse_bws == pytest.approx(2 * peak_bw * tc / np.pi, rel=1e-6)
    assert feat.impulse_ns == pytest.approx(2 * peak_bw * G * mass * tc / np.pi, rel=1e-6)
    assert feat.flight_time_s == pytest.approx(0.11)
    assert feat.step_frequency_hz == pytest.approx(1 / 0.36)
    # a half-sine rises through the whole impact window: no impact transient, so no impact peak,
    # and the loading rate is measured to the active peak (20-80 % of 2.5 BW)
    assert not feat.has_impact_transient and not feat.loading_rate_over_impact
    assert np.isnan(feat.impact_peak_bw) and np.isnan(feat.impact_peak_time_s) and np.isnan(feat.impact_peak_n)
    t20, t80 = tc / np.pi * np.arcsin(0.2), tc / np.pi * np.arcsin(0.8)
    assert feat.loading_rate_avg_bwps == pytest.approx(0.6 * peak_bw / (t80 - t20), rel=1e-3)


def test_transient_overtaken_by_the_active_rise_within_the_window() -> None:
    # a transient at 25 ms, a dip, then the active rise passes 1.3 BW before 25 % of stance
    tc = 0.28
    t = np.linspace(0, tc, 2801)
    impact = 1.3 * np.exp(-(((t - 0.025) / 0.012) ** 2))
    active = 3.0 * np.sin(np.pi * t / tc) ** 1.5
    bw = impact + active
    k = int(np.argmax(np.where(t <= 0.25 * tc, bw, -1)))
    assert t[k] == pytest.approx(0.25 * tc, abs=1e-3)  # the window's maximum is on its edge
    feat = compute_features(t, bw * G, tc)
    assert feat.has_impact_transient and feat.loading_rate_over_impact
    assert feat.impact_peak_time_s == pytest.approx(0.025, abs=3e-3)
    assert feat.impact_peak_bw == pytest.approx(bw[np.argmin(np.abs(t - feat.impact_peak_time_s))], rel=1e-9)


def test_impact_transient_and_loading_rate() -> None:
    tc = 0.24
    t = np.linspace(0, tc, 2401)
    # a linear rise to 1.8 BW at 30 ms, a dip, then the active hump
    impact = np.where(t <= 0.03, 1.8 * t / 0.03, 1.8 * np.exp(-(((t - 0.03) / 0.01) ** 2)))
    active = 2.4 * np.sin(np.pi * t / tc) ** 2
    bw = np.maximum(impact, active)
    feat = compute_features(t, bw * G, tc)
    assert feat.has_impact_transient
    assert feat.impact_peak_bw == pytest.approx(1.8, rel=1e-3)
    assert feat.impact_peak_time_s == pytest.approx(0.03, abs=1e-4)
    assert feat.loading_rate_avg_bwps == pytest.approx(1.8 / 0.03, rel=0.02)  # 60 BW/s
    assert feat.loading_rate_peak_bwps == pytest.approx(60.0, rel=0.02)
    assert np.isnan(feat.step_time_s) and np.isnan(feat.impact_peak_n)


def test_features_refuse_bad_input() -> None:
    with pytest.raises(StanceInputError):
        compute_features([0, 0.1], [1.0, 2.0], 0.1)
    with pytest.raises(StanceInputError, match="finite"):
        compute_features(np.linspace(0, 0.2, 10), np.full(10, np.nan), 0.2)


def test_bland_altman_and_mape_on_known_numbers() -> None:
    ref = np.array([1.0, 2.0, 3.0, 4.0])
    est = ref + np.array([0.1, -0.1, 0.3, 0.1])
    ba = bland_altman(est, ref)
    d = est - ref
    assert ba.bias == pytest.approx(0.1)
    assert ba.sd == pytest.approx(np.std(d, ddof=1))
    assert ba.loa_high - ba.loa_low == pytest.approx(2 * 1.96 * np.std(d, ddof=1))
    assert mape(est, ref) == pytest.approx(np.mean(np.abs(d) / ref) * 100)


def test_stance_agreement_units() -> None:
    ref = np.full(10, 2 * G)
    est = ref + G * 0.1
    a = stance_agreement(est, ref)
    assert a.rmse_bw == pytest.approx(0.1)
    assert a.mse_nkg2 == pytest.approx((0.1 * G) ** 2)
