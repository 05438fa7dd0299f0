"""Segmented-leg running models: knee spring (KS), knee + ankle springs (KSAS), knee spring + ankle actuator (KSAA).

The model hierarchy of planar sagittal running models (after the spring-mass model, SM): the
head, arms, trunk and swinging leg are one point mass at the stance hip (HAT), carried by a chain
of rigid stance-leg segments with Dempster (1955) masses and inertias (Winter 2009, table 4.1):

- ``ks``: "shank and foot" (centre of pressure to knee) and thigh (knee to hip); a torsional knee
  spring;
- ``ksas``: foot (centre of pressure to ankle), shank and thigh; torsional knee and ankle springs;
- ``ksaa``: as ``ksas``, but the ankle torque is the spring torque times a Gaussian activation in
  time, and the foot's distal point is not pinned: a Hunt-Crossley contact with the ground.

Equations of motion (Lagrangian). World x forward, y up; segment ``i`` (0 = most distal) has
length ``L_i``, mass ``m_i``, centre of mass ``d_i`` from its distal end, inertia ``I_i`` about its
centre, absolute angle ``theta_i`` (from +x, distal to proximal end), ``u_i = (cos, sin)(theta_i)``,
``u'_i = (-sin, cos)(theta_i)``. With ``S_i`` the mass above segment ``i`` (the segments above it
plus the HAT) and the mass moments ``b_i = m_i d_i + L_i S_i``, the kinetic energy of the chain
pinned at the contact point is ``T = 1/2 sum_ij A_ij cos(theta_i - theta_j) w_i w_j`` with
``A_ii = m_i d_i^2 + I_i + L_i^2 S_i`` and ``A_ij = L_min(i,j) b_max(i,j)`` (i != j); the potential
is ``V = g sum_i b_i sin(theta_i) + sum_joints k_j/2 (psi_j - psi0_j)^2``, joint ``j`` between
segments ``j`` and ``j+1`` with ``psi_j = theta_j+1 - theta_j``. Lagrange's equations:

    sum_j A_ij cos(theta_i - theta_j) theta''_j + sum_j A_ij sin(theta_i - theta_j) w_j^2
        = -g b_i cos(theta_i) + Q_i,

``Q_j+1 += tau_j``, ``Q_j -= tau_j`` for a joint torque ``tau_j = -k_j (psi_j - psi0_j) a_j(t)``
(``a = 1`` for a spring, a Gaussian ``exp(-(t - mu)^2 / (2 sigma^2))`` for the actuator). The
ground reaction is the rate of the total momentum plus the weight:
``GRF = sum_i b_i (u'_i theta''_i - u_i w_i^2) + M g y``.

With the contact point ``p`` free (``ksaa``) the coordinates are ``(p, theta)``; the mass matrix
gains ``M I`` for ``p`` and the coupling ``b_i u'_i``; the ``p`` equations read
``M p'' + sum_i b_i (u'_i theta''_i - u_i w_i^2) = F_c - M g y``, the ``theta`` equations gain
``b_i u'_i . p''``, and the GRF is the contact force ``F_c``: Hunt-Crossley vertically,
``k_c delta^1.5 (1 + c_c delta')`` for a penetration ``delta = -p_y > 0``, a stiff spring-damper
to the touch-down point horizontally (the foot does not slide).

:func:`simulate` integrates them with a compiled (numba) fixed-step RK4, or with any
``scipy.integrate.solve_ivp`` method; ``test_segmented_legs.py`` checks energy conservation of the
passive models, the RK4 against DOP853 at rtol 1e-11, the compiled equations against their numpy
form and the GRF against the differentiated momentum.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.integrate
import scipy.optimize

from running_load.compiled import njit
from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.signal.filters import FloatArray

#: Dempster (1955) via Winter (2009) table 4.1: mass fraction of body mass, centre of mass from the
#: *distal* end as a fraction of length, radius of gyration about the centre as a fraction of length
DEMPSTER: dict[str, tuple[float, float, float]] = {
    "thigh": (0.100, 1.0 - 0.433, 0.323),
    "shank": (0.0465, 1.0 - 0.433, 0.302),
    "foot": (0.0145, 0.50, 0.475),
    "shank_foot": (0.061, 1.0 - 0.606, 0.416),
}
#: segment names of each model, distal first
SEGMENTS: dict[str, tuple[str, ...]] = {
    "ks": ("shank_foot", "thigh"),
    "ksas": ("foot", "shank", "thigh"),
    "ksaa": ("foot", "shank", "thigh"),
}
#: the joints with a spring or actuator (index j: between segments j and j+1)
JOINTS: dict[str, tuple[str, ...]] = {"ks": ("knee",), "ksas": ("ankle", "knee"), "ksaa": ("ankle", "knee")}
#: segment lengths as fractions of leg length (greater trochanter to floor), Winter (2009) fig. 4.1:
#: thigh 0.245 H, shank 0.246 H, leg 0.530 H; the foot segment, ankle to the mean centre of pressure
#: (mid-foot), about 0.10 of the leg (ankle height 0.039 H, a quarter of the 0.152 H foot forward)
LEG_RATIOS: dict[str, float] = {"thigh": 0.462, "shank": 0.464, "foot": 0.10, "shank_foot": 0.55}


@dataclass(frozen=True)
class HuntCrossley:
    """The ground contact of ``ksaa``: vertical ``k delta^1.5 (1 + c delta')``, horizontal spring-damper.

    Attributes:
        stiffness: ``k_c`` (N/m^1.5).
        damping_spm: ``c_c`` (s/m): Hunt-Crossley's damping per unit of force.
        horizontal_npm / horizontal_nspm: the tangential spring (N/m) and damper (N s/m) to the
            touch-down point while in contact (the foot does not slide).
    """

    stiffness: float = 3.0e5
    damping_spm: float = 2.0
    horizontal_npm: float = 5.0e4
    horizontal_nspm: float = 1.0e3


def _contact_force(hc: FloatArray, p: FloatArray, v: FloatArray, p0_x: float) -> FloatArray:
    """Contact forces (B, 2) on foot points ``p`` (B, 2) moving at ``v``; ``hc`` (B, 4) the contact rows."""
    delta = np.maximum(-p[:, 1], 0.0)
    inside = delta > 0.0
    fy = np.maximum(hc[:, 0] * delta**1.5 * (1.0 - hc[:, 1] * v[:, 1]), 0.0)
    fx = np.where(inside, -hc[:, 2] * (p[:, 0] - p0_x) - hc[:, 3] * v[:, 0], 0.0)
    return np.c_[fx, fy]


@dataclass(frozen=True)
class LegChain:
    """The stance leg and the HAT point mass.

    Attributes:
        lengths_m: segment lengths, distal first.
        masses_kg / com_from_distal_m / inertia_kgm2: each segment's.
        hat_mass_kg: the point mass at the hip (head, arms, trunk, swinging leg).
    """

    lengths_m: FloatArray
    masses_kg: FloatArray
    com_from_distal_m: FloatArray
    inertia_kgm2: FloatArray
    hat_mass_kg: float

    @classmethod
    def dempster(cls, names: Sequence[str], lengths_m: Sequence[float], body_mass_kg: float) -> LegChain:
        """The chain with Dempster's segment parameters for ``body_mass_kg`` (the HAT takes the rest)."""
        lengths = np.asarray(lengths_m, dtype=float)
        frac = np.array([DEMPSTER[n] for n in names])
        masses = frac[:, 0] * body_mass_kg
        return cls(
            lengths,
            masses,
            frac[:, 1] * lengths,
            masses * (frac[:, 2] * lengths) ** 2,
            float(body_mass_kg - masses.sum()),
        )

    @property
    def n(self) -> int:
        """Number of segments."""
        return len(self.lengths_m)

    @property
    def total_mass_kg(self) -> float:
        """The whole body's mass."""
        return float(self.masses_kg.sum() + self.hat_mass_kg)

    def above_kg(self) -> FloatArray:
        """``S_i``: the mass above each segment (the segments further up plus the HAT)."""
        m = self.masses_kg
        return np.array([m[i + 1 :].sum() for i in range(self.n)]) + self.hat_mass_kg

    def moments(self) -> FloatArray:
        """``b_i = m_i d_i + L_i S_i`` (kg m)."""
        return self.masses_kg * self.com_from_distal_m + self.lengths_m * self.above_kg()

    def inertia_matrix(self) -> FloatArray:
        """``A``: the constant factors of the mass matrix ``A_ij cos(theta_i - theta_j)``."""
        n, L, b, s = self.n, self.lengths_m, self.moments(), self.above_kg()
        a = np.empty((n, n))
        for i in range(n):
            for j in range(n):
                lo, hi = min(i, j), max(i, j)
                a[i, j] = (
                    self.masses_kg[i] * self.com_from_distal_m[i] ** 2 + self.inertia_kgm2[i] + L[i] ** 2 * s[i]
                    if i == j
                    else L[lo] * b[hi]
                )
        return a


@njit
def _solve_spd(mat: FloatArray, vec: FloatArray) -> FloatArray:  # pragma: no cover - compiled
    """``mat^-1 vec`` by Cholesky, for the small symmetric positive definite mass matrices (m <= 5).

    Written out: LAPACK's per-call overhead through numba dominates for matrices this small.
    """
    m = len(vec)
    low = np.zeros((m, m))
    for i in range(m):
        for j in range(i + 1):
            acc = mat[i, j]
            for q in range(j):
                acc -= low[i, q] * low[j, q]
            low[i, j] = math.sqrt(acc) if i == j else acc / low[j, j]
    z = np.empty(m)
    for i in range(m):
        acc = vec[i]
        for q in range(i):
            acc -= low[i, q] * z[q]
        z[i] = acc / low[i, i]
    x = np.empty(m)
    for i in range(m - 1, -1, -1):
        acc = z[i]
        for q in range(i + 1, m):
            acc -= low[q, i] * x[q]
        x[i] = acc / low[i, i]
    return x


@njit
def _kernel(
    t: float,
    y: FloatArray,
    n: int,
    floating: bool,
    a: FloatArray,
    b: FloatArray,
    m_tot: float,
    k: FloatArray,
    rest: FloatArray,
    mu: FloatArray,
    sigma: FloatArray,
    contact: FloatArray,
    cp_x: float,
    cp_y: float,
) -> tuple[FloatArray, FloatArray]:  # pragma: no cover - compiled
    """Accelerations ``(B, 2 + n)`` (p'', theta'') and GRF ``(B, 2)`` of a batch (the module's equations).

    Compiled (numba): in numpy these lines are some forty small calls per evaluation, whose
    per-call overhead would dominate a fit's time.
    """
    size = 2 * (n + 2) if floating else 2 * n
    nb = y.shape[0] // size
    jn = k.shape[1]
    acc = np.zeros((nb, n + 2))
    grf = np.zeros((nb, 2))
    m = n + 2 if floating else n
    for r in range(nb):
        o = r * size
        if floating:
            px, py = y[o], y[o + 1]
            th = y[o + 2 : o + 2 + n]
            vx, vy = y[o + 2 + n], y[o + 3 + n]
            w = y[o + 4 + n : o + 4 + 2 * n]
        else:
            px, py, vx, vy = cp_x, cp_y, 0.0, 0.0
            th = y[o : o + n]
            w = y[o + n : o + 2 * n]
        q = np.empty(n)
        cos = np.cos(th)
        sin = np.sin(th)
        mass = np.empty((m, m))
        off = m - n
        for i in range(n):
            q[i] = -G * b[i] * cos[i]
            for j in range(n):
                dij = th[i] - th[j]
                mass[off + i, off + j] = a[i, j] * math.cos(dij)
                q[i] -= a[i, j] * math.sin(dij) * w[j] * w[j]
        for j in range(jn):
            tau = -k[r, j] * (th[j + 1] - th[j] - rest[r, j])
            if math.isfinite(sigma[r, j]):
                z = (t - mu[r, j]) / sigma[r, j]
                tau *= math.exp(-0.5 * z * z)
            q[j + 1] += tau
            q[j] -= tau
        cx = 0.0
        cy = 0.0
        for i in range(n):
            cx -= b[i] * cos[i] * w[i] * w[i]
            cy -= b[i] * sin[i] * w[i] * w[i]
        if not floating:
            thdd = _solve_spd(mass, q)
            gx, gy = cx, cy + m_tot * G
            for i in range(n):
                gx -= b[i] * sin[i] * thdd[i]
                gy += b[i] * cos[i] * thdd[i]
                acc[r, 2 + i] = thdd[i]
            grf[r, 0], grf[r, 1] = gx, gy
            continue
        delta = -py
        fx = 0.0
        fy = 0.0
        if delta > 0.0:
            fy = max(contact[r, 0] * delta**1.5 * (1.0 - contact[r, 1] * vy), 0.0)
            fx = -contact[r, 2] * (px - cp_x) - contact[r, 3] * vx
        vec = np.empty(m)
        vec[0] = fx - cx
        vec[1] = fy - cy - m_tot * G
        for i in range(2):
            for j in range(2):
                mass[i, j] = m_tot if i == j else 0.0
        for i in range(n):
            mass[0, 2 + i] = mass[2 + i, 0] = -b[i] * sin[i]
            mass[1, 2 + i] = mass[2 + i, 1] = b[i] * cos[i]
            vec[2 + i] = q[i]
        sol = _solve_spd(mass, vec)
        for i in range(m):
            acc[r, i] = sol[i]
        grf[r, 0], grf[r, 1] = fx, fy
    return acc, grf


@dataclass(frozen=True)
class Dynamics:
    """Equations of motion (see the module text) of a batch of ``B`` parameter sets on one chain.

    The batch shares the chain and is integrated as one system: a least-squares Jacobian's
    finite differences cost one integration instead of one per parameter.

    Attributes:
        chain: the segments and the HAT.
        stiffness_nm_per_rad: (B, J) joint stiffnesses (joint j between segments j and j+1).
        rest_rad: (B, J) rest relative angles.
        act_mu_s / act_sigma_s: (B, J) the Gaussian activation of each joint torque in time
            (``sigma = inf``: a spring).
        contact: None: the chain is pinned at ``contact_point_m``; else (B, 4) Hunt-Crossley rows
            (stiffness, damping, horizontal stiffness, horizontal damping): the distal point is free.
        contact_point_m: the pin (or the touch-down point of the free foot), (x, y).
    """

    chain: LegChain
    stiffness_nm_per_rad: FloatArray
    rest_rad: FloatArray
    act_mu_s: FloatArray
    act_sigma_s: FloatArray
    contact: FloatArray | None = None
    contact_point_m: tuple[float, float] = (0.0, 0.0)

    @classmethod
    def single(
        cls,
        chain: LegChain,
        stiffness: Sequence[float],
        rest: Sequence[float],
        activation: Sequence[tuple[float, float] | None] | None = None,
        contact: HuntCrossley | None = None,
        contact_point_m: tuple[float, float] = (0.0, 0.0),
    ) -> Dynamics:
        """One parameter set (B = 1)."""
        j = len(stiffness)
        act = list(activation) if activation is not None else [None] * j
        mu = np.array([[a[0] if a else 0.0 for a in act]])
        sigma = np.array([[a[1] if a else np.inf for a in act]])
        rows = (
            None
            if contact is None
            else np.array([[contact.stiffness, contact.damping_spm, contact.horizontal_npm, contact.horizontal_nspm]])
        )
        return cls(
            chain, np.array([stiffness], dtype=float), np.array([rest], dtype=float), mu, sigma, rows, contact_point_m
        )

    def __post_init__(self) -> None:
        object.__setattr__(self, "_a", self.chain.inertia_matrix())
        object.__setattr__(self, "_b", self.chain.moments())

    @property
    def batch(self) -> int:
        """``B``."""
        return int(self.stiffness_nm_per_rad.shape[0])

    @property
    def floating(self) -> bool:
        """The foot's point is a coordinate (Hunt-Crossley contact)."""
        return self.contact is not None

    @property
    def size(self) -> int:
        """Length of one member's state: positions then velocities."""
        return 2 * (self.chain.n + (2 if self.floating else 0))

    def split(self, y: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """``(p, theta, p', w)`` of states ``y`` (B, size)."""
        n = self.chain.n
        if self.floating:
            return y[:, 0:2], y[:, 2 : 2 + n], y[:, 2 + n : 4 + n], y[:, 4 + n : 4 + 2 * n]
        p0 = np.broadcast_to(np.asarray(self.contact_point_m, dtype=float), (len(y), 2))
        return p0, y[:, :n], np.zeros((len(y), 2)), y[:, n:]

    def torques(self, t: float, th: FloatArray) -> FloatArray:
        """Generalised forces (B, n) of the joint torques."""
        jn = self.stiffness_nm_per_rad.shape[1]
        psi = th[:, 1 : jn + 1] - th[:, :jn]
        act = np.exp(-0.5 * ((t - self.act_mu_s) / self.act_sigma_s) ** 2)
        tau = -self.stiffness_nm_per_rad * (psi - self.rest_rad) * act
        q = np.zeros_like(th)
        q[:, 1 : jn + 1] += tau
        q[:, :jn] -= tau
        return q

    def accelerations(self, t: float, y: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(p'', theta'', GRF)`` at states ``y`` (B, size); GRF in N, (x, y)."""
        y = np.atleast_2d(y)
        if y.shape != (self.batch, self.size):
            raise ValueError(f"states of shape {y.shape}, the batch needs ({self.batch}, {self.size})")
        acc, grf = self._call(t, np.ascontiguousarray(y, dtype=float).ravel())
        return acc[:, :2], acc[:, 2:], grf

    def _call(self, t: float, flat: FloatArray) -> tuple[FloatArray, FloatArray]:
        contact = self.contact if self.contact is not None else np.zeros((self.batch, 4))
        return _kernel(
            float(t),
            flat,
            self.chain.n,
            self.floating,
            self._a,
            self._b,
            self.chain.total_mass_kg,
            self.stiffness_nm_per_rad,
            self.rest_rad,
            self.act_mu_s,
            self.act_sigma_s,
            contact,
            float(self.contact_point_m[0]),
            float(self.contact_point_m[1]),
        )

    def rhs(self, t: float, y: FloatArray) -> FloatArray:
        """``dy/dt`` of the flattened batch, for ``solve_ivp``."""
        acc, _ = self._call(t, y)
        ys = y.reshape(self.batch, self.size)
        half = self.size // 2
        return np.concatenate([ys[:, half:], acc if self.floating else acc[:, 2:]], axis=1).ravel()

    def accelerations_numpy(self, t: float, y: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The same equations in plain numpy (the reference the compiled kernel is tested against)."""
        p, th, v, w = self.split(y)
        a, b = self._a, self._b
        d = th[:, :, None] - th[:, None, :]
        mass = a * np.cos(d)
        q = -G * b * np.cos(th) + self.torques(t, th) - np.einsum("bij,bj->bi", a * np.sin(d), w * w)
        cos, sin = np.cos(th), np.sin(th)
        centripetal = -np.c_[np.sum(b * cos * w * w, axis=1), np.sum(b * sin * w * w, axis=1)]
        m_tot = self.chain.total_mass_kg
        weight = np.array([0.0, m_tot * G])
        if self.contact is None:
            thdd = np.linalg.solve(mass, q[:, :, None])[:, :, 0]
            grf = np.c_[np.sum(-b * sin * thdd, axis=1), np.sum(b * cos * thdd, axis=1)] + centripetal + weight
            return np.zeros_like(p), thdd, grf
        fc = _contact_force(self.contact, p, v, self.contact_point_m[0])
        n = self.chain.n
        full = np.zeros((len(y), n + 2, n + 2))
        full[:, 0, 0] = full[:, 1, 1] = m_tot
        full[:, 0, 2:] = full[:, 2:, 0] = -b * sin  # the coupling b_i u'_i
        full[:, 1, 2:] = full[:, 2:, 1] = b * cos
        full[:, 2:, 2:] = mass
        rhs = np.concatenate([fc - centripetal - weight, q], axis=1)
        acc = np.linalg.solve(full, rhs[:, :, None])[:, :, 0]
        return acc[:, :2], acc[:, 2:], fc

    def points(self, y: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Joint positions (B, n + 1, 2; contact point first, hip last) and segment centres (B, n, 2)."""
        p, th, _, _ = self.split(y)
        u = np.stack([np.cos(th), np.sin(th)], axis=2)
        joints = np.concatenate(
            [p[:, None, :], p[:, None, :] + np.cumsum(self.chain.lengths_m[None, :, None] * u, axis=1)], axis=1
        )
        centres = joints[:, :-1] + self.chain.com_from_distal_m[None, :, None] * u
        return joints, centres

    def energy(self, y: FloatArray) -> FloatArray:
        """Total mechanical energy, in J, of states (B, size): kinetic, gravitational, springs and contact.

        Meaningful for the passive models (no activation, no contact damping).
        """
        p, th, v, w = self.split(y)
        b = self._b
        mass = self._a * np.cos(th[:, :, None] - th[:, None, :])
        kinetic = 0.5 * np.einsum("bi,bij,bj->b", w, mass, w)
        kinetic += 0.5 * self.chain.total_mass_kg * np.sum(v * v, axis=1)
        kinetic += np.sum(v[:, 0:1] * (-b * np.sin(th)) * w + v[:, 1:2] * (b * np.cos(th)) * w, axis=1)
        joints, centres = self.points(y)
        potential = G * (centres[:, :, 1] @ self.chain.masses_kg + self.chain.hat_mass_kg * joints[:, -1, 1])
        jn = self.stiffness_nm_per_rad.shape[1]
        psi = th[:, 1 : jn + 1] - th[:, :jn]
        potential += 0.5 * np.sum(self.stiffness_nm_per_rad * (psi - self.rest_rad) ** 2, axis=1)
        if self.contact is not None:
            delta = np.maximum(-p[:, 1], 0.0)
            potential += 0.4 * self.contact[:, 0] * delta**2.5
            potential += np.where(delta > 0, 0.5 * self.contact[:, 2] * (p[:, 0] - self.contact_point_m[0]) ** 2, 0.0)
        return kinetic + potential


@dataclass
class Trajectory:
    """A simulated stance.

    Attributes:
        t_s: sample times (s, from the first instant).
        hip_m: (N, 2) hip position.
        hip_acc_mps2: (N, 2) hip acceleration.
        grf_n: (N, 2) ground reaction force.
        complete: the simulation reached the last requested time with the hip above the ground.
    """

    t_s: FloatArray
    hip_m: FloatArray
    hip_acc_mps2: FloatArray
    grf_n: FloatArray
    complete: bool


#: the compiled integrator's largest step (s), pinned chains and free foot: 4th-order Runge-Kutta is
#: stable to h w < 2.8; the fastest modes (the light foot on its ankle spring, ~300 rad/s, and on the
#: Hunt-Crossley ground, ~1000 rad/s) allow 9 and 2.8 ms; at these steps the GRF agrees with DOP853
#: at rtol 1e-11 to 1e-4 BW (``test_segmented_legs.py``)
RK4_STEP_S = 5e-4
RK4_STEP_CONTACT_S = 2.5e-4


@njit
def _rk4(
    t_eval: FloatArray,
    y0: FloatArray,
    h_max: float,
    n: int,
    floating: bool,
    a: FloatArray,
    b: FloatArray,
    m_tot: float,
    k: FloatArray,
    rest: FloatArray,
    mu: FloatArray,
    sigma: FloatArray,
    contact: FloatArray,
    cp_x: float,
    cp_y: float,
) -> FloatArray:  # pragma: no cover - compiled
    """States at ``t_eval`` by fixed-step RK4, every interval cut into equal steps of at most ``h_max``."""
    size = 2 * (n + 2) if floating else 2 * n
    half = size // 2
    nb = y0.shape[0] // size
    out = np.empty((len(t_eval), y0.shape[0]))
    y = y0.copy()
    out[0] = y

    def f(t: float, yy: FloatArray) -> FloatArray:
        acc, _ = _kernel(t, yy, n, floating, a, b, m_tot, k, rest, mu, sigma, contact, cp_x, cp_y)
        d = np.empty_like(yy)
        for r in range(nb):
            o = r * size
            for i in range(half):
                d[o + i] = yy[o + half + i]
                d[o + half + i] = acc[r, i] if floating else acc[r, 2 + i]
        return d

    for s in range(1, len(t_eval)):
        t0, t1 = t_eval[s - 1], t_eval[s]
        steps = max(1, int(math.ceil((t1 - t0) / h_max - 1e-9)))
        h = (t1 - t0) / steps
        t = t0
        for _ in range(steps):
            k1 = f(t, y)
            k2 = f(t + 0.5 * h, y + 0.5 * h * k1)
            k3 = f(t + 0.5 * h, y + 0.5 * h * k2)
            k4 = f(t + h, y + h * k3)
            y = y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            t += h
        out[s] = y
    return out


def simulate(
    dyn: Dynamics, y0: FloatArray, t_eval: FloatArray, rtol: float = 1e-6, atol: float = 1e-8, method: str = "rk4"
) -> list[Trajectory]:
    """Integrate every member from ``t_eval[0]``; hip, hip acceleration and GRF at ``t_eval``.

    ``method``: ``rk4``, the compiled fixed-step integrator (:data:`RK4_STEP_S`; what the fits use:
    ``solve_ivp``'s per-step Python overhead dominates a simulation of these small systems), or
    any ``solve_ivp`` method with ``rtol``/``atol`` (the reference). ``y0`` is (B, size). A
    member whose hip falls below a fifth of the leg's length has collapsed (a joint folded
    through): its trajectory ends at the last sample before.
    """
    y0 = np.atleast_2d(np.asarray(y0, dtype=float))
    t_eval = np.asarray(t_eval, dtype=float)
    if method == "rk4":
        contact = dyn.contact if dyn.contact is not None else np.zeros((dyn.batch, 4))
        step = RK4_STEP_CONTACT_S if dyn.floating else RK4_STEP_S
        flat = _rk4(
            t_eval,
            np.ascontiguousarray(y0).ravel(),
            step,
            dyn.chain.n,
            dyn.floating,
            dyn._a,
            dyn._b,
            dyn.chain.total_mass_kg,
            dyn.stiffness_nm_per_rad,
            dyn.rest_rad,
            dyn.act_mu_s,
            dyn.act_sigma_s,
            contact,
            float(dyn.contact_point_m[0]),
            float(dyn.contact_point_m[1]),
        )
        good = np.all(np.isfinite(flat), axis=1)
        stop = int(np.argmin(good)) if not good.all() else len(t_eval)
        t_out, ys, status = t_eval[:stop], flat[:stop].reshape(stop, dyn.batch, dyn.size), 0
    else:
        sol = scipy.integrate.solve_ivp(
            dyn.rhs,
            (float(t_eval[0]), float(t_eval[-1])),
            y0.ravel(),
            method=method,
            t_eval=t_eval,
            rtol=rtol,
            atol=atol,
        )
        t_out, ys, status = sol.t, sol.y.T.reshape(len(sol.t), dyn.batch, dyn.size), sol.status
    lengths = dyn.chain.lengths_m
    hip = np.empty((dyn.batch, len(t_out), 2))
    acc = np.empty_like(hip)
    grf = np.empty_like(hip)
    for k, t in enumerate(t_out):
        pdd, thdd, f = dyn.accelerations(t, ys[k])
        _, th, _, w = dyn.split(ys[k])
        hip[:, k] = dyn.points(ys[k])[0][:, -1]
        acc[:, k] = (
            pdd
            + np.c_[
                np.sum(lengths * (-np.sin(th) * thdd - np.cos(th) * w * w), axis=1),
                np.sum(lengths * (np.cos(th) * thdd - np.sin(th) * w * w), axis=1),
            ]
        )
        grf[:, k] = f
    out = []
    floor = 0.2 * lengths.sum() + (dyn.contact_point_m[1] if not dyn.floating else 0.0)
    for i in range(dyn.batch):
        low = np.flatnonzero((hip[i, :, 1] < floor) | ~np.isfinite(grf[i, :, 1]))
        m = max(int(low[0]) if low.size else len(t_out), 1)
        ok = bool(status == 0 and len(t_out) == len(t_eval) and m == len(t_out))
        out.append(Trajectory(t_out[:m], hip[i, :m], acc[i, :m], grf[i, :m], ok))
    return out


# --------------------------------------------------------------------------------------------
# the spring-mass model fitted the same way (SM of the hierarchy; ``spring_mass`` is Morin's sine)


def simulate_sm(
    params: FloatArray, mass_kg: float, p0: FloatArray, contact_m: FloatArray, t_eval: FloatArray, rtol: float = 1e-6
) -> list[Trajectory]:
    """A point mass on a linear leg spring to a fixed contact point (pushing only), for a batch.

    ``params`` rows: ``(stiffness N/m, rest length m, v0_x, v0_y)``; every member starts at ``p0``.
    """
    params = np.atleast_2d(params)
    k, rest = params[:, 0], params[:, 1]
    c = np.asarray(contact_m, dtype=float)

    def acc(y: FloatArray, kk: FloatArray = k, rr: FloatArray = rest) -> FloatArray:
        r = y[:, :2] - c
        length = np.hypot(r[:, 0], r[:, 1])
        f = (kk * np.maximum(rr - length, 0.0) / length)[:, None] * r
        return f / mass_kg - np.array([0.0, G])

    def rhs(t: float, y: FloatArray) -> FloatArray:
        ys = y.reshape(-1, 4)
        return np.concatenate([ys[:, 2:], acc(ys)], axis=1).ravel()

    y0 = np.c_[np.broadcast_to(p0, (len(params), 2)), params[:, 2:4]]
    sol = scipy.integrate.solve_ivp(
        rhs, (float(t_eval[0]), float(t_eval[-1])), y0.ravel(), t_eval=t_eval, rtol=rtol, atol=1e-9
    )
    ys = sol.y.T.reshape(len(sol.t), len(params), 4)
    out = []
    for i in range(len(params)):
        a = acc(ys[:, i], k[i], rest[i])
        out.append(
            Trajectory(
                sol.t,
                ys[:, i, :2],
                a,
                (a + np.array([0.0, G])) * mass_kg,
                bool(sol.status == 0 and len(sol.t) == len(t_eval)),
            )
        )
    return out
