"""The fit's settings and result: the system fitted, the bounds, the constraint weights, the prior."""

from __future__ import annotations

import functools

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from running_load.errors import SettingsError
from running_load.model.msd import (
    DYNAMIC_PARAMETER_NAMES,
    STATE_NAMES,
    MsdParameters,
    equilibrium_state,
    response_basis,
    simulate,
)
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
    DYNAMIC_PARAMETER_NAMES,
    STATE_NAMES,
    response_basis,
    equilibrium_state,
    _two_mass_simulate,
    MsdParameters.from_array,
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
            the dynamic parameters are searched (a stiff weight there multiplies the iterations).
        nonnegativity_final: the same weight when, with the dynamic parameters fixed, the initial
            state is solved once more (a convex problem): this is what keeps the published force
            non-negative.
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
        trunk_measured_mps2: the filtered trunk specific force from the IMU that the fit matches (m/s^2).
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
