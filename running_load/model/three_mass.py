"""``three_mass``: the trunk as its own mass on its own spring above the two-mass model.

The MSD paper's way on ("an additional spring-mass system to better present the trunk"): the
sensor's trunk ``m0`` rides on a spring ``k0`` on the upper mass ``m1`` of the two-mass model
(:mod:`running_load.model.msd`), which rides on ``k1`` on the lower mass ``m2`` (the stance leg),
which touches the ground through ``k2`` and ``c2``. Positions positive downward, zero at the
springs' touch-down lengths, ``t = 0`` at touch-down. Newton for each mass::

    m0 a0 = m0 g - k0 (p0 - p1)
    m1 a1 = m1 g + k0 (p0 - p1) - k1 (p1 - p2)
    m2 a2 = m2 g + k1 (p1 - p2) - k2 p2 - c2 v2

and per unit mass, with ``w0^2 = k0/m0``, ``lam0 = m0/m1`` and the two-mass model's
``w1^2 = k1/m1``, ``w2^2 = k2/m2``, ``2 zeta w2 = c2/m2``, ``lam = m1/m2``::

    a0 = -w0^2 (p0 - p1) + g
    a1 = -w1^2 (p1 - p2) + lam0 w0^2 (p0 - p1) + g
    a2 = -w2^2 p2 + lam w1^2 (p1 - p2) - 2 zeta w2 v2 + g
    GRF = M w2 / (1 + lam (1 + lam0)) (w2 p2 + 2 zeta w2 v2)

The force of a shared spring enters the mass below it scaled by the mass ratio (``k0/m1 =
lam0 w0^2``), as in the two-mass model, and ``m2 = M / (1 + lam (1 + lam0))`` since
``m1 = lam m2`` and ``m0 = lam0 m1``. So momentum balances exactly: ``GRF = sum m_i (g - a_i)``
(the spring forces cancel pairwise), which a test checks. With ``k0`` rigid (``w0 -> inf``) the
trunk and the upper mass move as one, and the model is the two-mass model with
``lam' = (m0 + m1) / m2 = lam (1 + lam0)``. The accelerometer is on ``m0``: ``a0 = g - f_vertical``.

Static equilibrium (every spring carrying the weight above it): ``p0 - p1 = g / w0^2``,
``p1 - p2 = g (1 + lam0) / w1^2``, ``p2 = g (1 + lam (1 + lam0)) / w2^2``.

The system is linear and time-invariant, ``x' = A x + b g`` with ``x = (p0, v0, p1, v1, p2, v2)``,
and is simulated exactly in modal form (``scipy.linalg.expm`` where the eigenvectors are
ill-conditioned), then fitted by :class:`running_load.model.fitting.MsdFitter` with this module's
:data:`THREE_MASS_SYSTEM`: variable projection of the six initial conditions, the grid, MINPACK
Levenberg-Marquardt and the same physics constraints (impulse balance, zero force at the edges,
no negative force) and a weak log-normal prior.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
import scipy.linalg

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.errors import SettingsError
from running_load.model.base import (
    PREPROCESSING_KEYS,
    PREPROCESSING_PARAMS,
    ModelEntry,
    Preprocessing,
    StepEstimate,
    Variant,
)
from running_load.model.base import ContactEvaluator, flags_for, preprocessing_settings
from running_load.model.fitting import ConstraintWeights, LtiSystem, MsdFitter
from running_load.parameters import ParamSpec
from running_load.signal.filters import FloatArray
from running_load.signal.stance import Stance, StanceFlag

#: the dynamic parameters: the two-mass model's four, then the trunk's mass ratio and spring
PARAMETER_NAMES: tuple[str, ...] = ("lam", "w1_sq", "w2_sq", "zeta", "lam0", "w0_sq")
STATE_NAMES: tuple[str, ...] = ("p0_m", "v0_mps", "p1_m", "v1_mps", "p2_m", "v2_mps")
_MODAL_COND_LIMIT = 1e8


def state_matrix(theta: npt.ArrayLike) -> FloatArray:
    """``A`` for ``theta = (lam, w1_sq, w2_sq, zeta, lam0, w0_sq)``, batched: shape ``(..., 6, 6)``."""
    th = np.asarray(theta, dtype=float)
    lam, w1, w2, zeta, lam0, w0 = (th[..., k] for k in range(6))
    a = np.zeros(th.shape[:-1] + (6, 6))
    a[..., 0, 1] = a[..., 2, 3] = a[..., 4, 5] = 1.0
    a[..., 1, 0] = -w0
    a[..., 1, 2] = w0
    a[..., 3, 0] = lam0 * w0
    a[..., 3, 2] = -lam0 * w0 - w1
    a[..., 3, 4] = w1
    a[..., 5, 2] = lam * w1
    a[..., 5, 4] = -lam * w1 - w2
    a[..., 5, 5] = -2.0 * zeta * np.sqrt(w2)
    return a


def equilibrium_state(theta: npt.ArrayLike, g: float = G) -> FloatArray:
    """The static equilibrium ``x_eq``, shape ``(..., 6)``."""
    th = np.asarray(theta, dtype=float)
    lam, w1, w2, lam0, w0 = th[..., 0], th[..., 1], th[..., 2], th[..., 4], th[..., 5]
    x = np.zeros(th.shape[:-1] + (6,))
    x[..., 4] = g * (1.0 + lam * (1.0 + lam0)) / w2
    x[..., 2] = x[..., 4] + g * (1.0 + lam0) / w1
    x[..., 0] = x[..., 2] + g / w0
    return x


def output_rows(theta: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """``(c_trunk, c_grf)``: ``a0 = g + c_trunk x`` and ``GRF/M = c_grf x``."""
    th = np.asarray(theta, dtype=float)
    lam, w2, zeta, lam0, w0 = th[..., 0], th[..., 2], th[..., 3], th[..., 4], th[..., 5]
    c_trunk = np.zeros(th.shape[:-1] + (6,))
    c_trunk[..., 0] = -w0
    c_trunk[..., 2] = w0
    share = 1.0 / (1.0 + lam * (1.0 + lam0))  # m2 / M
    c_grf = np.zeros(th.shape[:-1] + (6,))
    c_grf[..., 4] = w2 * share
    c_grf[..., 5] = 2.0 * zeta * np.sqrt(w2) * share
    return c_trunk, c_grf


def response_basis(theta: npt.ArrayLike, t_s: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Trunk acceleration and force per kg as linear maps of ``y = x0 - x_eq``: ``(..., N, 6)`` each.

    ``a0(t_k) = trunk[k] @ y`` and ``GRF(t_k)/M = g + grf[k] @ y`` (gravity folded into ``x_eq``),
    as :func:`running_load.model.msd.response_basis` for the two-mass model.
    """
    th = np.asarray(theta, dtype=float)
    t = np.asarray(t_s, dtype=float)
    a = state_matrix(th)
    mu, v = np.linalg.eig(a)
    v_inv = np.linalg.inv(v)
    cond = 6.0 * np.max(np.abs(v_inv), axis=(-2, -1))  # unit-norm eigenvectors: ||V|| <= sqrt(6)
    c_trunk, c_grf = output_rows(th)
    cv_t = np.einsum("...i,...ij->...j", c_trunk, v)
    cv_f = np.einsum("...i,...ij->...j", c_grf, v)
    e = np.exp(mu[..., None, :] * t[:, None])
    trunk = ((cv_t[..., None, :] * e) @ v_inv).real
    grf = ((cv_f[..., None, :] * e) @ v_inv).real
    bad = ~(np.isfinite(cond) & (cond < _MODAL_COND_LIMIT))
    if np.any(bad):
        flat_th = th.reshape(-1, 6)
        flat_bad = np.broadcast_to(bad, th.shape[:-1]).reshape(-1)
        trunk = trunk.reshape((-1,) + trunk.shape[-2:])
        grf = grf.reshape((-1,) + grf.shape[-2:])
        for idx in np.flatnonzero(flat_bad):
            prop = np.stack([scipy.linalg.expm(state_matrix(flat_th[idx]) * tk) for tk in t])
            ct, cg = output_rows(flat_th[idx])
            trunk[idx] = np.einsum("i,kij->kj", ct, prop)
            grf[idx] = np.einsum("i,kij->kj", cg, prop)
        trunk = trunk.reshape(th.shape[:-1] + trunk.shape[-2:])
        grf = grf.reshape(th.shape[:-1] + grf.shape[-2:])
    return trunk, grf


