"""The segmented-leg models fitted to one stance: to the hip trajectory of markers, or to a trunk IMU's signal.

Both fit with ``scipy.optimize.least_squares`` (trust-region reflective), the forward-difference
Jacobian one batched simulation (:func:`fit_batched`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.integrate
import scipy.optimize

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.signal.filters import FloatArray
from running_load.model.segmented_legs.mechanics import (
    JOINTS,
    LEG_RATIOS,
    SEGMENTS,
    Dynamics,
    HuntCrossley,
    LegChain,
    Trajectory,
    simulate,
    simulate_sm,
)


def fit_batched(
    sim: Callable[[FloatArray], list[Trajectory]],
    residual: Callable[[Trajectory], FloatArray],
    x0: FloatArray,
    lo: FloatArray,
    hi: FloatArray,
    max_nfev: int,
    rel_step: float = 1e-4,
) -> scipy.optimize.OptimizeResult:
    """``least_squares`` (trust-region reflective) whose forward-difference Jacobian is one batched simulation."""
    span = hi - lo

    def fun(x: FloatArray) -> FloatArray:
        return residual(sim(x[None, :])[0])

    def jac(x: FloatArray) -> FloatArray:
        h = rel_step * np.maximum(span, 1e-6)
        h = np.where(x + h > hi, -h, h)  # step inside the bounds
        xs = np.vstack([x, x + np.diag(h)])
        trs = sim(xs)
        r0 = residual(trs[0])
        return np.stack([(residual(tr) - r0) / hi_ for tr, hi_ in zip(trs[1:], h)], axis=1)

    x0 = np.clip(x0, lo, hi)
    return scipy.optimize.least_squares(fun, x0, jac=jac, bounds=(lo, hi), x_scale="jac", max_nfev=max_nfev)


# --------------------------------------------------------------------------------------------
# fitting to the hip trajectory of markers


@dataclass
class MarkerStance:
    """One stance from markers, in a frame moving with the treadmill belt (x forward, y up).

    Attributes:
        t_s: marker frame times from touch-down (s), the first 0 (touch-down, interpolated).
        hip_m: (N, 2) hip joint centre at ``t_s``.
        hip_acc_mps2: (N, 2) its acceleration (the low-passed trajectory differentiated twice).
        joints_m: the model's points at touch-down, the contact point (the mean centre of
            pressure, on the ground) first: contact, knee, hip for ``ks``; contact, ankle, knee,
            hip for the others.
        body_mass_kg: the runner's mass.
        contact_s: touch-down to toe-off of the force (s).
        joint_velocities_mps: the same points' velocities at touch-down (the contact point's is zero).
    """

    t_s: FloatArray
    hip_m: FloatArray
    hip_acc_mps2: FloatArray
    joints_m: dict[str, FloatArray]
    body_mass_kg: float
    contact_s: float
    joint_velocities_mps: dict[str, FloatArray] = field(default_factory=dict)

    def points(self, model: str) -> FloatArray:
        """The chain's points at touch-down for ``model`` (distal first)."""
        return np.array([self.joints_m[n] for n in self._names(model)])

    def velocities(self, model: str) -> FloatArray | None:
        """The chain's points' velocities at touch-down (distal first), None when not known."""
        if not self.joint_velocities_mps:
            return None
        return np.array([self.joint_velocities_mps.get(n, np.zeros(2)) for n in self._names(model)])

    @staticmethod
    def _names(model: str) -> tuple[str, ...]:
        return ("contact", "knee", "hip") if model == "ks" else ("contact", "ankle", "knee", "hip")


@dataclass
class FitResult:
    """A fitted stance.

    Attributes:
        model: ``sm``, ``ks``, ``ksas`` or ``ksaa``.
        params: fitted values by name.
        trajectory: the simulation at the fitted values (1 kHz from touch-down).
        covered_fraction: the share of the contact the simulation covered.
        fit_time_s: wall time.
        cost: final least-squares cost.
    """

    model: str
    params: dict[str, float]
    trajectory: Trajectory
    covered_fraction: float
    fit_time_s: float
    cost: float

    def vertical_grf_n(self, t_s: FloatArray) -> FloatArray:
        """The simulated vertical GRF at ``t_s`` (from touch-down), zero where the simulation ended."""
        tr = self.trajectory
        t = np.asarray(t_s, dtype=float)
        return np.interp(t, tr.t_s, tr.grf_n[:, 1], left=0.0, right=0.0) * (t <= tr.t_s[-1] + 1e-9)


