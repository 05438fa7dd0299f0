"""Per-step fit of the two-mass model to one stance's vertical trunk signal.

The fit estimates the paper's eight parameters: the initial state ``(p1, v1, p2, v2)`` and the
dynamic parameters ``(lam, w1_sq, w2_sq, zeta)``.

* Variable projection: for fixed dynamic parameters the model's outputs are linear in the initial
  state (:func:`running_load.model.msd.response_basis`), and so are the constraint rows below, so
  the initial state is the solution of a small linear least-squares problem and the optimiser only
  searches the four dynamic parameters (in log space, within documented bounds).
* Global stage: the four dynamic parameters are first scored on a log-spaced grid. Because every
  stance is resampled on a grid anchored at touch-down (:func:`running_load.signal.stance.prepare_stance`),
  the grid's bases depend only on the grid step and are computed once and cached; scoring a
  stance is then a batched 4x4 solve per grid point.
* Local stage: MINPACK Levenberg-Marquardt (:func:`minpack_lm`, as ``least_squares(method="lm")``; the bounds
  kept exactly by a logistic transform, see :class:`_Objective`) refines the best ``n_starts``
  grid points; the lowest cost wins. With the compiled kernels the same ``lmder`` runs ported to
  numba with its evaluations in one call (:mod:`running_load.model.lm_kernels`, the same steps).

Objectives (``objective``):

* ``seed``: the paper's, the squared error of the trunk acceleration only.
* ``constrained`` (default): adds what the paper left out, as weighted residuals. Over a step of
  steady running the stance impulse balances body weight, ``int GRF dt = M g T_step``; the force is
  zero at touch-down and at toe-off; it is never negative. Without a known step time (the first
  step of a bout) the impulse term is dropped and the stance is flagged.
"""

from __future__ import annotations

import functools
import importlib
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
import scipy.optimize
import scipy.special

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.errors import FitError, SettingsError
from running_load import compiled
from running_load.model.msd import (
    DYNAMIC_PARAMETER_NAMES,
    MODAL_COND_LIMIT,
    STATE_NAMES,
    MsdParameters,
    equilibrium_state,
    response_basis,
    simulate,
)
from running_load.model.lm_kernels import final_state, lm_hinged, lm_search
from running_load.model.msd_kernels import (
    basis_from_modes,
    best_points,
    grid_costs,
    hinged_jacobian,
    hinged_residuals,
    modes,
    residuals_and_jacobian,
    residuals_from_modes,
    trapezoid_weights,
)
from running_load.signal.stance import PreparedStance
from running_load.signal.filters import FloatArray

OBJECTIVES: tuple[str, ...] = ("constrained", "seed")


@dataclass(frozen=True)
class LtiSystem:
    """What the fitter needs of a linear mass-spring-damper model (the two-mass one by default).

    Any such model whose trunk acceleration and force are linear in the initial offset from
    equilibrium (``x' = A x + b g``) fits with the same machinery: variable projection, the grid,
    Levenberg-Marquardt, the physics constraints.

    Attributes:
        parameter_names: the dynamic parameters, in the order of every array of them.
        state_names: the initial state's entries.
        response_basis: ``(theta (..., P), t (N,)) -> (trunk, grf)``, each ``(..., N, S)``, as
            :func:`running_load.model.msd.response_basis`.
        equilibrium_state: ``theta (..., P) -> x_eq (..., S)``.
        simulate: ``(theta (P,), x0 (S,), t (N,)) -> (trunk specific force, GRF per kg)``.
        make_params: ``theta -> `` the model's parameter object (with ``as_array()``).
    """

    parameter_names: tuple[str, ...]
    state_names: tuple[str, ...]
    response_basis: Callable[[Any, Any], tuple[FloatArray, FloatArray]]
    equilibrium_state: Callable[[Any], FloatArray]
    simulate: Callable[[FloatArray, FloatArray, FloatArray], tuple[FloatArray, FloatArray]]
    make_params: Callable[[FloatArray], Any]
    #: ``"module:NAME"`` of a module-level system: it pickles as that name, so that a copy (a fit
    #: process's model) is the same object, and ``system is TWO_MASS`` keeps the compiled path
    ref: str = ""

    def __reduce__(self) -> Any:
        if not self.ref:
            return super().__reduce__()
        return _system_by_ref, (self.ref,)


def _system_by_ref(ref: str) -> LtiSystem:
    module, name = ref.split(":")
    return getattr(importlib.import_module(module), name)


def _two_mass_simulate(theta: FloatArray, x0: FloatArray, t: FloatArray) -> tuple[FloatArray, FloatArray]:
    r = simulate(MsdParameters.from_array(theta), x0, t)
    return r.trunk_specific_force_mps2, r.grf_per_kg


#: the two-mass model of :mod:`running_load.model.msd`
TWO_MASS = LtiSystem(
    DYNAMIC_PARAMETER_NAMES, STATE_NAMES, response_basis, equilibrium_state, _two_mass_simulate, MsdParameters.from_array,
    ref="running_load.model.fitting:TWO_MASS",
)