def simulate(theta: FloatArray, x0: FloatArray, t_s: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Exact response from ``x0`` at touch-down: ``(trunk specific force g - a0, GRF per kg)``."""
    th = np.asarray(theta, dtype=float)
    y = np.asarray(x0, dtype=float) - equilibrium_state(th)
    trunk, grf = response_basis(th, np.asarray(t_s, dtype=float).reshape(-1))
    return G - trunk @ y, G + grf @ y


def state_trajectory(theta: FloatArray, x0: FloatArray, t_s: FloatArray) -> FloatArray:
    """The state ``(p0, v0, p1, v1, p2, v2)`` at ``t_s`` (for checks: momentum balance)."""
    th = np.asarray(theta, dtype=float)
    x_eq = equilibrium_state(th)
    a = state_matrix(th)
    return np.stack([x_eq + scipy.linalg.expm(a * tk) @ (np.asarray(x0, dtype=float) - x_eq) for tk in np.asarray(t_s)])


@dataclass(frozen=True)
class ThreeMassParameters:
    """The six dynamic parameters (:data:`PARAMETER_NAMES`)."""

    values: tuple[float, ...]

    def as_array(self) -> FloatArray:
        """The parameters in :data:`PARAMETER_NAMES` order."""
        return np.asarray(self.values, dtype=float)


THREE_MASS_SYSTEM = LtiSystem(
    PARAMETER_NAMES,
    STATE_NAMES,
    response_basis,
    equilibrium_state,
    simulate,
    lambda theta: ThreeMassParameters(tuple(float(v) for v in np.asarray(theta).ravel())),
    ref="running_load.model.three_mass:THREE_MASS_SYSTEM",
)


@dataclass(frozen=True)
class ThreeMassBounds:
    """Bounds of the dynamic parameters; the two-mass ones as in :class:`~running_load.model.fitting.MsdBounds`.

    Attributes:
        lam: ``m1/m2``; lam0: ``m0/m1`` (0.2-5: the trunk from a sixth to five sixths of the
        upper body); w0_sq: ``k0/m0`` (s^-2), 100-40000: the trunk's vertical mode at 1.6-32 Hz.
    """

    lam: tuple[float, float] = (1.0, 20.0)
    w1_sq: tuple[float, float] = (40.0, 3000.0)
    w2_sq: tuple[float, float] = (300.0, 80000.0)
    zeta: tuple[float, float] = (0.02, 3.0)
    lam0: tuple[float, float] = (0.2, 5.0)
    w0_sq: tuple[float, float] = (100.0, 40000.0)

    def arrays(self) -> tuple[FloatArray, FloatArray]:
        """Lower and upper bounds in :data:`PARAMETER_NAMES` order."""
        return (
            np.array([getattr(self, n)[0] for n in PARAMETER_NAMES], dtype=float),
            np.array([getattr(self, n)[1] for n in PARAMETER_NAMES], dtype=float),
        )


@dataclass(frozen=True)
class ThreeMassPrior:
    """Weak log-normal prior (literature centres, none from the shared data).

    Attributes:
        lam: ``m1/m2`` = 0.42/0.08 = 5.25 (Clark et al. 2017's 8 % lower limb; the pelvis and
            thighs, about 42 %, as the upper mass).
        w1_sq: 850 s^-2: leg stiffness of 25 kN/m (Morin et al. 2005) over that upper mass at 70 kg.
        w2_sq, zeta: as the two-mass prior (10000 s^-2, 0.7).
        lam0: 1.2: the head, arms and trunk, about half of body mass, over the upper mass.
        w0_sq: 1400 s^-2: a trunk vertical mode near 6 Hz.
        log_sd: spread of each, natural-log units; weight: against the trunk term.
    """

    lam: float = 5.25
    w1_sq: float = 850.0
    w2_sq: float = 10000.0
    zeta: float = 0.7
    lam0: float = 1.2
    w0_sq: float = 1400.0
    log_sd: tuple[float, ...] = (0.7, 1.1, 1.1, 1.1, 0.7, 1.1)
    weight: float = 0.1

    def __post_init__(self) -> None:
        if len(self.log_sd) != 6 or not all(np.isfinite(v) and v > 0 for v in self.log_sd):
            raise SettingsError(f"three_mass prior log_sd must be six finite values > 0, got {self.log_sd!r}")
        if not (np.isfinite(self.weight) and self.weight >= 0):
            raise SettingsError(f"three_mass prior weight must be finite and >= 0, got {self.weight!r}")

    def log_centre(self) -> FloatArray:
        """``ln`` of the centre in :data:`PARAMETER_NAMES` order."""
        return np.log(np.array([getattr(self, n) for n in PARAMETER_NAMES], dtype=float))


def make_fitter(prior_weight: float = 0.1, max_nfev: int = 12, weights: ConstraintWeights | None = None) -> MsdFitter:
    """The shared fitter set up for the three-mass system (a 2x3 grid on the trunk's parameters)."""
    return MsdFitter(
        bounds=ThreeMassBounds(),  # type: ignore[arg-type]
        prior=ThreeMassPrior(weight=prior_weight),  # type: ignore[arg-type]
        weights=weights if weights is not None else ConstraintWeights(),
        grid_counts=(3, 4, 5, 3, 2, 3),  # type: ignore[arg-type]
        max_nfev=max_nfev,
        system=THREE_MASS_SYSTEM,
    )


@dataclass
class ThreeMassModel:
    """``three_mass``: fitted to each stance with the constrained objective."""

    fitter: MsdFitter = field(default_factory=make_fitter)
    preprocessing: Preprocessing = field(default_factory=Preprocessing)
    name: str = "three_mass"

    def estimate(self, stance: Stance) -> StepEstimate:
        prep = self.preprocessing.prepare(stance)
        step = stance.balance_period_s
        if step is not None and step <= prep.contact_time_s:
            step = None
        fit = self.fitter.fit(prep, step)
        flags = flags_for(stance, True, step)
        if not fit.success:
            flags |= StanceFlag.FIT_FAILED
        params = fit.as_dict()
        params.update(trunk_rmse_mps2=fit.trunk_rmse_mps2, cost=fit.cost)
        td = stance.touchdown_s
        return StepEstimate(
            model=self.name,
            touchdown_s=td,
            toeoff_s=stance.toeoff_s,
            step_time_s=step,
            t_s=td + fit.t_s,
            grf_per_kg=fit.grf_per_kg,
            trunk_measured_mps2=fit.trunk_measured_mps2,
            trunk_model_mps2=fit.trunk_model_mps2,
            params=params,
            flags=flags,
            fit_time_s=fit.fit_time_s,
            evaluate=ContactEvaluator(td, stance.toeoff_s, fit),
        )


KEYS: frozenset[str] = frozenset({"three_mass_prior_weight", "max_nfev"})
PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec(
        "three_mass_prior_weight",
        0.1,
        "three_mass: weight of the prior on its six dynamic parameters (0: none)",
        0.0,
        100.0,
    ),
)


def _build(**settings: Any) -> ThreeMassModel:
    fitter = make_fitter(float(settings.get("three_mass_prior_weight", 0.1)), int(settings.get("max_nfev", 12)))
    return ThreeMassModel(fitter=fitter, preprocessing=Preprocessing.from_settings(settings))


def _from_params(p: Mapping[str, Any]) -> dict[str, Any]:
    return preprocessing_settings(p) | {
        "three_mass_prior_weight": p["three_mass_prior_weight"],
        "max_nfev": p["max_nfev"],
    }


THREE_MASS = ModelEntry(
    name="three_mass",
    build=_build,
    settings=PREPROCESSING_KEYS | KEYS,
    params=PREPROCESSING_PARAMS
    + PARAMS
    + (ParamSpec("max_nfev", 12, "evaluation budget of each local fit: bounds a step's worst-case fit time", 4, 200),),
    from_params=_from_params,
    variants=(Variant("three_mass constrained (trunk on its own spring)"),),
)

__all__ = [
    "PARAMETER_NAMES",
    "THREE_MASS",
    "THREE_MASS_SYSTEM",
    "ThreeMassModel",
    "equilibrium_state",
    "response_basis",
    "simulate",
]
