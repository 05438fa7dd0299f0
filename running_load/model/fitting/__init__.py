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
* Local stage: MINPACK Levenberg-Marquardt (:func:`.minpack.minpack_lm`, as ``least_squares(method="lm")``; the bounds
  kept exactly by a logistic transform, see :class:`.search._Objective`) refines the best ``n_starts``
  grid points; the lowest cost wins. With the compiled kernels the same ``lmder`` runs ported to
  numba with its evaluations in one call (:mod:`running_load.model.lm_kernels`, the same steps).

Objectives (``objective``):

* ``seed``: the paper's, the squared error of the trunk acceleration only.
* ``constrained`` (default): adds what the paper left out, as weighted residuals. Over a step of
  steady running the stance impulse balances body weight, ``int GRF dt = M g T_step``; the force is
  zero at touch-down and at toe-off; it is never negative. Without a known step time (the first
  step of a bout) the impulse term is dropped and the stance is flagged.
"""

from running_load.model.fitting.fitter import MsdFitter, load_rare_paths
from running_load.model.fitting.minpack import minpack_lm
from running_load.model.fitting.settings import (
    OBJECTIVES,
    TWO_MASS,
    ConstraintWeights,
    LtiSystem,
    MsdBounds,
    MsdFitResult,
    ParameterPrior,
)

__all__ = [
    "OBJECTIVES",
    "TWO_MASS",
    "ConstraintWeights",
    "LtiSystem",
    "MsdBounds",
    "MsdFitResult",
    "MsdFitter",
    "ParameterPrior",
    "load_rare_paths",
    "minpack_lm",
]