@dataclass(frozen=True)
class MsdBounds:
    """Bounds of the dynamic parameters (inclusive). Defaults span published running values.

    Attributes:
        lam: ``m1/m2``: 1 (equal masses) to 20 (a leg of 5 % of body mass).
        w1_sq: ``k1/m1`` (s^-2): 40-3000, body-mass-normalised leg stiffness of 3-230 kN/m at 75 kg.
        w2_sq: ``k2/m2`` (s^-2): 300-80000, the stiff heel pad and shoe under the leg's mass.
        zeta: ground damping ratio: 0.02-3.
    """

    lam: tuple[float, float] = (1.0, 20.0)
    w1_sq: tuple[float, float] = (40.0, 3000.0)
    w2_sq: tuple[float, float] = (300.0, 80000.0)
    zeta: tuple[float, float] = (0.02, 3.0)

    def __post_init__(self) -> None:
        for name in DYNAMIC_PARAMETER_NAMES:
            lo, hi = getattr(self, name)
            if not (np.isfinite(lo) and np.isfinite(hi)) or lo <= 0 or hi <= lo:
                raise SettingsError(f"bounds of {name} must be finite with 0 < low < high, got ({lo}, {hi})")

    def arrays(self) -> tuple[FloatArray, FloatArray]:
        """Lower and upper bounds as arrays in ``(lam, w1_sq, w2_sq, zeta)`` order."""
        lo = np.array([getattr(self, n)[0] for n in DYNAMIC_PARAMETER_NAMES], dtype=float)
        hi = np.array([getattr(self, n)[1] for n in DYNAMIC_PARAMETER_NAMES], dtype=float)
        return lo, hi


