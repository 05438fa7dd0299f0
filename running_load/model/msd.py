"""The two-mass mass-spring-damper (MSD) running model, simulated exactly.

Model (Derrick et al. 2000; Nedergaard et al.): an upper mass ``m1`` (the trunk, where the IMU is)
sits on a spring ``k1`` over a lower mass ``m2`` (the stance leg), which touches the ground through a
spring ``k2`` and a damper ``c2``. Positions are positive downward and zero at touch-down length,
``t = 0`` at touch-down::

    a1 = -w1^2 (p1 - p2) + g
    a2 = -w2^2 p2 + lam w1^2 (p1 - p2) - 2 zeta w2 v2 + g
    GRF = M w2 / (1 + lam) (w2 p2 + 2 zeta v2)

with ``w1^2 = k1/m1``, ``w2^2 = k2/m2``, ``2 zeta w2 = c2/m2`` and ``M = m1 + m2``.

Why ``lam = m1/m2`` makes the three equations consistent: the spring ``k1`` pushes the lower mass
with the force ``k1 (p1 - p2)``, which per unit lower mass is ``(k1/m1)(m1/m2)(p1 - p2) =
lam w1^2 (p1 - p2)``; and the ground force ``k2 p2 + c2 v2 = m2 (w2^2 p2 + 2 zeta w2 v2)`` carries the
factor ``m2 = M/(1 + lam)``. With any other meaning of ``lam`` the force on m2 from the shared spring
would not equal (and oppose) the one on m1, and momentum would not balance:
``GRF = m1 (g - a1) + m2 (g - a2)`` holds exactly only with ``lam = m1/m2``.

An accelerometer measures specific force, so the trunk's downward acceleration is
``a1 = g - f_vertical`` where ``f_vertical`` is the upward specific force (``+g`` standing still).

The system is linear and time-invariant: ``x' = A x + b g`` with ``x = (p1, v1, p2, v2)``. Its
exact solution is ``x(t) = x_eq + V exp(diag(mu) t) V^-1 (x0 - x_eq)`` (modal form, ``A = V diag(mu)
V^-1``), so no numerical integrator is needed. Where ``V`` is ill-conditioned (repeated eigenvalues,
a defective ``A``) the matrix exponential from :func:`scipy.linalg.expm` is used instead.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import scipy.linalg

from running_load.constants import STANDARD_GRAVITY_MPS2
from running_load.errors import SettingsError
from running_load.signal.filters import FloatArray

#: Above this condition number of the eigenvector matrix the modal form loses digits; use expm.
MODAL_COND_LIMIT = 1e8

#: Names of the dynamic parameters, in the order used by every array of them.
DYNAMIC_PARAMETER_NAMES: tuple[str, ...] = ("lam", "w1_sq", "w2_sq", "zeta")
#: Names of the initial-state entries, in the order of the state vector.
STATE_NAMES: tuple[str, ...] = ("p1_m", "v1_mps", "p2_m", "v2_mps")


@dataclass(frozen=True)
class MsdParameters:
    """Dynamic parameters of the two-mass model.

    Attributes:
        lam: mass ratio ``m1/m2`` (upper over lower), dimensionless, > 0.
        w1_sq: ``k1/m1``, the upper spring's squared natural frequency (s^-2), > 0.
        w2_sq: ``k2/m2``, the ground spring's squared natural frequency (s^-2), > 0.
        zeta: damping ratio of the lower mass on the ground, >= 0.
    """

    lam: float
    w1_sq: float
    w2_sq: float
    zeta: float

    def __post_init__(self) -> None:
        for name in DYNAMIC_PARAMETER_NAMES:
            value = getattr(self, name)
            if not np.isfinite(value):
                raise SettingsError(f"MSD parameter {name}={value!r} is not finite")
        if self.lam <= 0 or self.w1_sq <= 0 or self.w2_sq <= 0 or self.zeta < 0:
            raise SettingsError(
                "MSD parameters need lam, w1_sq, w2_sq > 0 and zeta >= 0, got "
                f"lam={self.lam}, w1_sq={self.w1_sq}, w2_sq={self.w2_sq}, zeta={self.zeta}"
            )

    def as_array(self) -> FloatArray:
        """Return ``(lam, w1_sq, w2_sq, zeta)`` as a float array."""
        return np.array([self.lam, self.w1_sq, self.w2_sq, self.zeta], dtype=float)

    @classmethod
    def from_array(cls, values: npt.ArrayLike) -> MsdParameters:
        """Build from ``(lam, w1_sq, w2_sq, zeta)``."""
        lam, w1_sq, w2_sq, zeta = (float(v) for v in np.asarray(values, dtype=float).ravel())
        return cls(lam, w1_sq, w2_sq, zeta)


def state_matrix(theta: npt.ArrayLike) -> FloatArray:
    """Return the state matrix ``A`` for ``theta = (lam, w1_sq, w2_sq, zeta)``.

    ``theta`` may carry leading batch dimensions; the result then has shape ``(..., 4, 4)``.
    """
    th = np.asarray(theta, dtype=float)
    lam, w1_sq, w2_sq, zeta = (th[..., k] for k in range(4))
    a = np.zeros(th.shape[:-1] + (4, 4))
    a[..., 0, 1] = 1.0
    a[..., 2, 3] = 1.0
    a[..., 1, 0] = -w1_sq
    a[..., 1, 2] = w1_sq
    a[..., 3, 0] = lam * w1_sq
    a[..., 3, 2] = -lam * w1_sq - w2_sq
    a[..., 3, 3] = -2.0 * zeta * np.sqrt(w2_sq)
    return a


def equilibrium_state(theta: npt.ArrayLike, g: float = STANDARD_GRAVITY_MPS2) -> FloatArray:
    """Return the static equilibrium ``x_eq`` (both springs carrying body weight), shape ``(..., 4)``."""
    th = np.asarray(theta, dtype=float)
    lam, w1_sq, w2_sq = th[..., 0], th[..., 1], th[..., 2]
    x = np.zeros(th.shape[:-1] + (4,))
    x[..., 2] = g * (1.0 + lam) / w2_sq
    x[..., 0] = g / w1_sq + x[..., 2]
    return x


def output_rows(theta: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Return the output rows ``(c_trunk, c_grf)``: ``a1 = g + c_trunk x``, ``GRF/M = c_grf x``."""
    th = np.asarray(theta, dtype=float)
    lam, w1_sq, w2_sq, zeta = (th[..., k] for k in range(4))
    c_trunk = np.zeros(th.shape[:-1] + (4,))
    c_trunk[..., 0] = -w1_sq
    c_trunk[..., 2] = w1_sq
    c_grf = np.zeros(th.shape[:-1] + (4,))
    c_grf[..., 2] = w2_sq / (1.0 + lam)
    c_grf[..., 3] = 2.0 * zeta * np.sqrt(w2_sq) / (1.0 + lam)
    return c_trunk, c_grf