def _angles(joints: FloatArray) -> FloatArray:
    seg = np.diff(joints, axis=0)
    return np.arctan2(seg[:, 1], seg[:, 0])


def _dense_grid(contact_s: float) -> FloatArray:
    return np.linspace(0.0, contact_s, max(int(round(contact_s * 1000)) + 1, 20))


#: starting values and bounds of the fitted parameters
_PARAMS: dict[str, tuple[float, float, float]] = {
    "k_knee": (400.0, 20.0, 5000.0),  # N m/rad (for 70 kg; scaled by body mass)
    "k_ankle": (400.0, 20.0, 5000.0),
    "rest_knee": (0.0, -0.6, 0.6),  # rad, added to the touch-down relative angle
    "rest_ankle": (0.0, -0.6, 0.6),
    "act_mu_s": (0.10, -0.05, 0.40),  # s from touch-down
    "act_sigma_s": (0.12, 0.03, 0.60),
}


def _param_names(model: str) -> list[str]:
    names = [f"k_{j}" for j in JOINTS[model]] + [f"rest_{j}" for j in JOINTS[model]]
    if model == "ksaa":
        names += ["act_mu_s", "act_sigma_s"]
    return names


def _batch_dynamics(
    model: str,
    chain: LegChain,
    vals: Mapping[str, FloatArray],
    psi_init: FloatArray,
    contact_point: tuple[float, float],
    contact: FloatArray | None,
) -> Dynamics:
    """The batch's dynamics from parameter columns ``vals`` (each (B,)); ``contact`` (B, 4) rows for ``ksaa``."""
    joints = JOINTS[model]
    mass_scale = chain.total_mass_kg / NOMINAL_MASS_KG
    k = np.stack([vals[f"k_{j}"] for j in joints], axis=1) * mass_scale
    rest = np.stack([psi_init[i] + vals[f"rest_{j}"] for i, j in enumerate(joints)], axis=1)
    mu, sigma = np.zeros_like(k), np.full_like(k, np.inf)
    if model == "ksaa":  # the ankle (joint 0) is the actuator
        mu[:, 0], sigma[:, 0] = vals["act_mu_s"], vals["act_sigma_s"]
    return Dynamics(chain, k, rest, mu, sigma, contact if model == "ksaa" else None, contact_point)


def _contact_rows(hc: HuntCrossley, b: int) -> FloatArray:
    return np.tile([hc.stiffness, hc.damping_spm, hc.horizontal_npm, hc.horizontal_nspm], (b, 1)).astype(float)


