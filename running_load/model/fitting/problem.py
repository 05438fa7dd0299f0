"""One stance's fitting problem: the trunk signal, the constraint rows, and the residuals of a candidate."""

from __future__ import annotations

import functools

import numpy as np

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load import compiled
from running_load.model.msd import (
    MODAL_COND_LIMIT,
)
from running_load.model.lm_kernels import lm_hinged
from running_load.model.msd_kernels import (
    basis_from_modes,
    hinged_jacobian,
    hinged_residuals,
    modes,
    residuals_from_modes,
    trapezoid_weights,
)
from running_load.signal.filters import FloatArray
from running_load.model.fitting.settings import ConstraintWeights, LtiSystem, ParameterPrior, TWO_MASS
from running_load.model.fitting.minpack import _LM_OUTCOME, minpack_lm


class _Problem:
    """The data of one fit, shared by the grid and local stages.

    Everything that does not depend on the dynamic parameters is computed once here: a residual
    evaluation is then about twenty numpy calls, whose per-call overhead dominates on arrays this
    small.
    """

    def __init__(
        self,
        t: FloatArray,
        trunk_accel: FloatArray,
        step_time_s: float | None,
        constrained: bool,
        weights: ConstraintWeights,
        prior: ParameterPrior,
        system: LtiSystem = TWO_MASS,
    ) -> None:
        self.system = system
        self.n_state = len(system.state_names)
        self.t = t
        self.n = len(t)
        self.trunk_accel = trunk_accel  # the IMU's a1 = g - f (m/s^2, downward)
        self.step_time_s = step_time_s
        self.constrained = constrained
        self.weights = weights
        self.prior = prior
        self.trunk_scale = 1.0 / (G * np.sqrt(self.n))
        # constraint rows R = W @ grf with targets r: impulse, force at touch-down and at toe-off
        impulse = constrained and step_time_s is not None and weights.impulse > 0
        edges = constrained and weights.edges > 0
        n_rows = int(impulse) + 2 * int(edges)
        # the rows filled in place: a list of rows and np.array would be a large share of the set-up
        w_rows = np.zeros((n_rows, self.n))
        targets: list[float] = []
        #: each row's one weighted sample (the edges), or -1 (a row over the stance): the grid's
        #: products take that column rather than finding the non-zeros again
        self.constraint_sample: list[int] = []
        if impulse:
            # int GRF/M dt = g Tc + (trap_w @ grf) y  must equal  g T_step
            target = G * step_time_s
            np.multiply(weights.impulse / target, _trapezoid_weights(t), out=w_rows[0])
            targets.append(weights.impulse * (target - G * t[-1]) / target)
            self.constraint_sample.append(-1)
        if edges:
            # GRF/(M g) = 1 + grf y / g  must be 0 at touch-down and at toe-off
            for r, k in enumerate((0, self.n - 1), start=int(impulse)):
                w_rows[r, k] = weights.edges / G
                targets.append(-weights.edges)
                self.constraint_sample.append(k)
        self.constraint_matrix: FloatArray | None = w_rows if n_rows else None
        self.constraint_targets = np.array(targets)
        self.rhs = np.concatenate([trunk_accel * self.trunk_scale, self.constraint_targets])
        self.hinge_scale = weights.nonnegativity / (G * np.sqrt(self.n)) if constrained else 0.0
        self.prior_centre, self.prior_scale = _prior_arrays(prior)


@functools.lru_cache(maxsize=16)
def _prior_arrays(prior: ParameterPrior) -> tuple[FloatArray, FloatArray]:
    """The prior's log centre and residual scales, once per (frozen) prior, shared by the fits (never written).

    Left writeable: the kernels take them, and numba compiles a read-only array as another type
    (a second specialisation of each kernel to compile and cache).
    """
    return prior.log_centre(), prior.weight / np.asarray(prior.log_sd, dtype=float)


def _trapezoid_weights(t: FloatArray) -> FloatArray:
    if compiled.ENABLED:
        return trapezoid_weights(t)
    w = np.zeros_like(t)
    d = np.diff(t)
    w[:-1] += 0.5 * d
    w[1:] += 0.5 * d
    return w


def _constraint_rows(prob: _Problem, grf: FloatArray) -> tuple[FloatArray, FloatArray] | None:
    """Constraint rows ``(B, m, 4)`` and their targets ``(m,)``, or None without constraints."""
    if prob.constraint_matrix is None:
        return None
    return prob.constraint_matrix @ grf, prob.constraint_targets


def _hinge(prob: _Problem, grf: FloatArray, y: FloatArray) -> FloatArray:
    """Negative part of the force in body weights, RMS-normalised, ``(B, n)``."""
    return prob.hinge_scale * np.minimum(G + (grf @ y[:, :, None])[:, :, 0], 0.0)


def _residuals_batch(log_theta: FloatArray, prob: _Problem) -> tuple[FloatArray, FloatArray]:
    """Residual vectors ``(B, m)`` and projected initial offsets ``(B, 4)`` for ``B`` parameter sets.

    The inner linear problem is solved by column-scaled normal equations, batched: per-call
    ``numpy.linalg.lstsq`` cannot batch, and its per-call overhead dominates on (N, 4) systems
    this small. With the compiled kernels (:mod:`running_load.compiled`) the same arithmetic runs
    in :func:`~running_load.model.msd_kernels.residuals_from_modes` after the same eigen-decomposition;
    a parameter set whose modes are ill-conditioned takes this plain path (scipy's ``expm``).
    """
    if compiled.ENABLED and prob.system is TWO_MASS:  # the kernel knows the two-mass model's modes
        theta = np.exp(log_theta)
        mu, v, v_inv, ok = modes(theta, MODAL_COND_LIMIT)  # with msd.response_basis' conditioning test
        if ok:
            cons = prob.constraint_matrix if prob.constraint_matrix is not None else _NO_ROWS
            return residuals_from_modes(
                mu,
                v,
                v_inv,
                theta,
                log_theta,
                prob.t,
                prob.trunk_scale,
                cons,
                prob.rhs,
                prob.hinge_scale,
                prob.prior_centre,
                prob.prior_scale,
                prob.prior.weight > 0,
            )
    return _residuals_batch_plain(log_theta, prob)


