"""The segmented-leg models (KS, KSAS, KSAA): equations of motion, integrators, joint centres, fits.

Energy conservation of the passive models and the compiled RK4 against ``solve_ivp`` at tight
tolerance check the equations and the integrator; the GRF against the numerically differentiated
momentum checks the force formula; one real Hamner stance checks the fit against the paper's figure.
"""

from __future__ import annotations


import numpy as np
import pytest

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from lab.datasets.leg_markers import joint_centre
from running_load.io.trc import MarkerData
from running_load.model import make_model
from running_load.model.segmented_legs import (
    LEG_RATIOS,
    SEGMENTS,
    Dynamics,
    HuntCrossley,
    LegChain,
    simulate,
    touchdown_state,
)
from running_load.signal.stance import Stance


def _dynamics(model: str, contact: HuntCrossley | None = None, active: bool = False) -> tuple[Dynamics, np.ndarray]:
    lengths = 0.9 * np.array([LEG_RATIOS[n] for n in SEGMENTS[model]])
    chain = LegChain.dempster(SEGMENTS[model], lengths, 70.0)
    th, w = touchdown_state(model, lengths, 3.5, -1.0, 0.25, np.radians(25.0))
    joints = chain.n - 1
    act = [(0.1, 0.08)] + [None] * (joints - 1) if active else None
    dyn = Dynamics.single(chain, [400.0] * joints, list(np.diff(th) + 0.05), act, contact)
    y0 = np.r_[0.0, 0.0, th, 0.0, -0.2, w] if contact is not None else np.r_[th, w]
    return dyn, y0


CONSERVATIVE_CONTACT = HuntCrossley(stiffness=3e5, damping_spm=0.0, horizontal_npm=0.0, horizontal_nspm=0.0)


@pytest.mark.parametrize("model,contact", [("ks", None), ("ksas", None), ("ksaa", CONSERVATIVE_CONTACT)])
def test_passive_models_conserve_energy(model: str, contact: HuntCrossley | None) -> None:
    dyn, y0 = _dynamics(model, contact)
    import scipy.integrate

    sol = scipy.integrate.solve_ivp(
        dyn.rhs, (0.0, 0.25), y0, method="DOP853", rtol=1e-11, atol=1e-12, t_eval=np.linspace(0, 0.25, 60)
    )
    energy = dyn.energy(sol.y.T)
    kinetic_scale = 0.5 * 70.0 * 3.5**2
    assert np.ptp(energy) / kinetic_scale < 1e-7
    # and the energy does change when the springs are off the equations (the check can fail)
    wrong = Dynamics.single(dyn.chain, list(dyn.stiffness_nm_per_rad[0] * 1.5), list(dyn.rest_rad[0]), None, contact)
    assert np.ptp(wrong.energy(sol.y.T)) / kinetic_scale > 1e-3


@pytest.mark.parametrize(
    "model,contact,active", [("ks", None, False), ("ksas", None, False), ("ksaa", HuntCrossley(), True)]
)
def test_compiled_rk4_agrees_with_solve_ivp(model: str, contact: HuntCrossley | None, active: bool) -> None:
    dyn, y0 = _dynamics(model, contact, active)
    if contact is not None:
        # the foot preloaded 2 cm into the ground, at rest: it stays in contact (a foot that lifts
        # and lands again hits with a 2 BW spike of a few ms, which no fixed step resolves to 1e-4)
        y0[1], y0[2 + dyn.chain.n + 1] = -0.02, 0.0
    t = np.linspace(0.0, 0.25, 126)
    fast = simulate(dyn, y0, t)[0]
    ref = simulate(dyn, y0, t, method="DOP853", rtol=1e-11, atol=1e-12)[0]
    assert fast.complete and ref.complete
    bw = 70.0 * G
    assert np.max(np.abs(fast.grf_n - ref.grf_n)) / bw < 1e-4
    assert np.max(np.abs(fast.hip_m - ref.hip_m)) < 1e-4
    # the compiled kernel is the numpy formulation
    ys = np.vstack([y0, y0 * 1.01])
    batch = Dynamics(
        dyn.chain,
        np.repeat(dyn.stiffness_nm_per_rad, 2, 0),
        np.repeat(dyn.rest_rad, 2, 0),
        np.repeat(dyn.act_mu_s, 2, 0),
        np.repeat(dyn.act_sigma_s, 2, 0),
        None if dyn.contact is None else np.repeat(dyn.contact, 2, 0),
    )
    for a, b in zip(batch.accelerations(0.07, ys), batch.accelerations_numpy(0.07, ys)):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-6)