def fit_markers(
    model: str,
    ms: MarkerStance,
    contact: HuntCrossley | None = None,
    max_nfev: int = 30,
    fit_contact: bool = False,
    acc_scale: float = 2.0,
    pull_weight: float = 0.0,
) -> FitResult:
    """Fit one model to the hip trajectory of one stance (the paper's protocol; the whole contact simulated).

    Fitted: the joint stiffnesses and rest angles (offsets from the touch-down angles), the
    initial angular velocities (started from the markers' own) and, for ``ksaa``, the activation's
    centre and width (with ``fit_contact`` also the contact's stiffness and damping: the
    intermediate fit whose values are then kept). Segment lengths and initial angles are the
    markers' at touch-down. ``sm`` fits its stiffness, rest length and initial velocity. The objective
    is the hip's trajectory: its position and, weighted by ``acc_scale`` (m/s^2 worth 1 cm), its
    acceleration (the paper fits the position only).
    """
    start = time.perf_counter()
    t_obs, hip_obs = ms.t_s, ms.hip_m
    dense = _dense_grid(ms.contact_s)
    first = slice(0, min(4, len(t_obs)))
    v_hip0 = np.array([np.polyfit(t_obs[first], hip_obs[first, c], 1)[0] for c in (0, 1)])
    scale = 0.01  # 1 cm: the residual unit
    if model == "sm":
        c = ms.joints_m["contact"]
        r0 = float(np.linalg.norm(hip_obs[0] - c))
        bw = ms.body_mass_kg * G
        names = ["k_leg_npm", "rest_length_m", "v0_x_mps", "v0_y_mps"]
        x0 = np.r_[20.0 * bw / r0, r0 * 1.02, v_hip0]
        lo = np.r_[2.0 * bw / r0, r0 * 0.9, v_hip0 - 1.5]
        hi = np.r_[200.0 * bw / r0, r0 * 1.3, v_hip0 + 1.5]

        def sim(xs: FloatArray, t: FloatArray = t_obs) -> list[Trajectory]:
            return simulate_sm(xs, ms.body_mass_kg, hip_obs[0], c, t, rtol=1e-6)

    else:
        pts = ms.points(model)
        lengths = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        chain = LegChain.dempster(SEGMENTS[model], lengths, ms.body_mass_kg)
        th0 = _angles(pts)
        psi0 = np.diff(th0)
        # initial angular velocities: each segment's own from its end points' velocities (else the
        # least-squares ones that give the hip's velocity)
        vel = ms.velocities(model)
        if vel is not None:
            seg, dv = np.diff(pts, axis=0), np.diff(vel, axis=0)
            w0 = (seg[:, 0] * dv[:, 1] - seg[:, 1] * dv[:, 0]) / np.sum(seg * seg, axis=1)
        else:
            jac = np.vstack([-lengths * np.sin(th0), lengths * np.cos(th0)])
            w0 = np.linalg.lstsq(jac, v_hip0, rcond=None)[0]
        hc = contact or HuntCrossley()
        names = _param_names(model)
        table = dict(_PARAMS)
        table["log_k_contact"] = (math.log(hc.stiffness), math.log(5e4), math.log(3e6))
        table["c_contact"] = (hc.damping_spm, 0.3, 5.0)
        if fit_contact and model == "ksaa":
            names += ["log_k_contact", "c_contact"]
        nn = len(names)
        names += [f"w0_{i}_radps" for i in range(chain.n)]
        x0 = np.r_[[table[n][0] for n in names[:nn]], w0]
        lo = np.r_[[table[n][1] for n in names[:nn]], w0 - 8.0]
        hi = np.r_[[table[n][2] for n in names[:nn]], w0 + 8.0]
        cp = (float(pts[0, 0]), float(pts[0, 1]))

        def sim(xs: FloatArray, t: FloatArray = t_obs) -> list[Trajectory]:
            vals = {n: xs[:, i] for i, n in enumerate(names)}
            rows = _contact_rows(hc, len(xs))
            if "log_k_contact" in vals:
                rows[:, 0], rows[:, 1] = np.exp(vals["log_k_contact"]), vals["c_contact"]
            dyn = _batch_dynamics(model, chain, vals, psi0, cp, rows)
            w = xs[:, nn:]
            b = len(xs)
            y0 = (
                np.c_[np.tile(cp, (b, 1)), np.tile(th0, (b, 1)), np.zeros((b, 2)), w]
                if dyn.floating
                else np.c_[np.tile(th0, (b, 1)), w]
            )
            return simulate(dyn, y0, t)

    def residual(tr: Trajectory) -> FloatArray:
        # the hip's position (1 cm) and acceleration (acc_scale): the position alone leaves a
        # chain free to ring at frequencies the markers cannot see, with forces of many BW
        # optionally the ground's physics: it pushes, never pulls (a pin can pull; 1 BW of pull weighs
        # as ``pull_weight`` cm). Off by default: a large weight makes the fits trade the pull for a
        # force near zero, not for a better force
        out = np.full((len(t_obs), 5), 50.0)  # per sample the simulation did not reach
        m = len(tr.t_s)
        out[:m, :2] = (tr.hip_m - hip_obs[:m]) / scale
        out[:m, 2:4] = (tr.hip_acc_mps2 - ms.hip_acc_mps2[:m]) / acc_scale
        out[:m, 4] = pull_weight * np.maximum(-tr.grf_n[:, 1], 0.0) / (ms.body_mass_kg * G)
        return out.ravel()

    res = fit_batched(sim, residual, x0, np.minimum(lo, x0), np.maximum(hi, x0 + 1e-9), max_nfev)
    tr = sim(res.x[None, :], dense)[0]
    return FitResult(
        model,
        dict(zip(names, map(float, res.x))),
        tr,
        float(tr.t_s[-1] / ms.contact_s),
        time.perf_counter() - start,
        float(res.cost),
    )