#: no constraint rows (the seed objective), in the kernels' shapes
_NO_ROWS = np.zeros((0, 0))
_NO_GRID_ROWS = np.zeros((0, 0, 0))
#: no points evaluated outside the search kernel (:meth:`_Objective.search`), by parameter count
_NO_POINTS = {p: np.zeros((0, p)) for p in range(1, 9)}
_NO_JACOBIANS = np.zeros((0, 0, 0))


def _residuals_batch_plain(log_theta: FloatArray, prob: _Problem) -> tuple[FloatArray, FloatArray]:
    """:func:`_residuals_batch` in numpy: the reference path."""
    trunk, grf = prob.system.response_basis(np.exp(log_theta), prob.t)
    if prob.constraint_matrix is None:
        a = trunk * prob.trunk_scale
    else:
        a = np.concatenate([trunk * prob.trunk_scale, prob.constraint_matrix @ grf], axis=1)
    col = np.sqrt(np.sum(a * a, axis=1)) + 1e-300
    a_s = a / col[:, None, :]
    a_st = np.swapaxes(a_s, 1, 2)
    ata = a_st @ a_s
    ata[:, range(prob.n_state), range(prob.n_state)] += 1e-12
    y = np.linalg.solve(ata, (a_st @ prob.rhs)[:, :, None])[:, :, 0] / col
    parts = [(a @ y[:, :, None])[:, :, 0] - prob.rhs]
    if prob.hinge_scale > 0:
        parts.append(_hinge(prob, grf, y))
    if prob.prior.weight > 0:
        parts.append((log_theta - prob.prior_centre) * prob.prior_scale)
    return np.concatenate(parts, axis=1), y


def _one_basis(prob: _Problem, log_theta: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The response basis ``(trunk, grf)``, each ``(N, S)``, at one parameter set (the kernel's where it applies)."""
    theta = np.exp(log_theta)
    if compiled.ENABLED and prob.system is TWO_MASS:
        mu, v, v_inv, ok = modes(theta[None, :], MODAL_COND_LIMIT)
        if ok:
            return basis_from_modes(mu[0], v[0], v_inv[0], theta, prob.t)
    trunk, grf = prob.system.response_basis(theta[None, :], prob.t)
    return trunk[0], grf[0]


def _final_initial_state(
    prob: _Problem, log_theta: FloatArray, y0: FloatArray, basis: tuple[FloatArray, FloatArray] | None = None
) -> tuple[FloatArray, FloatArray]:
    """Re-solve the initial offset at fixed dynamics with the final non-negativity weight.

    For fixed dynamics the objective is convex in ``y`` (linear rows plus a squared hinge), so
    Levenberg-Marquardt from the search's ``y`` with the exact Jacobian converges in a few steps.
    Returns the new ``y`` and the residual vector in the search's weighting (for the cost).
    """
    trunk, grf = basis if basis is not None else _one_basis(prob, log_theta)
    rows = [trunk * prob.trunk_scale]
    if prob.constraint_matrix is not None:
        rows.append(prob.constraint_matrix @ grf)
    a = np.concatenate(rows, axis=0)
    w_final = prob.weights.nonnegativity_final / (G * np.sqrt(prob.n))

    def fun(y: FloatArray) -> FloatArray:
        return np.concatenate([a @ y - prob.rhs, w_final * np.minimum(G + grf @ y, 0.0)])

    def jac(y: FloatArray) -> FloatArray:
        active = (G + grf @ y) < 0.0
        return np.concatenate([a, w_final * grf * active[:, None]], axis=0)

    if compiled.ENABLED:
        a = np.ascontiguousarray(a)
        grf = np.ascontiguousarray(grf)

        def fun(y: FloatArray) -> FloatArray:  # noqa: F811 (the compiled twins of the two above)
            return hinged_residuals(a, grf, y, prob.rhs, w_final)

        def jac(y: FloatArray) -> FloatArray:  # noqa: F811
            return hinged_jacobian(a, grf, y, w_final)

    y = y0
    if w_final > 0 and np.any(G + grf @ y0 < 0.0):
        # least_squares' defaults for method="lm": gtol 1e-8, max_nfev 100 n
        if compiled.ENABLED:
            # the same lmder, compiled with the two callbacks above (the same iterates, test_compiled.py)
            y_lm, _f, info = lm_hinged(a, grf, y0, prob.rhs, w_final, 100 * len(y0), 1e-10, 1e-10, 1e-8)
            if info not in _LM_OUTCOME:
                raise ValueError(f"MINPACK lmder refused the problem (info {info})")
        else:
            y_lm = minpack_lm(fun, jac, y0, 100 * len(y0), 1e-10, 1e-10, 1e-8).x
        if np.all(np.isfinite(y_lm)):
            y = y_lm
    return y, _residuals_for_y(prob, log_theta, a, grf, y)


def _residuals_for_y(
    prob: _Problem, log_theta: FloatArray, a: FloatArray, grf: FloatArray, y: FloatArray
) -> FloatArray:
    parts = [a @ y - prob.rhs]
    if prob.hinge_scale > 0:
        parts.append(prob.hinge_scale * np.minimum(G + grf @ y, 0.0))
    if prob.prior.weight > 0:
        parts.append((log_theta - prob.prior_centre) * prob.prior_scale)
    return np.concatenate(parts)