@dataclass(frozen=True)
class ConstraintWeights:
    """Weights of the constrained objective's physics terms (dimensionless, >= 0).

    The trunk term is the mean squared trunk-acceleration error in units of ``g^2``; against it:

    Attributes:
        impulse: weight of the relative impulse error ``(int GRF dt - M g T_step) / (M g T_step)``.
        edges: weight of the force at touch-down and at toe-off, in body weights.
        nonnegativity: weight of the RMS of the negative part of the force, in body weights, while
            the dynamic parameters are searched (a stiff weight there triples the iterations).
        nonnegativity_final: the same weight when, with the dynamic parameters fixed, the initial
            state is solved once more (a convex problem): this is what keeps the published force
            non-negative (worst stance on the shared data: about 0.01 BW below zero).
    """

    impulse: float = 3.0
    edges: float = 1.0
    nonnegativity: float = 3.0
    nonnegativity_final: float = 30.0

    def __post_init__(self) -> None:
        for name in ("impulse", "edges", "nonnegativity", "nonnegativity_final"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise SettingsError(f"constraint weight {name} must be finite and >= 0, got {value!r}")


@dataclass(frozen=True)
class ParameterPrior:
    """A weak log-normal prior on the dynamic parameters (MAP fit).

    The trunk signal alone does not identify the four dynamic parameters (many sets draw the
    same trunk curve with different forces: the paper's finding, and ours), so the fit adds
    ``weight * (ln theta - ln centre) / log_sd`` as residuals. The centre is taken from the
    literature, not from any data set here:

    Attributes:
        lam: ``m1/m2`` = 0.92/0.08 = 11.5 (foot and shank 8 % of body mass; Clark et al. 2017,
            J Exp Biol 220:247).
        w1_sq: 400 s^-2: vertical stiffness of about 25 kN/m at 70 kg (Morin et al. 2005).
        w2_sq: 10000 s^-2: an impact half-period of about 30 ms under the lower mass.
        zeta: 0.7: an impact that does not ring.
        log_sd: spread of each parameter in natural-log units (1.1 is a factor of 3).
        weight: strength against the trunk term (0 disables the prior).
    """

    lam: float = 11.5
    w1_sq: float = 400.0
    w2_sq: float = 10000.0
    zeta: float = 0.7
    log_sd: tuple[float, float, float, float] = (0.7, 1.1, 1.1, 1.1)
    weight: float = 0.1

    def __post_init__(self) -> None:
        for name in DYNAMIC_PARAMETER_NAMES:
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise SettingsError(f"prior centre {name} must be finite and > 0, got {value!r}")
        if len(self.log_sd) != 4 or not all(np.isfinite(v) and v > 0 for v in self.log_sd):
            raise SettingsError(f"prior log_sd must be four finite values > 0, got {self.log_sd!r}")
        if not (np.isfinite(self.weight) and self.weight >= 0):
            raise SettingsError(f"prior weight must be finite and >= 0, got {self.weight!r}")

    def log_centre(self) -> FloatArray:
        """``ln`` of the centre in ``(lam, w1_sq, w2_sq, zeta)`` order."""
        return np.log(np.array([getattr(self, n) for n in DYNAMIC_PARAMETER_NAMES], dtype=float))


@dataclass(frozen=True)
class MsdFitResult:
    """The outcome of one stance fit.

    Attributes:
        params: fitted dynamic parameters.
        initial_state: fitted ``(p1, v1, p2, v2)`` at touch-down (SI, positive downward).
        t_s: times from touch-down of the fit grid (s).
        grf_per_kg: model force on the fit grid (N/kg).
        trunk_model_mps2: model trunk specific force ``g - a1`` on the fit grid (m/s^2).
        trunk_measured_mps2: the filtered measured trunk specific force it was fitted to (m/s^2).
        trunk_rmse_mps2: RMS of the trunk residual (m/s^2).
        trunk_mse_mps2sq: mean squared trunk residual ((m/s^2)^2), the paper's figure.
        cost: final objective value (``0.5 * sum(residual^2)``).
        n_evaluations: residual evaluations in the local stage, all starts.
        success: whether the best start's optimiser reported convergence.
        message: the optimiser's message.
        used_impulse_term: whether the impulse balance entered the objective.
        fit_time_s: wall time of the fit (s), global and local stage.
        system: the model fitted.
    """

    params: Any
    initial_state: FloatArray
    t_s: FloatArray
    grf_per_kg: FloatArray
    trunk_model_mps2: FloatArray
    trunk_measured_mps2: FloatArray
    trunk_rmse_mps2: float
    trunk_mse_mps2sq: float
    cost: float
    n_evaluations: int
    success: bool
    message: str
    used_impulse_term: bool
    fit_time_s: float
    system: LtiSystem = TWO_MASS

    def grf_per_kg_at(self, t_from_touchdown_s: npt.ArrayLike) -> FloatArray:
        """Evaluate the fitted model's force (N/kg) at any times from touch-down."""
        t = np.asarray(t_from_touchdown_s, dtype=float).reshape(-1)
        return self.system.simulate(self.params.as_array(), self.initial_state, t)[1]

    def as_dict(self) -> dict[str, float]:
        """Fitted parameters by name (dynamic and initial state)."""
        out = {n: float(v) for n, v in zip(self.system.parameter_names, self.params.as_array())}
        out.update({n: float(v) for n, v in zip(self.system.state_names, self.initial_state)})
        return out


class _Problem:
    """The data of one fit, shared by the grid and local stages.

    Everything that does not depend on the dynamic parameters is computed once here: a residual
    evaluation then costs about twenty numpy calls (each costs 5-10 us on this machine).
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
        self.trunk_accel = trunk_accel  # measured a1 = g - f (m/s^2, downward)
        self.step_time_s = step_time_s
        self.constrained = constrained
        self.weights = weights
        self.prior = prior
        self.trunk_scale = 1.0 / (G * np.sqrt(self.n))
        # constraint rows R = W @ grf with targets r: impulse, force at touch-down and at toe-off
        impulse = constrained and step_time_s is not None and weights.impulse > 0
        edges = constrained and weights.edges > 0
        n_rows = int(impulse) + 2 * int(edges)
        # the rows filled in place (a list of rows and np.array: 10 us a fit of a 60 us set-up)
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
    ``numpy.linalg.lstsq`` cannot batch and cost 4x more here (measured, 60x4 rows). With the
    compiled kernels (:mod:`running_load.compiled`) the same arithmetic runs in
    :func:`~running_load.model.msd_kernels.residuals_from_modes` after the same eigen-decomposition;
    a parameter set whose modes are ill-conditioned takes this plain path (scipy's ``expm``).
    """
    if compiled.ENABLED and prob.system is TWO_MASS:  # the kernel knows the two-mass model's modes
        theta = np.exp(log_theta)
        mu, v, v_inv, ok = modes(theta, MODAL_COND_LIMIT)  # with msd.response_basis' conditioning test
        if ok:
            cons = prob.constraint_matrix if prob.constraint_matrix is not None else _NO_ROWS
            return residuals_from_modes(
                mu, v, v_inv, theta, log_theta, prob.t, prob.trunk_scale, cons, prob.rhs, prob.hinge_scale,
                prob.prior_centre, prob.prior_scale, prob.prior.weight > 0,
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


def _residuals_for_y(prob: _Problem, log_theta: FloatArray, a: FloatArray, grf: FloatArray, y: FloatArray) -> FloatArray:
    parts = [a @ y - prob.rhs]
    if prob.hinge_scale > 0:
        parts.append(prob.hinge_scale * np.minimum(G + grf @ y, 0.0))
    if prob.prior.weight > 0:
        parts.append((log_theta - prob.prior_centre) * prob.prior_scale)
    return np.concatenate(parts)


#: least_squares' wording of MINPACK's outcome (``info``), so that a fit's message does not change
_LM_OUTCOME = {
    1: (True, "`ftol` termination condition is satisfied."),
    2: (True, "`xtol` termination condition is satisfied."),
    3: (True, "Both `ftol` and `xtol` termination conditions are satisfied."),
    4: (True, "`gtol` termination condition is satisfied."),
    5: (False, "The maximum number of function evaluations is exceeded."),
}


#: MINPACK's ``lmder`` as ``scipy.optimize.leastsq`` calls it (private to scipy, pinned in requirements.txt);
#: None if a scipy without it is installed: then through ``leastsq``
_LMDER: Callable[..., Any] | None = getattr(getattr(scipy.optimize, "_minpack", None), "_lmder", None)


def minpack_lm(
    fun: Callable[[FloatArray], FloatArray],
    jac: Callable[[FloatArray], FloatArray],
    x0: FloatArray,
    max_nfev: int,
    ftol: float,
    xtol: float,
    gtol: float,
) -> scipy.optimize.OptimizeResult:
    """Run MINPACK's Levenberg-Marquardt (``lmder``) as ``least_squares(method="lm")`` does, through ``leastsq``.

    The same routine with the same arguments (``diag=None``, ``factor=100``, the Jacobian at
    the solution evaluated after it, as ``least_squares`` does), hence the same ``x``, cost and
    evaluations (checked on the shared stances); ``least_squares``' own wrapping of the
    callbacks cost about a quarter of a fit's local stage here (11.2 against 8.1 ms on 20
    stances, measured side by side). Returns ``x``, ``cost`` (0.5 |f|^2), ``success`` and
    ``message`` like ``least_squares``.

    Raises:
        ValueError: MINPACK refused the input (``info`` 0), as ``least_squares`` does.
    """
    if _LMDER is not None:
        # leastsq's own wrapping (input checks that call fun and jac once more, the covariance from
        # the final QR, the messages' formatting) cost 0.45 ms a call here, with two calls a fit:
        # measured 3296 evaluations / 595 calls, leastsq 1.41 s against lmder 1.15 s cumulative.
        # Its Fortran routine is called with leastsq's own arguments, so the iterates are the same.
        # a copy: lmder writes its iterates into the array it is given (the caller's y0 or u0)
        x, info, ier = _LMDER(
            fun, jac, np.array(x0, dtype=float).ravel(), (), 1, 0, ftol, xtol, gtol, max_nfev, 100.0, None
        )
    else:
        x, _cov, info, _msg, ier = scipy.optimize.leastsq(
            fun, x0, Dfun=jac, full_output=True, ftol=ftol, xtol=xtol, gtol=gtol, maxfev=max_nfev, factor=100.0
        )
    if ier not in _LM_OUTCOME:
        raise ValueError(f"MINPACK lmder refused the problem (info {ier})")
    jac(x)  # least_squares evaluates the Jacobian at its answer: the same evaluations are counted
    f = info["fvec"]
    success, message = _LM_OUTCOME[ier]
    return scipy.optimize.OptimizeResult(x=x, cost=0.5 * float(np.dot(f, f)), fun=f, success=success, message=message)


class _Objective:
    """``least_squares`` callbacks with a forward-difference Jacobian computed in the same batch.

    The parameters are searched as ``u`` with ``ln theta = ln lo + (ln hi - ln lo) sigmoid(u)``,
    so MINPACK's Levenberg-Marquardt (``method='lm'``) keeps the bounds exactly. ``trf`` with
    explicit bounds costs 2.2 ms of Python overhead per call before any evaluation (measured
    here on a trivial 4-parameter problem; ``lm`` 0.4 ms): more than the whole fit budget.

    Each call of ``fun(x)`` evaluates ``x`` and its four forward-difference neighbours in one
    batched basis evaluation and keeps the Jacobian for the ``jac(x)`` call that follows an
    accepted step. On this machine a numpy call costs 5-10 us, so one batch of five costs about
    1.5 single evaluations, where scipy's ``jac='2-point'`` costs five (measured: 3x fewer seconds
    per fit). The optimiser is MINPACK's ``lm`` either way; only the Jacobian is computed here.
    """

    _STEP = 1e-6

    def __init__(self, prob: _Problem, log_lo: FloatArray, log_hi: FloatArray) -> None:
        self.prob = prob
        self.log_lo = log_lo
        self.log_span = log_hi - log_lo
        self.n_evaluations = 0
        self._x: FloatArray | None = None
        self._r: FloatArray | None = None
        self._j: FloatArray | None = None

    def to_log_theta(self, u: FloatArray) -> FloatArray:
        """Unbounded ``u`` to bounded ``ln theta`` (logistic): bounds hold exactly for any ``u``."""
        return self.log_lo + self.log_span * scipy.special.expit(u)

    def to_u(self, log_theta: FloatArray) -> FloatArray:
        """Inverse of :meth:`to_log_theta` (``log_theta`` strictly inside the bounds)."""
        q = (log_theta - self.log_lo) / self.log_span
        return scipy.special.logit(q)

    def _evaluate(self, x: FloatArray) -> None:
        self._x = np.array(x, dtype=float)
        prob = self.prob
        if compiled.ENABLED and prob.system is TWO_MASS:
            cons = prob.constraint_matrix if prob.constraint_matrix is not None else _NO_ROWS
            ok, r, j = residuals_and_jacobian(
                self._x, self._STEP, self.log_lo, self.log_span, MODAL_COND_LIMIT, prob.t, prob.trunk_scale, cons,
                prob.rhs, prob.hinge_scale, prob.prior_centre, prob.prior_scale, prob.prior.weight > 0,
            )
            if ok:
                self._r, self._j = r, j
                self.n_evaluations += 5
                return
        self._r, self._j = self._plain_evaluation(self._x)
        self.n_evaluations += 5

    def _plain_evaluation(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Residuals and forward-difference Jacobian at ``x`` without the kernel's modes (scipy's ``expm`` where they fail)."""
        h = self._STEP * np.maximum(1.0, np.abs(x))
        xs = np.vstack([x, x + np.diag(h)])
        rs = _residuals_batch(self.to_log_theta(xs), self.prob)[0]
        return rs[0], ((rs[1:] - rs[0]) / h[:, None]).T

    def search(self, u0: FloatArray, max_nfev: int, tol: float) -> scipy.optimize.OptimizeResult:
        """:func:`minpack_lm` on :meth:`fun` and :meth:`jac` from ``u0`` in one compiled call (:func:`~running_load.model.lm_kernels.lm_search`).

        The same iterates, evaluations, ``info`` and cost as that call (``test/test_compiled.py``);
        an empty ``x`` where :func:`minpack_lm` raises ``ValueError``. A point whose batch of modes
        is ill-conditioned is evaluated here as the callbacks do (:meth:`_plain_evaluation`) and
        the search runs again with it (7 of the 319 shared stances, one to three such points;
        running the start on the callbacks instead cost 0.3-0.6 ms more than before this kernel).
        Raises what that evaluation raises (``LinAlgError``), as :func:`minpack_lm` would.
        Why: the Python callbacks around scipy's ``lmder`` were about a third of the local stage;
        measured figures at :func:`~running_load.model.lm_kernels.lm_search`.
        """
        prob = self.prob
        cons = prob.constraint_matrix if prob.constraint_matrix is not None else _NO_ROWS
        known_x, known_r, known_jac = _NO_POINTS[len(u0)], _NO_ROWS, _NO_JACOBIANS
        while True:
            ok, x, fvec, info, n_eval = lm_search(
                u0, max_nfev, tol, tol, tol, 100.0, self._STEP, self.log_lo, self.log_span, MODAL_COND_LIMIT, prob.t,
                prob.trunk_scale, cons, prob.rhs, prob.hinge_scale, prob.prior_centre, prob.prior_scale, prob.prior.weight > 0,
                known_x, known_r, known_jac,
            )
            if ok:
                break
            r, j = self._plain_evaluation(x)  # the point the kernel's modes could not take
            known_x = np.vstack([known_x, x[None, :]])
            known_r = np.vstack([known_r.reshape(-1, len(r)), r[None, :]])
            known_jac = np.concatenate([known_jac.reshape(-1, *j.shape), np.ascontiguousarray(j)[None]])
        self.n_evaluations += n_eval
        if info not in _LM_OUTCOME:
            return scipy.optimize.OptimizeResult(x=np.empty(0))
        success, message = _LM_OUTCOME[info]
        return scipy.optimize.OptimizeResult(x=x, cost=0.5 * float(np.dot(fvec, fvec)), fun=fvec, success=success, message=message)

    def _is_cached(self, x: FloatArray) -> bool:
        # the bytes, not np.array_equal (5 us a call, two calls per evaluation): a -0.0 for 0.0
        # only re-evaluates the same point
        return self._x is not None and x.tobytes() == self._x.tobytes()

    def fun(self, x: FloatArray) -> FloatArray:
        if not self._is_cached(x):
            self._evaluate(x)
        assert self._r is not None
        return self._r

    def jac(self, x: FloatArray) -> FloatArray:
        if not self._is_cached(x):
            self._evaluate(x)
        assert self._j is not None
        return self._j


def load_rare_paths(fitter: MsdFitter) -> None:
    """Run once what only a rare stance takes, before the first stance (a node's warm-up).

    A point of the search whose batch of modes is ill-conditioned is evaluated on the plain path
    (scipy's ``expm``; 7 of the 319 shared stances have one): its first call in a process cost
    about 0.5 ms more (the first such stance 3.8 against 3.3 ms after this), here rather than
    on a live step. Nothing to do on the plain path or for another system.
    """
    if not (compiled.ENABLED and fitter.system is TWO_MASS):
        return
    t = 0.004 * np.arange(40.0)
    prob = _Problem(t, 3.0 * np.sin(np.pi * t / t[-1]), 0.35, True, fitter.weights, fitter.prior)
    lo, hi = _bounds_arrays(fitter.bounds)
    _residuals_batch_plain(np.log(np.sqrt(lo * hi))[None, :], prob)


@functools.lru_cache(maxsize=8)
def _grid_bases(
    lo: tuple[float, ...], hi: tuple[float, ...], counts: tuple[int, ...], dt_s: float, n_max: int, system: LtiSystem = TWO_MASS
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Grid points (log) and their bases on ``k dt``, ``k < n_max``, with cumulative trunk Gram.

    Also the two bases as ``(G * S, n_max)`` rows (sample axis last, C order): a stance's
    products over its first ``n`` samples are then one BLAS call each (``rows[:, :n] @ x``).
    """
    axes = [
        np.log(l) + (np.arange(c) + 0.5) / c * (np.log(h) - np.log(l)) for l, h, c in zip(lo, hi, counts)
    ]
    log_grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(lo))
    t = dt_s * np.arange(n_max)
    trunk, grf = system.response_basis(np.exp(log_grid), t)
    # C order: the basis comes back as a strided view; the grid kernel's loops over it (now the
    # hinge's over the force basis) ran 1.6x slower strided (375 against 238 us a stance, measured
    # side by side before the products over the samples moved to BLAS)
    trunk, grf = np.ascontiguousarray(trunk), np.ascontiguousarray(grf)
    gram = np.cumsum(trunk[..., :, None] * trunk[..., None, :], axis=1)
    trunk_rows = np.ascontiguousarray(np.swapaxes(trunk, 1, 2)).reshape(-1, n_max)
    grf_rows = np.ascontiguousarray(np.swapaxes(grf, 1, 2)).reshape(-1, n_max)
    for a in (log_grid, trunk, grf, gram, trunk_rows, grf_rows):
        a.flags.writeable = False  # shared by every fit through the cache
    return log_grid, trunk, grf, gram, trunk_rows, grf_rows


@functools.lru_cache(maxsize=8)
def _bounds_arrays(bounds: MsdBounds) -> tuple[FloatArray, FloatArray]:
    """``bounds.arrays()`` once per (frozen) bounds: read-only arrays shared by the fits."""
    lo, hi = bounds.arrays()
    lo.flags.writeable = False
    hi.flags.writeable = False
    return lo, hi


@functools.lru_cache(maxsize=8)
def _log_bounds(bounds: MsdBounds) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """``ln`` of the bounds and the starts' clip limits (1e-6 of the span inside), once per (frozen) bounds.

    Shared by the fits and never written; writeable for the kernels, as :func:`_prior_arrays`.
    """
    lo, hi = _bounds_arrays(bounds)
    log_lo, log_hi = np.log(lo), np.log(hi)
    return log_lo, log_hi, log_lo + 1e-6 * (log_hi - log_lo), log_hi - 1e-6 * (log_hi - log_lo)


_PRIOR_COSTS: dict[tuple[int, ParameterPrior], tuple[FloatArray, FloatArray]] = {}


def _grid_prior_cost(log_grid: FloatArray, prior: ParameterPrior) -> FloatArray:
    """The prior's cost at every grid point (the plain path's arithmetic), kept with the cached grid."""
    key = (id(log_grid), prior)
    hit = _PRIOR_COSTS.get(key)
    if hit is None or hit[0] is not log_grid:  # the id of a grid since freed may be reused
        if len(_PRIOR_COSTS) > 16:
            _PRIOR_COSTS.clear()
        scale = prior.weight / np.asarray(prior.log_sd, dtype=float)
        hit = (log_grid, np.sum(((log_grid - prior.log_centre()) * scale) ** 2, axis=1))
        _PRIOR_COSTS[key] = hit
    return hit[1]


@dataclass
class MsdFitter:
    """Fits the two-mass model to prepared stances: the settings at construction, one stance per :meth:`fit`.

    Attributes:
        objective: ``"constrained"`` (default) or ``"seed"`` (the paper's).
        bounds: bounds of the dynamic parameters.
        weights: physics weights of the constrained objective.
        prior: weak prior on the dynamic parameters (both objectives; ``weight=0`` for none).
        grid_counts: grid points per dynamic parameter in the global stage.
        n_starts: distinct grid points refined by the local stage.
        max_nfev: evaluation budget per local start (scipy's ``max_nfev``; each evaluation is one
            batch with its Jacobian). 12 bounds the slowest fits (p95 10 ms against 22 ms with
            40, the 334 shared stances) at the same median stance RMSE (0.187 BW; mean +0.0005 BW).
        tolerance: ``ftol``, ``xtol`` and ``gtol`` of the local stage (the force needs no more).
        max_contact_s: longest contact the cached grid covers (longer ones get fresh bases).
        fixed_dynamics: take the dynamic parameters as the prior's centre (a per-athlete
            calibration) and fit only the initial state: a linear problem, no grid and no search.
        system: the model fitted (the two-mass one; ``bounds`` and ``prior`` must name its
            parameters, ``grid_counts`` hold one count per parameter).
    """

    objective: str = "constrained"
    bounds: MsdBounds = field(default_factory=MsdBounds)
    weights: ConstraintWeights = field(default_factory=ConstraintWeights)
    prior: ParameterPrior = field(default_factory=ParameterPrior)
    grid_counts: tuple[int, int, int, int] = (3, 4, 5, 3)
    n_starts: int = 1
    max_nfev: int = 12
    tolerance: float = 1e-4
    max_contact_s: float = 0.5
    fixed_dynamics: bool = False
    system: LtiSystem = TWO_MASS

    def __post_init__(self) -> None:
        if self.objective not in OBJECTIVES:
            raise SettingsError(f"objective must be one of {OBJECTIVES}, got {self.objective!r}")
        n_par = len(self.system.parameter_names)
        if len(self.grid_counts) != n_par or any(int(c) < 1 for c in self.grid_counts):
            raise SettingsError(f"grid_counts must be {n_par} integers >= 1, got {self.grid_counts!r}")
        if int(self.n_starts) < 1:
            raise SettingsError(f"n_starts must be >= 1, got {self.n_starts!r}")
        if int(self.max_nfev) < 4:
            raise SettingsError(f"max_nfev must be >= 4, got {self.max_nfev!r}")

    def _global_stage(self, prob: _Problem, dt_s: float) -> FloatArray:
        """Score the grid; return the log-parameters of the best ``n_starts`` points."""
        lo, hi = _bounds_arrays(self.bounds)
        n_max = math.ceil(self.max_contact_s / dt_s) + 2
        n = prob.n
        if n > n_max:
            # a longer contact: the bases on 64 more samples at a time, so that the cache holds a
            # few lengths, not one per contact (each new one rebuilt the grid's bases: ~10 ms,
            # the 3 slowest of the 319 shared stances; the bases at k dt do not depend on n_max)
            n_max += 64 * int(np.ceil((n - n_max) / 64))
        log_grid, trunk_all, grf_all, gram_all, trunk_rows, grf_rows = _grid_bases(
            tuple(lo), tuple(hi), tuple(int(c) for c in self.grid_counts), float(dt_s), n_max, self.system
        )
        # the grid treats the last (toe-off) point as k = n-1: at most one grid step off
        if compiled.ENABLED:
            cons_w = prob.constraint_matrix if prob.constraint_matrix is not None else _NO_ROWS
            # the prior's cost: the same figures as the plain path's, once per grid and prior
            prior_cost = _grid_prior_cost(log_grid, prob.prior) if prob.prior.weight > 0 else np.zeros(len(log_grid))
            n_grid, n_state = len(log_grid), trunk_all.shape[2]
            atb_all = (trunk_rows[:, :n] @ prob.trunk_accel).reshape(n_grid, n_state)
            rows_all = _NO_GRID_ROWS
            if len(cons_w):
                rows = np.empty((len(grf_rows), len(cons_w)))
                for r, k in enumerate(prob.constraint_sample):
                    if k >= 0:
                        # the edge rows weigh one sample: a column, not a product over the stance
                        # (the product of one term, w[k] grf[k], as the matmul of that column gave,
                        # bit for bit; without the search for the non-zeros: the stage 117 -> 108 us)
                        np.multiply(grf_rows[:, k], cons_w[r, k], out=rows[:, r])
                    elif n > 8:
                        # the impulse row: trapezoid weights, none zero on increasing stamps
                        rows[:, r] = grf_rows[:, :n] @ cons_w[r]
                    else:  # a few samples: the product over the non-zeros, as before
                        nz = np.flatnonzero(cons_w[r])
                        rows[:, r] = grf_rows[:, nz] @ cons_w[r, nz]
                rows_all = rows.reshape(n_grid, n_state, -1)
            cost = grid_costs(
                atb_all, rows_all, grf_all, gram_all, n, prob.trunk_accel, prob.constraint_targets, prob.hinge_scale,
                prior_cost, int(self.n_starts),
            )
            return log_grid[best_points(cost, prior_cost, prob.prior.weight > 0, int(self.n_starts))]
        trunk = trunk_all[:, :n]
        grf = grf_all[:, :n]
        scale2 = 1.0 / (G * G * n)
        ata = gram_all[:, n - 1] * scale2
        atb = (np.swapaxes(trunk, 1, 2) @ prob.trunk_accel) * scale2
        btb = float(prob.trunk_accel @ prob.trunk_accel) * scale2
        cons = _constraint_rows(prob, grf)
        if cons is not None:
            rows, targets = cons
            rows_t = np.swapaxes(rows, 1, 2)
            ata = ata + rows_t @ rows
            atb = atb + rows_t @ targets
            btb = btb + float(targets @ targets)
        ata[:, range(prob.n_state), range(prob.n_state)] *= 1.0 + 1e-12
        y = np.linalg.solve(ata, atb[:, :, None])[:, :, 0]
        cost = np.sum(y * (ata @ y[:, :, None])[:, :, 0], axis=1) - 2.0 * np.sum(y * atb, axis=1) + btb
        if prob.hinge_scale > 0:
            cost = cost + np.sum(_hinge(prob, grf, y) ** 2, axis=1)
        if prob.prior.weight > 0:
            cost = cost + np.sum(((log_grid - prob.prior_centre) * prob.prior_scale) ** 2, axis=1)
        cost = np.where(np.isfinite(cost), cost, np.inf)
        order = np.argsort(cost)
        return log_grid[order[: int(self.n_starts)]]

    def fit(self, prepared: PreparedStance, step_time_s: float | None = None) -> MsdFitResult:
        """Fit one prepared stance.

        Args:
            prepared: the stance on its uniform grid (see :func:`running_load.signal.stance.prepare_stance`).
            step_time_s: touch-down to next touch-down (s) for the impulse balance, or None.

        Returns:
            The fit result.

        Raises:
            SettingsError: ``step_time_s`` is given but not longer than the contact.
            FitError: no start produced a finite fit.
        """
        start = time.perf_counter()
        if step_time_s is not None and not (np.isfinite(step_time_s) and step_time_s > prepared.contact_time_s):
            raise SettingsError(
                f"step_time_s={step_time_s!r} must be finite and longer than the contact "
                f"({prepared.contact_time_s:.4f} s)"
            )
        prob = _Problem(
            t=prepared.t_s,
            trunk_accel=G - prepared.f_vertical_mps2,
            step_time_s=step_time_s,
            constrained=self.objective == "constrained",
            weights=self.weights,
            prior=self.prior,
            system=self.system,
        )
        log_lo, log_hi, clip_lo, clip_hi = _log_bounds(self.bounds)
        best: scipy.optimize.OptimizeResult | None = None
        objective = _Objective(prob, log_lo, log_hi)
        if self.fixed_dynamics:
            return self._finish(prepared, prob, prob.prior_centre, True, "fixed dynamics", 0, start)
        fused = compiled.ENABLED and prob.system is TWO_MASS
        for x0 in self._global_stage(prob, prepared.dt_s):
            u0 = objective.to_u(np.clip(x0, clip_lo, clip_hi))
            try:
                if fused:
                    sol = objective.search(u0, int(self.max_nfev), self.tolerance)
                else:
                    sol = minpack_lm(objective.fun, objective.jac, u0, int(self.max_nfev), self.tolerance, self.tolerance, self.tolerance)
            except (ValueError, np.linalg.LinAlgError):
                continue
            if not sol.x.size:
                continue  # MINPACK's info outside 1-5: what minpack_lm raises ValueError for
            if np.isfinite(sol.cost) and (best is None or sol.cost < best.cost):
                best = sol
        n_eval = objective.n_evaluations
        if best is None:
            raise FitError(f"no start of the {self.objective} fit produced a finite cost")
        return self._finish(
            prepared, prob, objective.to_log_theta(best.x), bool(best.success), str(best.message), n_eval, start
        )

    def _finish(
        self,
        prepared: PreparedStance,
        prob: _Problem,
        log_theta: FloatArray,
        success: bool,
        message: str,
        n_eval: int,
        start: float,
    ) -> MsdFitResult:
        """Solve the initial state at the chosen dynamics and build the result (:func:`final_state` where the kernel applies)."""
        system = self.system
        if compiled.ENABLED and system is TWO_MASS:
            theta_1 = np.exp(log_theta[None, :])
            mu, v, v_inv, ok = modes(theta_1, MODAL_COND_LIMIT)
            if ok:
                # the initial state, the final re-solve and the curves in one kernel: _finish_staged's steps
                cons = prob.constraint_matrix if prob.constraint_matrix is not None else _NO_ROWS
                x0_state, trunk_sf, grf_per_kg, mse, cost, info = final_state(
                    mu, v, v_inv, theta_1, log_theta[None, :], prob.t, prob.trunk_scale, cons, prob.rhs, prob.hinge_scale,
                    prob.prior_centre, prob.prior_scale, prob.prior.weight > 0, prob.constrained,
                    prob.weights.nonnegativity_final / (G * np.sqrt(prob.n)), prepared.f_vertical_mps2,
                )
                if info != -1 and info not in _LM_OUTCOME:
                    raise ValueError(f"MINPACK lmder refused the problem (info {info})")
                th = theta_1[0]
                params = MsdParameters(float(th[0]), float(th[1]), float(th[2]), float(th[3]))
                return self._result(prepared, prob, params, x0_state, trunk_sf, grf_per_kg, float(mse), float(cost), success, message, n_eval, start)
        return self._finish_staged(prepared, prob, log_theta, success, message, n_eval, start)

    def _finish_staged(
        self,
        prepared: PreparedStance,
        prob: _Problem,
        log_theta: FloatArray,
        success: bool,
        message: str,
        n_eval: int,
        start: float,
    ) -> MsdFitResult:
        """:meth:`_finish` step by step: the plain path, and the compiled one where the modes are ill-conditioned (or for another system)."""
        system = self.system
        fast = compiled.ENABLED and system is TWO_MASS
        r_all, y_all = _residuals_batch(log_theta[None, :], prob)
        basis = _one_basis(prob, log_theta) if fast else None
        res, y = r_all[0], y_all[0]
        if prob.constrained:
            y, res = _final_initial_state(prob, log_theta, y, basis)
        theta = np.exp(log_theta)
        x0_state = y + system.equilibrium_state(theta)
        if basis is not None:
            # the exact response from the basis the fit used: simulate()'s eig, SVD and solve again
            # gave the same curves to rounding for 0.2 ms a fit of numpy overhead
            trunk_sf, grf_per_kg = G - basis[0] @ y, G + basis[1] @ y
        else:
            trunk_sf, grf_per_kg = system.simulate(theta, x0_state, prob.t)
        trunk_res = trunk_sf - prepared.f_vertical_mps2
        mse = float(np.mean(trunk_res**2))
        return self._result(
            prepared, prob, system.make_params(theta), x0_state, trunk_sf, grf_per_kg, mse, float(0.5 * res @ res), success, message, n_eval, start
        )

    def _result(
        self,
        prepared: PreparedStance,
        prob: _Problem,
        params: Any,
        x0_state: FloatArray,
        trunk_sf: FloatArray,
        grf_per_kg: FloatArray,
        mse: float,
        cost: float,
        success: bool,
        message: str,
        n_eval: int,
        start: float,
    ) -> MsdFitResult:
        """The fit's result from its pieces; its time runs from ``start`` to now."""
        return MsdFitResult(
            params=params,
            initial_state=x0_state,
            t_s=prob.t,
            grf_per_kg=grf_per_kg,
            trunk_model_mps2=trunk_sf,
            trunk_measured_mps2=prepared.f_vertical_mps2,
            trunk_rmse_mps2=float(np.sqrt(mse)),
            trunk_mse_mps2sq=mse,
            cost=cost,
            n_evaluations=n_eval,
            success=success,
            message=message,
            used_impulse_term=prob.constrained and prob.step_time_s is not None and self.weights.impulse > 0,
            fit_time_s=time.perf_counter() - start,
            system=self.system,
        )
