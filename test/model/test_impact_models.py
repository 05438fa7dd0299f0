"""The models that draw an impact: the three-mass physics, Clark's impulses, the impact outputs."""

from __future__ import annotations

import numpy as np
import pytest

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.features.loading import compute_features
from running_load.model import make_model
from running_load.model import msd, three_mass
from running_load.model.impact_impulse import raised_cosine, trunk_impact_time
from running_load.pipeline.steps import estimate_step, step_messages
from running_load.signal.stance import Stance, StanceFlag

THETA = np.array([5.25, 850.0, 10000.0, 0.7, 1.2, 1400.0])


def test_three_mass_balances_momentum_and_reads_the_trunk() -> None:
    x0 = np.array([0.0, 1.1, 0.0, 0.9, 0.0, 1.3]) * 0.5
    t = np.linspace(0.0, 0.25, 30)
    trunk_sf, grf = three_mass.simulate(THETA, x0, t)
    x = three_mass.state_trajectory(THETA, x0, t)
    acc = (x @ three_mass.state_matrix(THETA).T)[:, 1::2] + G  # a0, a1, a2 (downward)
    lam, lam0 = THETA[0], THETA[4]
    m2 = 1.0 / (1.0 + lam * (1.0 + lam0))
    m1, m0 = lam * m2, lam0 * lam * m2
    # GRF = sum m_i (g - a_i): the spring forces cancel pairwise
    assert np.max(np.abs(grf - (m0 * (G - acc[:, 0]) + m1 * (G - acc[:, 1]) + m2 * (G - acc[:, 2])))) < 1e-9
    assert np.max(np.abs(trunk_sf - (G - acc[:, 0]))) < 1e-9
    # at rest in equilibrium every spring carries the weight above it: force = body weight, trunk reads g
    sf_eq, grf_eq = three_mass.simulate(THETA, three_mass.equilibrium_state(THETA), t)
    assert np.allclose(grf_eq, G) and np.allclose(sf_eq, G)


def test_three_mass_with_a_rigid_trunk_spring_is_the_two_mass_model() -> None:
    theta = THETA.copy()
    theta[5] = 1e9  # k0 rigid: trunk and upper mass move as one
    t = np.linspace(0.0, 0.2, 25)
    two = msd.MsdParameters(theta[0] * (1.0 + theta[4]), theta[1] * (1 + theta[4]) / (1 + theta[4]), theta[2], theta[3])
    # k1 / (m0 + m1) = w1_sq m1 / (m0 + m1) = w1_sq / (1 + lam0)
    two = msd.MsdParameters(theta[0] * (1.0 + theta[4]), theta[1] / (1.0 + theta[4]), theta[2], theta[3])
    x2 = np.array([0.01, 1.0, 0.004, 1.2])
    x2_eq = msd.equilibrium_state(two.as_array())
    x3_eq = three_mass.equilibrium_state(theta)
    y2 = x2 - x2_eq
    x3 = x3_eq + np.array([y2[0], y2[1], y2[0], y2[1], y2[2], y2[3]])
    ref = msd.simulate(two, x2, t)
    _, grf = three_mass.simulate(theta, x3, t)
    assert np.max(np.abs(grf - ref.grf_per_kg)) < 1e-3 * G


def _stance(contact_s: float = 0.25, step_s: float | None = 0.4, impact: float = 1.2) -> Stance:
    t = np.arange(-0.04, contact_s + 0.04, 1.0 / 500.0)
    s = np.clip(t / contact_s, 0.0, 1.0)
    inside = (t >= 0) & (t <= contact_s)
    f = np.where(inside, 2.5 * G * np.sin(np.pi * s) + impact * G * np.exp(-(((t - 0.03) / 0.012) ** 2)), 0.05 * G)
    return Stance(t, f, 0.0, contact_s, step_s)


