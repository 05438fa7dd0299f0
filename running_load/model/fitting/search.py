"""The local search: MINPACK's Levenberg-Marquardt over the dynamic parameters, bounds by a logistic transform."""

from __future__ import annotations


import numpy as np
import scipy.optimize
import scipy.special

from running_load import compiled
from running_load.model.msd import (
    MODAL_COND_LIMIT,
)
from running_load.model.lm_kernels import lm_search
from running_load.model.msd_kernels import (
    residuals_and_jacobian,
)
from running_load.signal.filters import FloatArray
from running_load.model.fitting.settings import TWO_MASS
from running_load.model.fitting.problem import _NO_JACOBIANS, _NO_POINTS, _NO_ROWS, _Problem, _residuals_batch
from running_load.model.fitting.minpack import _LM_OUTCOME


class _Objective:
    """``least_squares`` callbacks with a forward-difference Jacobian computed in the same batch.

    The parameters are searched as ``u`` with ``ln theta = ln lo + (ln hi - ln lo) sigmoid(u)``,
    so MINPACK's Levenberg-Marquardt (``method='lm'``) keeps the bounds exactly. ``trf`` with
    explicit bounds has more Python overhead per call, before any evaluation, than the whole fit
    budget; ``lm`` has little.

    Each call of ``fun(x)`` evaluates ``x`` and its four forward-difference neighbours in one
    batched basis evaluation and keeps the Jacobian for the ``jac(x)`` call that follows an
    accepted step. numpy's per-call overhead dominates on arrays this small, so one batch of five
    costs little more than a single evaluation, where scipy's ``jac='2-point'`` costs five
    evaluations. The optimiser is MINPACK's ``lm`` either way; only the Jacobian is computed here.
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
                self._x,
                self._STEP,
                self.log_lo,
                self.log_span,
                MODAL_COND_LIMIT,
                prob.t,
                prob.trunk_scale,
                cons,
                prob.rhs,
                prob.hinge_scale,
                prob.prior_centre,
                prob.prior_scale,
                prob.prior.weight > 0,
            )
            if ok:
                self._r, self._j = r, j
                self.n_evaluations += 5
                return
        self._r, self._j = self._plain_evaluation(self._x)
        self.n_evaluations += 5

    def _plain_evaluation(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Residuals and forward-difference Jacobian at ``x`` without the kernel's modes.

        Scipy's ``expm`` is used where those modes fail.
        """
        h = self._STEP * np.maximum(1.0, np.abs(x))
        xs = np.vstack([x, x + np.diag(h)])
        rs = _residuals_batch(self.to_log_theta(xs), self.prob)[0]
        return rs[0], ((rs[1:] - rs[0]) / h[:, None]).T

    def search(self, u0: FloatArray, max_nfev: int, tol: float) -> scipy.optimize.OptimizeResult:
        """:func:`minpack_lm` on :meth:`fun` and :meth:`jac` from ``u0`` in one compiled call.

        The call is :func:`~running_load.model.lm_kernels.lm_search`: the same iterates,
        evaluations, ``info`` and cost as :func:`minpack_lm` (``test/test_compiled.py``); an empty
        ``x`` where :func:`minpack_lm` raises ``ValueError``. A point whose batch of modes is
        ill-conditioned is evaluated here as the callbacks do (:meth:`_plain_evaluation`) and the
        search runs again with it (rare, and cheaper than running the whole start on the
        callbacks). Raises what that evaluation raises (``LinAlgError``), as :func:`minpack_lm`
        would. Why: the Python callbacks around scipy's ``lmder`` are a large share of the local
        stage.
        """
        prob = self.prob
        cons = prob.constraint_matrix if prob.constraint_matrix is not None else _NO_ROWS
        known_x, known_r, known_jac = _NO_POINTS[len(u0)], _NO_ROWS, _NO_JACOBIANS
        while True:
            ok, x, fvec, info, n_eval = lm_search(
                u0,
                max_nfev,
                tol,
                tol,
                tol,
                100.0,
                self._STEP,
                self.log_lo,
                self.log_span,
                MODAL_COND_LIMIT,
                prob.t,
                prob.trunk_scale,
                cons,
                prob.rhs,
                prob.hinge_scale,
                prob.prior_centre,
                prob.prior_scale,
                prob.prior.weight > 0,
                known_x,
                known_r,
                known_jac,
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
        return scipy.optimize.OptimizeResult(
            x=x, cost=0.5 * float(np.dot(fvec, fvec)), fun=fvec, success=success, message=message
        )

    def _is_cached(self, x: FloatArray) -> bool:
        # the bytes, not np.array_equal (its per-call overhead, twice per evaluation): a -0.0 for
        # 0.0 only re-evaluates the same point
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
