"""The per-step fitter: the grid's global stage, the local search from its best points, the result."""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.optimize
import scipy.special

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.errors import FitError, SettingsError
from running_load import compiled
from running_load.model.msd import (
    MODAL_COND_LIMIT,
    MsdParameters,
)
from running_load.model.lm_kernels import final_state
from running_load.model.msd_kernels import (
    best_points,
    grid_costs,
    modes,
)
from running_load.signal.stance import PreparedStance
from running_load.signal.filters import FloatArray
from running_load.model.fitting.minpack import _LM_OUTCOME, minpack_lm
from running_load.model.fitting.problem import (
    _NO_GRID_ROWS,
    _NO_ROWS,
    _Problem,
    _constraint_rows,
    _final_initial_state,
    _hinge,
    _one_basis,
    _residuals_batch,
    _residuals_batch_plain,
)
from running_load.model.fitting.search import _Objective
from running_load.model.fitting.settings import (
    OBJECTIVES,
    TWO_MASS,
    ConstraintWeights,
    LtiSystem,
    MsdBounds,
    MsdFitResult,
    ParameterPrior,
    _bounds_arrays,
    _log_bounds,
)


@functools.lru_cache(maxsize=8)
def _grid_bases(
    lo: tuple[float, ...],
    hi: tuple[float, ...],
    counts: tuple[int, ...],
    dt_s: float,
    n_max: int,
    system: LtiSystem = TWO_MASS,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Grid points (log) and their bases on ``k dt``, ``k < n_max``, with cumulative trunk Gram.

    Also the two bases as ``(G * S, n_max)`` rows (sample axis last, C order): a stance's
    products over its first ``n`` samples are then one BLAS call each (``rows[:, :n] @ x``).
    """
    axes = [np.log(l) + (np.arange(c) + 0.5) / c * (np.log(h) - np.log(l)) for l, h, c in zip(lo, hi, counts)]
    log_grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(lo))
    t = dt_s * np.arange(n_max)
    trunk, grf = system.response_basis(np.exp(log_grid), t)
    # C order: the basis comes back as a strided view, and the grid kernel's loops over it (the
    # hinge's over the force basis) run faster on contiguous rows
    trunk, grf = np.ascontiguousarray(trunk), np.ascontiguousarray(grf)
    gram = np.cumsum(trunk[..., :, None] * trunk[..., None, :], axis=1)
    trunk_rows = np.ascontiguousarray(np.swapaxes(trunk, 1, 2)).reshape(-1, n_max)
    grf_rows = np.ascontiguousarray(np.swapaxes(grf, 1, 2)).reshape(-1, n_max)
    for a in (log_grid, trunk, grf, gram, trunk_rows, grf_rows):
        a.flags.writeable = False  # shared by every fit through the cache
    return log_grid, trunk, grf, gram, trunk_rows, grf_rows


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
            batch with its Jacobian). The default 12 bounds the slowest fits without losing
            accuracy against a larger budget (the validation's ``40 evaluations`` row compares).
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
            # few lengths, not one per contact (each new length rebuilds the grid's bases, a slow
            # step; the bases at k dt do not depend on n_max)
            n_max += 64 * int(np.ceil((n - n_max) / 64))
        log_grid, trunk_all, grf_all, gram_all, trunk_rows, grf_rows = _grid_bases(
            tuple(lo), tuple(hi), tuple(int(c) for c in self.grid_counts), float(dt_s), n_max, self.system
        )
        # the grid treats the last (toe-off) point as k = n-1: at most one grid step off
        if compiled.ENABLED:
            cons_w = prob.constraint_matrix if prob.constraint_matrix is not None else _NO_ROWS
            # the prior's cost: the same values as the plain path's, once per grid and prior
            prior_cost = _grid_prior_cost(log_grid, prob.prior) if prob.prior.weight > 0 else np.zeros(len(log_grid))
            n_grid, n_state = len(log_grid), trunk_all.shape[2]
            atb_all = (trunk_rows[:, :n] @ prob.trunk_accel).reshape(n_grid, n_state)
            rows_all = _NO_GRID_ROWS
            if len(cons_w):
                rows = np.empty((len(grf_rows), len(cons_w)))
                for r, k in enumerate(prob.constraint_sample):
                    if k >= 0:
                        # the edge rows weigh one sample: a column, not a product over the stance
                        # (the product of one term, w[k] grf[k], is what the matmul of that column
                        # gives, bit for bit, without searching for the non-zeros)
                        np.multiply(grf_rows[:, k], cons_w[r, k], out=rows[:, r])
                    elif n > 8:
                        # the impulse row: trapezoid weights, none zero on increasing stamps
                        rows[:, r] = grf_rows[:, :n] @ cons_w[r]
                    else:  # a few samples: the product over the non-zeros only
                        nz = np.flatnonzero(cons_w[r])
                        rows[:, r] = grf_rows[:, nz] @ cons_w[r, nz]
                rows_all = rows.reshape(n_grid, n_state, -1)
            cost = grid_costs(
                atb_all,
                rows_all,
                grf_all,
                gram_all,
                n,
                prob.trunk_accel,
                prob.constraint_targets,
                prob.hinge_scale,
                prior_cost,
                int(self.n_starts),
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
                    sol = minpack_lm(
                        objective.fun,
                        objective.jac,
                        u0,
                        int(self.max_nfev),
                        self.tolerance,
                        self.tolerance,
                        self.tolerance,
                    )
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
        """Solve the initial state at the chosen dynamics and build the result.

        In one call of :func:`final_state` where the kernel applies, else :meth:`_finish_staged`.
        """
        system = self.system
        if compiled.ENABLED and system is TWO_MASS:
            theta_1 = np.exp(log_theta[None, :])
            mu, v, v_inv, ok = modes(theta_1, MODAL_COND_LIMIT)
            if ok:
                # the initial state, the final re-solve and the curves in one kernel: _finish_staged's steps
                cons = prob.constraint_matrix if prob.constraint_matrix is not None else _NO_ROWS
                x0_state, trunk_sf, grf_per_kg, mse, cost, info = final_state(
                    mu,
                    v,
                    v_inv,
                    theta_1,
                    log_theta[None, :],
                    prob.t,
                    prob.trunk_scale,
                    cons,
                    prob.rhs,
                    prob.hinge_scale,
                    prob.prior_centre,
                    prob.prior_scale,
                    prob.prior.weight > 0,
                    prob.constrained,
                    prob.weights.nonnegativity_final / (G * np.sqrt(prob.n)),
                    prepared.f_vertical_mps2,
                )
                if info != -1 and info not in _LM_OUTCOME:
                    raise ValueError(f"MINPACK lmder refused the problem (info {info})")
                th = theta_1[0]
                params = MsdParameters(float(th[0]), float(th[1]), float(th[2]), float(th[3]))
                return self._result(
                    prepared,
                    prob,
                    params,
                    x0_state,
                    trunk_sf,
                    grf_per_kg,
                    float(mse),
                    float(cost),
                    success,
                    message,
                    n_eval,
                    start,
                )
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
        """:meth:`_finish` step by step.

        The plain path, and the compiled one where the modes are ill-conditioned (or for another
        system).
        """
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
            # would give the same curves to rounding, at the cost of numpy's per-call overhead
            trunk_sf, grf_per_kg = G - basis[0] @ y, G + basis[1] @ y
        else:
            trunk_sf, grf_per_kg = system.simulate(theta, x0_state, prob.t)
        trunk_res = trunk_sf - prepared.f_vertical_mps2
        mse = float(np.mean(trunk_res**2))
        return self._result(
            prepared,
            prob,
            system.make_params(theta),
            x0_state,
            trunk_sf,
            grf_per_kg,
            mse,
            float(0.5 * res @ res),
            success,
            message,
            n_eval,
            start,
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


def load_rare_paths(fitter: MsdFitter) -> None:
    """Run once what only a rare stance takes, before the first stance (a node's warm-up).

    A point of the search whose batch of modes is ill-conditioned is evaluated on the plain path
    (scipy's ``expm``; a few stances have one): its first call in a process is slower than the
    next, so that cost is paid here rather than on a live step. Nothing to do on the plain path
    or for another system.
    """
    if not (compiled.ENABLED and fitter.system is TWO_MASS):
        return
    t = 0.004 * np.arange(40.0)
    prob = _Problem(t, 3.0 * np.sin(np.pi * t / t[-1]), 0.35, True, fitter.weights, fitter.prior)
    lo, hi = _bounds_arrays(fitter.bounds)
    _residuals_batch_plain(np.log(np.sqrt(lo * hi))[None, :], prob)