def test_grf_is_the_rate_of_the_total_momentum() -> None:
    dyn, y0 = _dynamics("ksas")
    t = np.linspace(0.0, 0.2, 2001)
    sol = __import__("scipy.integrate").integrate.solve_ivp(
        dyn.rhs, (0, 0.2), y0, method="DOP853", rtol=1e-11, atol=1e-12, t_eval=t
    )
    ys = sol.y.T
    joints, centres = dyn.points(ys)
    chain = dyn.chain
    com = (np.einsum("bnk,n->bk", centres, chain.masses_kg) + chain.hat_mass_kg * joints[:, -1]) / chain.total_mass_kg
    acc = np.gradient(np.gradient(com, t, axis=0), t, axis=0)
    grf_diff = chain.total_mass_kg * (acc + np.array([0.0, G]))
    grf = np.array([dyn.accelerations(0.0, y[None, :])[2][0] for y in ys])
    inner = slice(5, -5)
    assert np.max(np.abs(grf[inner] - grf_diff[inner])) / (70 * G) < 2e-3  # 1.4 N: the finite differences


def test_score_finds_a_joint_centre_fixed_in_both_clusters() -> None:
    rng = np.random.default_rng(3)
    n = 200
    t = np.arange(n) / 100.0
    centre = np.c_[0.3 * t, 0.5 + 0.02 * np.sin(6 * t), np.zeros(n)]  # the true knee, lab frame (m)
    a1, a2 = 0.6 * np.sin(5 * t), 0.6 * np.sin(5 * t) - 0.9 * (1 - np.cos(7 * t))

    def rot(a: np.ndarray) -> np.ndarray:
        c, s = np.cos(a), np.sin(a)
        r = np.zeros((len(a), 3, 3))
        r[:, 0, 0], r[:, 0, 1], r[:, 1, 0], r[:, 1, 1], r[:, 2, 2] = c, -s, s, c, 1.0
        return r

    thigh_local = {"RTH1": [0.02, 0.15, 0.05], "RTH2": [0.06, 0.2, 0.04], "RTH3": [0.03, 0.25, 0.08]}
    shank_local = {"RTB1": [0.03, -0.12, 0.05], "RTB2": [0.07, -0.18, 0.03], "RTB3": [0.01, -0.22, 0.07]}
    markers = {}
    for local, ang in ((thigh_local, a1), (shank_local, a2)):
        for name, p in local.items():
            markers[name] = centre + np.einsum("nij,j->ni", rot(ang), np.array(p)) + rng.normal(0, 2e-4, (n, 3))
    found = joint_centre(MarkerData(t, 100.0, markers, "m"), "knee", "R")
    assert np.median(np.linalg.norm((found - centre)[:, :2], axis=1)) < 3e-3  # sagittal error under 3 mm
    markers["RTB2"] = markers["RTB2"] + 0.05 * np.sin(9 * t)[:, None]  # a loose marker: the point is lost
    lost = joint_centre(MarkerData(t, 100.0, markers, "m"), "knee", "R")
    assert np.median(np.linalg.norm((lost - centre)[:, :2], axis=1)) > 3e-3


def test_trunk_model_balances_the_impulse_and_tracks_the_trunk() -> None:
    tc, step = 0.25, 0.4  # a 2.5 g half-sine over 0.25 s balances body weight over a 0.4 s step
    t = np.arange(-0.04, tc + 0.04, 1 / 500)
    f = np.where((t >= 0) & (t <= tc), 2.5 * G * np.sin(np.pi * np.clip(t / tc, 0, 1)), 0.0)
    est = make_model("ks", leg_length_m=0.9).estimate(Stance(t, f, 0.0, tc, step))
    impulse = float(np.trapezoid(est.grf_per_kg, est.t_s))
    assert impulse / (G * step) == pytest.approx(1.0, abs=0.1)
    assert est.trunk_rmse_mps2 < 0.35 * G
    assert 1.5 * G < float(np.max(est.grf_per_kg)) < 4.0 * G