def test_raised_cosine_area_and_trunk_impact_time() -> None:
    t = np.linspace(-0.1, 0.3, 40001)
    pulse = raised_cosine(t, 0.3, 0.05, 0.05)
    assert np.trapezoid(pulse, t) == pytest.approx(0.3, rel=1e-6)
    assert pulse.max() == pytest.approx(0.3 / 0.05, rel=1e-6) and t[np.argmax(pulse)] == pytest.approx(0.05, abs=1e-5)
    st = _stance()
    tt = st.t_s - st.touchdown_s
    assert trunk_impact_time(tt, st.f_vertical_mps2, 0.25, 0.2) == pytest.approx(0.03, abs=0.003)
    assert trunk_impact_time(tt, _stance(impact=0.0).f_vertical_mps2, 0.25, 0.2) is None


def test_clark_impulse_balances_the_step_and_draws_the_trunk_s_impact() -> None:
    st = _stance()
    est = make_model("clark_impulse", impact_velocity_mps=3.0, half_width_ratio=0.5).estimate(st)
    t = est.t_s - st.touchdown_s
    assert np.trapezoid(est.grf_per_kg, t) == pytest.approx(G * 0.4, rel=2e-3)
    assert est.params["impact_impulse_nskg"] == pytest.approx(0.08 * 3.0)
    f = compute_features(t, est.grf_per_kg, st.contact_time_s)
    assert f.has_impact_transient and f.impact_peak_time_s == pytest.approx(0.03, abs=0.006)
    # no transient in the trunk: no impact impulse, one smooth hump, no impact peak
    smooth = make_model("clark_impulse").estimate(_stance(impact=0.0))
    assert smooth.params["impact_impulse_nskg"] == 0.0
    f0 = compute_features(smooth.t_s, smooth.grf_per_kg, 0.25)
    assert not f0.has_impact_transient and np.isnan(f0.impact_peak_bw)


def test_msd_impact_keeps_the_fit_s_impulse() -> None:
    st = _stance()
    base = make_model("msd").estimate(st)
    est = make_model("msd_impact", impact_velocity_mps=2.0).estimate(st)
    t = est.t_s - st.touchdown_s
    assert np.trapezoid(est.grf_per_kg, t) == pytest.approx(np.trapezoid(base.grf_per_kg, t), rel=1e-9)
    assert np.max(np.abs(est.grf_per_kg - base.grf_per_kg)) > 0.1 * G  # the impact is drawn


def test_no_impact_peak_is_published_without_a_transient() -> None:
    st = _stance(impact=0.0)
    step = estimate_step(st, make_model("direct_balanced"), 70.0)  # one smooth hump
    assert step.features is not None and not step.features.has_impact_transient
    assert step.flags & StanceFlag.NO_IMPACT_TRANSIENT
    topics = [topic for topic, _, _ in step_messages(step, 0, "imu", 70.0)]
    assert "grf/impact_peak" not in topics and "grf/active_peak" in topics
    with_impact = estimate_step(
        _stance(), make_model("clark_impulse", impact_velocity_mps=3.0, half_width_ratio=0.5), 70.0
    )
    assert with_impact.features is not None and with_impact.features.has_impact_transient
    assert not with_impact.flags & StanceFlag.NO_IMPACT_TRANSIENT
    assert "grf/impact_peak" in [topic for topic, _, _ in step_messages(with_impact, 0, "imu", 70.0)]


def test_reference_transients_on_the_shared_trials(shared_trials) -> None:
    """The rearfoot runner's force: a transient in every level stance at 3.33 m/s, none uphill at +10 deg."""
    from running_load.evaluation import reference_stances

    def share(index: int) -> float:
        tr = next(t for t in shared_trials if t.index == index)
        got = [
            compute_features(rs.t_ref_s - rs.contact.touchdown_s, rs.force_ref_per_kg, rs.contact.contact_time_s)
            for rs in reference_stances(tr)
        ]
        assert all(f.has_impact_transient == np.isfinite(f.impact_peak_bw) for f in got)
        return float(np.mean([f.has_impact_transient for f in got]))

    assert share(3) == 1.0 and share(19) == 1.0  # 3.33 m/s level
    assert share(8) == 0.0 and share(17) == 0.0  # 3.33 m/s, +10 deg