def _expm_propagators(a: FloatArray, t: FloatArray) -> FloatArray:
    """``exp(A t_k)`` for each ``t_k`` by scipy's expm: the slow, always-valid path."""
    return np.stack([scipy.linalg.expm(a * tk) for tk in t])


def response_basis(theta: npt.ArrayLike, t_s: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Exact output response as linear maps of the initial offset ``y = x0 - x_eq``.

    For ``theta`` of shape ``(..., 4)`` and times ``t_s`` (N,) from touch-down, returns
    ``(trunk, grf)`` of shape ``(..., N, 4)`` such that

    * trunk acceleration ``a1(t_k) = trunk[k] @ y`` (m/s^2, downward), and
    * ground reaction force per body mass ``GRF(t_k)/M = g + grf[k] @ y`` (N/kg).

    The system's response to gravity is folded into ``x_eq``, which is why no constant appears for
    ``a1`` (``g + c_trunk x_eq = 0``) and the force's constant is ``g`` (``c_grf x_eq = g``).
    """
    th = np.asarray(theta, dtype=float)
    t = np.asarray(t_s, dtype=float)
    a = state_matrix(th)
    lam, w1_sq, w2_sq, zeta = (th[..., k, None] for k in range(4))
    mu, v = np.linalg.eig(a)
    v_inv = np.linalg.inv(v)
    # eig returns unit-norm eigenvectors, so ||V|| <= 2 and max|V^-1| bounds the condition number
    # within a small factor: cheaper than an SVD, which would cost more than the whole basis
    cond = 4.0 * np.max(np.abs(v_inv), axis=(-2, -1))
    # output rows times V, written out (c_trunk and c_grf have two non-zeros each)
    cv_t = -w1_sq * (v[..., 0, :] - v[..., 2, :])
    cv_f = (w2_sq * v[..., 2, :] + 2.0 * zeta * np.sqrt(w2_sq) * v[..., 3, :]) / (1.0 + lam)
    e = np.exp(mu[..., None, :] * t[:, None])  # (..., N, 4) modal propagation exp(mu t)
    trunk = ((cv_t[..., None, :] * e) @ v_inv).real
    grf = ((cv_f[..., None, :] * e) @ v_inv).real
    bad = ~(np.isfinite(cond) & (cond < MODAL_COND_LIMIT))
    if np.any(bad):
        flat_th = th.reshape(-1, 4)
        flat_bad = np.broadcast_to(bad, th.shape[:-1]).reshape(-1)
        trunk = trunk.reshape((-1,) + trunk.shape[-2:])
        grf = grf.reshape((-1,) + grf.shape[-2:])
        for idx in np.flatnonzero(flat_bad):
            prop = _expm_propagators(state_matrix(flat_th[idx]), t)
            ct, cg = output_rows(flat_th[idx])
            trunk[idx] = np.einsum("i,kij->kj", ct, prop)
            grf[idx] = np.einsum("i,kij->kj", cg, prop)
        trunk = trunk.reshape(th.shape[:-1] + trunk.shape[-2:])
        grf = grf.reshape(th.shape[:-1] + grf.shape[-2:])
    return trunk, grf


@dataclass(frozen=True)
class MsdResponse:
    """Simulated response of the two-mass model.

    Attributes:
        t_s: times from touch-down (s), shape (N,).
        state: ``(p1, v1, p2, v2)`` at each time, shape (N, 4), SI units, positive downward.
        trunk_accel_mps2: ``a1``, the upper mass's downward acceleration (m/s^2).
        trunk_specific_force_mps2: ``g - a1``, what a vertical accelerometer on m1 reads (m/s^2).
        grf_per_kg: vertical ground reaction force per body mass (N/kg).
    """

    t_s: FloatArray
    state: FloatArray
    trunk_accel_mps2: FloatArray
    trunk_specific_force_mps2: FloatArray
    grf_per_kg: FloatArray


def simulate(
    params: MsdParameters,
    initial_state: npt.ArrayLike,
    t_s: npt.ArrayLike,
    g: float = STANDARD_GRAVITY_MPS2,
) -> MsdResponse:
    """Simulate the model exactly from ``initial_state = (p1, v1, p2, v2)`` at ``t = 0``.

    Args:
        params: the dynamic parameters.
        initial_state: state at touch-down, SI units, positive downward.
        t_s: times from touch-down (s), any order, shape (N,).
        g: gravity (m/s^2).

    Returns:
        The response at ``t_s``.
    """
    theta = params.as_array()
    x0 = np.asarray(initial_state, dtype=float).reshape(4)
    t = np.asarray(t_s, dtype=float).reshape(-1)
    x_eq = equilibrium_state(theta, g)
    y = x0 - x_eq
    a = state_matrix(theta)
    mu, v = np.linalg.eig(a)
    if np.linalg.cond(v) < MODAL_COND_LIMIT:
        e = np.exp(mu[None, :] * t[:, None])
        state = x_eq + np.real((v[None, :, :] * e[:, None, :]) @ np.linalg.solve(v, y.astype(complex)))
    else:
        state = x_eq + np.einsum("kij,j->ki", _expm_propagators(a, t), y)
    c_trunk, c_grf = output_rows(theta)
    a1 = g + state @ c_trunk
    return MsdResponse(
        t_s=t,
        state=state,
        trunk_accel_mps2=a1,
        trunk_specific_force_mps2=g - a1,
        grf_per_kg=state @ c_grf,
    )