# --------------------------------------------------------------------------------------------
# fitting to the trunk acceleration of one IMU (the registry models)

#: the foot segment's angle at touch-down (from +x, centre of pressure to ankle): the ankle above and
#: behind the mid-foot at a heel-first contact
FOOT_ANGLE_TD_RAD = math.radians(115.0)
#: the mass of the internal model (kg): the force per kg does not depend on it (stiffness per kg)
NOMINAL_MASS_KG = 70.0


def _two_link(base: FloatArray, hip: FloatArray, l1: float, l2: float) -> FloatArray:
    """Absolute angles of two segments from ``base`` to ``hip`` (the knee in front of the base-hip line)."""
    r = hip - base
    d = float(np.clip(np.hypot(*r), abs(l1 - l2) + 1e-6, l1 + l2 - 1e-6))
    phi = math.atan2(r[1], r[0])
    alpha = math.acos(float(np.clip((l1 * l1 + d * d - l2 * l2) / (2 * l1 * d), -1.0, 1.0)))  # law of cosines
    knee = base + l1 * np.array([math.cos(phi - alpha), math.sin(phi - alpha)])
    return np.array([phi - alpha, math.atan2(hip[1] - knee[1], hip[0] - knee[0])])


def touchdown_state(
    model: str, lengths_m: FloatArray, speed_mps: float, vertical_mps: float, contact_s: float, knee_flexion_rad: float
) -> tuple[FloatArray, FloatArray]:
    """Initial angles and angular velocities from the stance's timing.

    The hip is half the stance's travel (``speed * contact / 2``) behind the contact point (a
    stance symmetric about mid-stance), at the reach the leg has with the knee flexed
    ``knee_flexion_rad``, moving at ``(speed, vertical)``; the foot does not rotate at touch-down.
    """
    if model == "ks":
        chain_l, base, foot = lengths_m, np.zeros(2), np.zeros(0)
    else:
        foot = np.array([FOOT_ANGLE_TD_RAD])
        base = lengths_m[0] * np.array([math.cos(FOOT_ANGLE_TD_RAD), math.sin(FOOT_ANGLE_TD_RAD)])
        chain_l = lengths_m[1:]
    l1, l2 = float(chain_l[0]), float(chain_l[1])
    reach = math.sqrt(l1 * l1 + l2 * l2 + 2 * l1 * l2 * math.cos(knee_flexion_rad))
    dx = float(np.clip(-0.5 * speed_mps * contact_s - base[0], -0.95 * reach, 0.95 * reach))
    hip = base + np.array([dx, math.sqrt(reach * reach - dx * dx)])
    th = np.r_[foot, _two_link(base, hip, l1, l2)]
    leg = th[len(foot) :]
    jac = np.vstack([-chain_l * np.sin(leg), chain_l * np.cos(leg)])
    w = np.r_[np.zeros(len(foot)), np.linalg.solve(jac, np.array([speed_mps, vertical_mps]))]
    return th, w


@dataclass(frozen=True)
class TrunkObjective:
    """Weights of the trunk fit's physics terms (the project's constraints, as in the MSD fit).

    Attributes:
        impulse: the stance's vertical impulse against ``M g T_step``, relative.
        horizontal_impulse: the horizontal impulse (zero at a steady speed), per ``M g T_step``.
        edge: the force at toe-off, per body weight.
        pull: a negative (pulling) vertical force, per body weight and sample, beside the trunk
            residual in g (the ground only pushes: the MSD fit's constraint too).
        rate_hz: the rate of the trunk residuals (Hz).
    """

    impulse: float = 3.0
    horizontal_impulse: float = 3.0
    edge: float = 1.0
    pull: float = 1.0
    rate_hz: float = 100.0


