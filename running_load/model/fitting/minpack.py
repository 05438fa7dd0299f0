"""scipy's MINPACK ``lmder`` called as ``scipy.optimize.leastsq`` calls it, without its wrapping."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import scipy.optimize
import scipy.special

from running_load.signal.filters import FloatArray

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
    evaluations (checked on the shared stances). Why not ``least_squares`` itself: its own
    wrapping of the callbacks is a sizeable share of a fit's local stage. Returns ``x``,
    ``cost`` (0.5 |f|^2), ``success`` and ``message`` like ``least_squares``.

    Raises:
        ValueError: MINPACK refused the input (``info`` 0), as ``least_squares`` does.
    """
    if _LMDER is not None:
        # leastsq's own wrapping (input checks that call fun and jac once more, the covariance from
        # the final QR, the messages' formatting) is overhead on each of a fit's calls; its Fortran
        # routine is called here with leastsq's own arguments, so the iterates are the same.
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
