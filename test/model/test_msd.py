"""The two-mass model: exact simulation against solve_ivp, and the momentum identity."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.errors import SettingsError
from running_load.model.msd import (
    MsdParameters,
    equilibrium_state,
    response_basis,
    simulate,
    state_matrix,
)

CASES = [
    MsdParameters(11.5, 400.0, 10000.0, 0.7),
    MsdParameters(5.0, 250.0, 3000.0, 0.1),
    MsdParameters(2.0, 1500.0, 50000.0, 2.5),
    MsdParameters(8.0, 300.0, 8000.0, 0.0),  # undamped
]


def _reference(params: MsdParameters, x0: np.ndarray, t: np.ndarray) -> np.ndarray:
    a = state_matrix(params.as_array())
    b = np.array([0.0, G, 0.0, G])
    sol = solve_ivp(lambda _t, x: a @ x + b, (0.0, t[-1]), x0, t_eval=t, method="DOP853", rtol=1e-12, atol=1e-14)
    assert sol.success
    return sol.y.T


@pytest.mark.parametrize("params", CASES)
def test_simulation_matches_solve_ivp(params: MsdParameters) -> None:
    x0 = np.array([0.0, 0.9, 0.0, 1.1])
    t = np.linspace(0.0, 0.3, 151)
    ref = _reference(params, x0, t)
    out = simulate(params, x0, t)
    scale = np.max(np.abs(ref), axis=0)
    assert np.max(np.abs(out.state - ref) / scale) < 1e-8


@pytest.mark.parametrize("params", CASES)
def test_force_obeys_momentum_balance(params: MsdParameters) -> None:
    """GRF = m1 (g - a1) + m2 (g - a2) with lam = m1/m2: the three equations are consistent."""
    x0 = np.array([0.01, 0.8, 0.0, 1.2])
    t = np.linspace(0.0, 0.25, 101)
    out = simulate(params, x0, t)
    a = state_matrix(params.as_array())
    deriv = out.state @ a.T + np.array([0.0, G, 0.0, G])
    a1, a2 = deriv[:, 1], deriv[:, 3]
    m1_frac = params.lam / (1 + params.lam)
    momentum = m1_frac * (G - a1) + (1 - m1_frac) * (G - a2)
    np.testing.assert_allclose(out.grf_per_kg, momentum, atol=1e-9 * np.max(np.abs(momentum)))
    np.testing.assert_allclose(out.trunk_accel_mps2, a1, atol=1e-9 * np.max(np.abs(a1)))


def test_basis_reproduces_simulation_for_batches() -> None:
    thetas = np.array([p.as_array() for p in CASES])
    t = np.linspace(0.0, 0.2, 51)
    trunk, grf = response_basis(thetas, t)
    assert trunk.shape == (len(CASES), 51, 4)
    x0 = np.array([0.0, 1.0, 0.0, 1.0])
    for k, p in enumerate(CASES):
        y = x0 - equilibrium_state(p.as_array())
        out = simulate(p, x0, t)
        np.testing.assert_allclose(trunk[k] @ y, out.trunk_accel_mps2, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(G + grf[k] @ y, out.grf_per_kg, rtol=1e-9, atol=1e-9)


def test_defective_matrix_falls_back_to_expm() -> None:
    """A repeated eigenvalue makes the modal form ill-conditioned; the result stays exact."""
    # zeta = 1 with the upper spring made negligible: the lower oscillator is critically damped
    p = MsdParameters(1e-6, 1e-6, 900.0, 1.0)
    x0 = np.array([0.0, 0.0, 0.0, 1.0])
    t = np.linspace(0.0, 0.3, 61)
    out = simulate(p, x0, t)
    ref = _reference(p, x0, t)
    np.testing.assert_allclose(out.state[:, 2:], ref[:, 2:], rtol=1e-6, atol=1e-9)


def test_equilibrium_carries_body_weight() -> None:
    p = CASES[0]
    out = simulate(p, equilibrium_state(p.as_array()), np.array([0.0, 0.1]))
    np.testing.assert_allclose(out.grf_per_kg, G, rtol=1e-12)
    np.testing.assert_allclose(out.trunk_accel_mps2, 0.0, atol=1e-9)


@pytest.mark.parametrize("bad", [(0.0, 1, 1, 1), (1, -1, 1, 1), (1, 1, 1, -0.1), (float("nan"), 1, 1, 1)])
def test_invalid_parameters_are_refused_by_name(bad: tuple[float, ...]) -> None:
    with pytest.raises(SettingsError, match="lam|w1_sq|zeta|not finite"):
        MsdParameters(*bad)