def fit_trunk(
    model: str,
    t_s: FloatArray,
    f_vertical_mps2: FloatArray,
    contact_s: float,
    step_s: float | None,
    leg_length_m: float,
    contact: HuntCrossley | None = None,
    objective: TrunkObjective = TrunkObjective(),
    max_nfev: int = 20,
) -> FitResult:
    """Fit one model to the trunk's vertical specific force of one stance (times from touch-down).

    Segment lengths are ``leg_length_m`` times :data:`LEG_RATIOS`; the initial state comes from
    the timing (:func:`touchdown_state`; the flight before the stance gives the vertical velocity
    ``-g t_flight / 2``); fitted: the joint stiffnesses and rest angles, the running speed, the
    knee flexion at touch-down and (``ksaa``) the activation. The hip's vertical specific force is
    matched to the trunk's.
    """
    start = time.perf_counter()
    names_seg = SEGMENTS[model]
    lengths = leg_length_m * np.array([LEG_RATIOS[n] for n in names_seg])
    chain = LegChain.dempster(names_seg, lengths, NOMINAL_MASS_KG)
    flight = (step_s - contact_s) if step_s is not None and step_s > contact_s else 0.1
    v_y0 = -0.5 * G * flight
    grid = np.arange(0.0, contact_s + 1e-9, 1.0 / objective.rate_hz)
    if grid[-1] < contact_s - 1e-6:
        grid = np.r_[grid, contact_s]
    meas = np.interp(grid, t_s, f_vertical_mps2)
    names = _param_names(model) + ["speed_mps", "knee_td_rad"]
    table = dict(_PARAMS)
    table["speed_mps"] = (3.5, 1.5, 7.0)
    table["knee_td_rad"] = (math.radians(20.0), math.radians(8.0), math.radians(45.0))
    x0, lo, hi = (np.array([table[n][i] for n in names]) for i in range(3))
    rows0 = _contact_rows(contact or HuntCrossley(), 1)

    def sim(xs: FloatArray, t: FloatArray = grid) -> list[Trajectory]:
        vals = {n: xs[:, i] for i, n in enumerate(names)}
        states = [
            touchdown_state(model, lengths, float(v), v_y0, contact_s, float(kf))
            for v, kf in zip(vals["speed_mps"], vals["knee_td_rad"])
        ]
        th0 = np.array([s[0] for s in states])
        w0 = np.array([s[1] for s in states])
        # rest angles are offsets from each member's own touch-down angles
        dyn = _batch_dynamics(model, chain, vals, np.zeros(chain.n - 1), (0.0, 0.0), np.repeat(rows0, len(xs), axis=0))
        dyn = replace(dyn, rest_rad=dyn.rest_rad + np.diff(th0, axis=1)[:, -dyn.rest_rad.shape[1] :])
        b = len(xs)
        y0 = np.c_[np.zeros((b, 2)), th0, np.zeros((b, 2)), w0] if dyn.floating else np.c_[th0, w0]
        return simulate(dyn, y0, t)

    bw = NOMINAL_MASS_KG * G
    period = step_s if step_s is not None else contact_s / 0.6  # without a step time: a typical duty factor

    def residual(tr: Trajectory) -> FloatArray:
        m = len(tr.t_s)
        trunk = np.full(len(grid), 3.0)  # 3 g per sample the simulation did not reach
        trunk[:m] = (tr.hip_acc_mps2[:, 1] + G - meas[:m]) / G
        fy, fx = np.zeros(len(grid)), np.zeros(len(grid))
        fy[:m], fx[:m] = tr.grf_n[:, 1], tr.grf_n[:, 0]
        extra = [
            objective.edge * fy[-1] / bw,
            objective.horizontal_impulse * float(np.trapezoid(fx, grid)) / (bw * period),
        ]
        if step_s is not None:
            extra.append(objective.impulse * (float(np.trapezoid(fy, grid)) / (bw * step_s) - 1.0))
        pull = objective.pull * np.maximum(-fy, 0.0) / bw
        return np.r_[trunk / math.sqrt(len(grid)), pull / math.sqrt(len(grid)), extra]

    res = fit_batched(sim, residual, x0, lo, hi, max_nfev)
    tr = sim(res.x[None, :], _dense_grid(contact_s))[0]
    params = dict(zip(names, map(float, res.x)))
    for j in JOINTS[model]:
        params[f"k_{j}_per_kg"] = params.pop(f"k_{j}") / NOMINAL_MASS_KG
    return FitResult(model, params, tr, float(tr.t_s[-1] / contact_s), time.perf_counter() - start, float(res.cost))
