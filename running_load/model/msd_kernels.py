"""Compiled kernels of the per-step fit (numba; ``RUNNING_LOAD_COMPILED=0`` runs the plain numpy path).

Why: one residual evaluation of the local stage
(:func:`running_load.model.fitting.problem._residuals_batch`, five parameter sets: the point and
its forward differences) is about twenty numpy calls on (5, N, 4) arrays of a stance's N samples,
whose per-call overhead dwarfs the arithmetic. The kernel does the same arithmetic in loops,
after the same numpy ``eig``/``inv`` of the state matrices (so the modes are the reference
path's): the modal basis, the constraint rows, the column-scaled normal equations of the initial
state and the residual vector. ``lab/benchmarks/bench_fit.py`` prints the fit time of both paths
in the same run.

The loops accumulate in another order than numpy's matmul: the two paths agree to rounding
(``test/test_compiled.py`` compares them).
"""

from __future__ import annotations

import math

import numpy as np

from running_load.compiled import njit
from running_load.constants import STANDARD_GRAVITY_MPS2 as G


@njit
def solve_small(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x = b`` for a small square ``a`` (4 to 6 here) by LU with partial pivoting, as LAPACK's ``gesv``.

    Why: numba's ``np.linalg.solve`` copies, checks and calls LAPACK with a workspace for each
    solve, and the grid stage makes one per grid point (180 with the default grid) per fit. The
    elimination is LAPACK's algorithm; its rounding may differ in the last bit.
    """
    x = np.empty_like(b)
    solve_small_into(a, b, np.empty_like(a), x)
    return x


@njit
def solve_small_into(a: np.ndarray, b: np.ndarray, lu: np.ndarray, x: np.ndarray) -> None:
    """:func:`solve_small` into ``x``, with ``lu`` as its work array (the same operations)."""
    n = a.shape[0]
    for i in range(n):  # loops, not slice assignments: those compile a shape check (a longer cold start)
        x[i] = b[i]
        for j in range(n):
            lu[i, j] = a[i, j]
    for k in range(n):
        p = k
        big = abs(lu[k, k])
        for i in range(k + 1, n):
            if abs(lu[i, k]) > big:
                big = abs(lu[i, k])
                p = i
        if p != k:
            for j in range(n):
                lu[k, j], lu[p, j] = lu[p, j], lu[k, j]
            x[k], x[p] = x[p], x[k]
        piv = lu[k, k]
        for i in range(k + 1, n):
            f = lu[i, k] / piv
            for j in range(k + 1, n):
                lu[i, j] -= f * lu[k, j]
            x[i] -= f * x[k]
    for k in range(n - 1, -1, -1):
        s = x[k]
        for j in range(k + 1, n):
            s -= lu[k, j] * x[j]
        x[k] = s / lu[k, k]


@njit
def residuals_from_modes(
    mu: np.ndarray,
    v: np.ndarray,
    v_inv: np.ndarray,
    theta: np.ndarray,
    log_theta: np.ndarray,
    t: np.ndarray,
    trunk_scale: float,
    cons: np.ndarray,
    rhs: np.ndarray,
    hinge_scale: float,
    prior_centre: np.ndarray,
    prior_scale: np.ndarray,
    use_prior: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """Residual vectors ``(B, m)`` and initial offsets ``(B, 4)`` from the modes of ``B`` parameter sets.

    ``mu`` (B, 4) and ``v``, ``v_inv`` (B, 4, 4) are the eigen-decompositions of the state
    matrices; ``cons`` (m_c, N) the constraint rows' weights on the force (m_c may be 0).
    """
    n_sets = theta.shape[0]
    res = np.empty((n_sets, n_residuals(t.shape[0], cons.shape[0], hinge_scale, use_prior)))
    ys = np.empty((n_sets, 4))
    residuals_into(
        mu,
        v,
        v_inv,
        theta,
        log_theta,
        0,
        n_sets,
        t,
        trunk_scale,
        cons,
        rhs,
        hinge_scale,
        prior_centre,
        prior_scale,
        use_prior,
        res,
        ys,
        residual_workspace(t.shape[0], cons.shape[0]),
    )
    return res, ys


@njit
def residual_workspace(n: int, m_c: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The work arrays of :func:`residuals_into` for ``n`` samples and ``m_c`` constraint rows.

    One allocation per search, not per call.
    """
    return np.empty((n + m_c, 4)), np.empty((n, 4)), np.empty((n + m_c, 4)), np.empty((8, 4, 4))


@njit
def n_residuals(n: int, m_c: int, hinge_scale: float, use_prior: bool) -> int:
    """The length of a residual vector.

    ``n`` trunk samples, ``m_c`` constraint rows, the hinge's ``n``, the prior's 4.
    """
    return n + m_c + (n if hinge_scale > 0 else 0) + (4 if use_prior else 0)


@njit
def residuals_into(
    mu: np.ndarray,
    v: np.ndarray,
    v_inv: np.ndarray,
    theta: np.ndarray,
    log_theta: np.ndarray,
    b0: int,
    b1: int,
    t: np.ndarray,
    trunk_scale: float,
    cons: np.ndarray,
    rhs: np.ndarray,
    hinge_scale: float,
    prior_centre: np.ndarray,
    prior_scale: np.ndarray,
    use_prior: bool,
    res: np.ndarray,
    ys: np.ndarray,
    work: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
) -> None:
    """:func:`residuals_from_modes` of the sets ``b0 <= b < b1`` into rows ``b`` of ``res`` and ``ys``.

    Each set is computed on its own. The independent sums run side by side (one pass over the
    samples for the four column norms, one for the fourteen entries of the normal equations)
    rather than one after another, and nothing is allocated per call (the work arrays come in);
    each sum still accumulates in the order of a plain loop (over the samples, then the modes), so
    running them side by side changes no bit.
    """
    n = t.shape[0]
    m_c = cons.shape[0]
    n_rows = n + m_c
    a, grf, a_s, sm = work
    p_tr, p_ti, p_fr, p_fi, ata = sm[0], sm[1], sm[2], sm[3], sm[4]
    e_re, e_im, z_re, z_im = sm[5, 0], sm[5, 1], sm[5, 2], sm[5, 3]
    col, atb, acc, y = sm[6, 0], sm[6, 1], sm[6, 2], sm[6, 3]
    lu = sm[7]
    for b in range(b0, b1):
        lam, w1_sq, w2_sq, zeta = theta[b, 0], theta[b, 1], theta[b, 2], theta[b, 3]
        for j in range(4):
            cv_t = -w1_sq * (v[b, 0, j] - v[b, 2, j])
            cv_f = (w2_sq * v[b, 2, j] + 2.0 * zeta * math.sqrt(w2_sq) * v[b, 3, j]) / (1.0 + lam)
            for c in range(4):
                # the output rows through each mode, once per set rather than once per sample
                pt = cv_t * v_inv[b, j, c]
                pf = cv_f * v_inv[b, j, c]
                p_tr[j, c] = pt.real
                p_ti[j, c] = pt.imag
                p_fr[j, c] = pf.real
                p_fi[j, c] = pf.imag
        # exp(mu t_k) = exp(mu t_(k-1)) exp(mu (t_k - t_(k-1))): on the fit's uniform grid one
        # complex product per sample instead of an exp, a cos and a sin (which would dominate the
        # kernel's time); relative rounding grows as k eps (1e-14 at the stance's end)
        for j in range(4):
            mag = math.exp(mu[b, j].real * t[0])
            ph = mu[b, j].imag * t[0]
            z_re[j] = mag * math.cos(ph)
            z_im[j] = mag * math.sin(ph)
            e_re[j] = z_re[j]
            e_im[j] = z_im[j]
        dt_prev = 0.0 if t[0] == 0.0 else np.nan  # else z holds exp(mu t_0), not a step's factor
        for k in range(n):
            if k > 0:
                dt_k = t[k] - t[k - 1]
                if dt_k != dt_prev:
                    for j in range(4):
                        mag = math.exp(mu[b, j].real * dt_k)
                        ph = mu[b, j].imag * dt_k
                        z_re[j] = mag * math.cos(ph)
                        z_im[j] = mag * math.sin(ph)
                    dt_prev = dt_k
                for j in range(4):
                    re = e_re[j] * z_re[j] - e_im[j] * z_im[j]
                    e_im[j] = e_re[j] * z_im[j] + e_im[j] * z_re[j]
                    e_re[j] = re
            # the real part only: the imaginary parts cancel over conjugate modes
            st0 = st1 = st2 = st3 = 0.0
            sg0 = sg1 = sg2 = sg3 = 0.0
            for j in range(4):
                er = e_re[j]
                ei = e_im[j]
                st0 += p_tr[j, 0] * er - p_ti[j, 0] * ei
                st1 += p_tr[j, 1] * er - p_ti[j, 1] * ei
                st2 += p_tr[j, 2] * er - p_ti[j, 2] * ei
                st3 += p_tr[j, 3] * er - p_ti[j, 3] * ei
                sg0 += p_fr[j, 0] * er - p_fi[j, 0] * ei
                sg1 += p_fr[j, 1] * er - p_fi[j, 1] * ei
                sg2 += p_fr[j, 2] * er - p_fi[j, 2] * ei
                sg3 += p_fr[j, 3] * er - p_fi[j, 3] * ei
            a[k, 0] = st0 * trunk_scale
            a[k, 1] = st1 * trunk_scale
            a[k, 2] = st2 * trunk_scale
            a[k, 3] = st3 * trunk_scale
            grf[k, 0] = sg0
            grf[k, 1] = sg1
            grf[k, 2] = sg2
            grf[k, 3] = sg3
        for r in range(m_c):
            s0 = s1 = s2 = s3 = 0.0
            for k in range(n):
                w_rk = cons[r, k]
                if w_rk != 0.0:  # the edge rows have one non-zero: the same sum, in the same order
                    s0 += w_rk * grf[k, 0]
                    s1 += w_rk * grf[k, 1]
                    s2 += w_rk * grf[k, 2]
                    s3 += w_rk * grf[k, 3]
            a[n + r, 0] = s0
            a[n + r, 1] = s1
            a[n + r, 2] = s2
            a[n + r, 3] = s3
        s0 = s1 = s2 = s3 = 0.0
        for k in range(n_rows):
            s0 += a[k, 0] * a[k, 0]
            s1 += a[k, 1] * a[k, 1]
            s2 += a[k, 2] * a[k, 2]
            s3 += a[k, 3] * a[k, 3]
        acc[0], acc[1], acc[2], acc[3] = s0, s1, s2, s3
        for c in range(4):
            col[c] = math.sqrt(acc[c]) + 1e-300
        for k in range(n_rows):
            for c in range(4):
                a_s[k, c] = a[k, c] / col[c]
        b0_ = b1_ = b2_ = b3_ = 0.0
        q00 = q01 = q02 = q03 = q11 = q12 = q13 = q22 = q23 = q33 = 0.0
        for k in range(n_rows):
            x0, x1, x2, x3, rk = a_s[k, 0], a_s[k, 1], a_s[k, 2], a_s[k, 3], rhs[k]
            b0_ += x0 * rk
            b1_ += x1 * rk
            b2_ += x2 * rk
            b3_ += x3 * rk
            q00 += x0 * x0
            q01 += x0 * x1
            q02 += x0 * x2
            q03 += x0 * x3
            q11 += x1 * x1
            q12 += x1 * x2
            q13 += x1 * x3
            q22 += x2 * x2
            q23 += x2 * x3
            q33 += x3 * x3
        atb[0], atb[1], atb[2], atb[3] = b0_, b1_, b2_, b3_
        ata[0, 0], ata[1, 1], ata[2, 2], ata[3, 3] = q00 + 1e-12, q11 + 1e-12, q22 + 1e-12, q33 + 1e-12
        ata[0, 1] = ata[1, 0] = q01
        ata[0, 2] = ata[2, 0] = q02
        ata[0, 3] = ata[3, 0] = q03
        ata[1, 2] = ata[2, 1] = q12
        ata[1, 3] = ata[3, 1] = q13
        ata[2, 3] = ata[3, 2] = q23
        solve_small_into(ata, atb, lu, y)
        for c in range(4):
            ys[b, c] = y[c] / col[c]
        for k in range(n_rows):
            s = 0.0
            for c in range(4):
                s += a[k, c] * ys[b, c]
            res[b, k] = s - rhs[k]
        pos = n_rows
        if hinge_scale > 0:
            for k in range(n):
                s = G
                for c in range(4):
                    s += grf[k, c] * ys[b, c]
                res[b, pos + k] = hinge_scale * min(s, 0.0)
            pos += n
        if use_prior:
            for j in range(4):
                res[b, pos + j] = (log_theta[b, j] - prior_centre[j]) * prior_scale[j]


@njit
def grid_costs(
    atb_all: np.ndarray,
    rows_all: np.ndarray,
    grf_all: np.ndarray,
    gram_all: np.ndarray,
    n: int,
    trunk_accel: np.ndarray,
    targets: np.ndarray,
    hinge_scale: float,
    prior_cost: np.ndarray,
    n_keep: int,
) -> np.ndarray:
    """The global stage's cost of the grid points but the prior (:meth:`MsdFitter._global_stage`), any state size.

    Why: the plain path scores the grid points (180 with the default grid) in a dozen batched
    numpy calls on (180, n, 4) arrays, allocating each intermediate; here one pass per point,
    same algebra (cached trunk Gram, constraint rows, an S x S solve, the quadratic cost, the
    hinge). The two products over the samples come in from BLAS (``atb_all`` ``(G, S)``: each
    point's basis against the IMU's trunk signal, unscaled; ``rows_all`` ``(G, S, m_c)``: the
    constraint rows), which does them much faster than this kernel's scalar loops would.

    Only the ``n_keep`` lowest totals (with ``prior_cost``) are needed: the hinge (a third of the
    work) is added in ascending order of quadratic cost plus prior, and a point whose quadratic
    cost plus prior already exceeds the ``n_keep``-th best total cannot enter (the hinge is >= 0
    and rounded addition is monotonic); such points get ``inf``. The kept points' costs are the
    full ones, so the lowest ``n_keep`` are those of a full scoring.
    """
    n_grid = atb_all.shape[0]
    ns = atb_all.shape[1]  # the initial state's size: 4 for the two-mass model, any LtiSystem's
    m_c = targets.shape[0]
    scale2 = 1.0 / (G * G * n)
    btb = 0.0
    for k in range(n):
        btb += trunk_accel[k] * trunk_accel[k]
    btb *= scale2
    for r in range(m_c):
        btb += targets[r] * targets[r]
    cost = np.empty(n_grid)
    ys = np.empty((n_grid, ns))
    ata = np.empty((ns, ns))
    atb = np.empty(ns)
    lu = np.empty((ns, ns))
    y = np.empty(ns)
    for g in range(n_grid):
        for i in range(ns):
            atb[i] = atb_all[g, i] * scale2
            for j in range(ns):
                ata[i, j] = gram_all[g, n - 1, i, j] * scale2
        for i in range(ns):
            for r in range(m_c):
                atb[i] += rows_all[g, i, r] * targets[r]
                for j in range(ns):
                    ata[i, j] += rows_all[g, i, r] * rows_all[g, j, r]
            ata[i, i] *= 1.0 + 1e-12
        solve_small_into(ata, atb, lu, y)  # no allocation per point
        c_g = btb
        for i in range(ns):
            q = 0.0
            for j in range(ns):
                q += ata[i, j] * y[j]
            c_g += y[i] * q - 2.0 * y[i] * atb[i]
        cost[g] = c_g
        for c in range(ns):
            ys[g, c] = y[c]
    if hinge_scale <= 0:
        return cost
    order = np.argsort(cost + prior_cost)
    best = np.full(max(n_keep, 1), np.inf)  # the n_keep lowest totals so far, ascending
    for g in order:
        if cost[g] + prior_cost[g] > best[-1]:
            cost[g] = np.inf
            continue
        c_g = cost[g]
        for k in range(n):
            f = G
            for c in range(ns):
                f += grf_all[g, k, c] * ys[g, c]
            if f < 0.0:
                c_g += (hinge_scale * f) ** 2
        cost[g] = c_g
        total = c_g + prior_cost[g]
        if total < best[-1]:
            pos = best.shape[0] - 1
            while pos > 0 and best[pos - 1] > total:
                best[pos] = best[pos - 1]
                pos -= 1
            best[pos] = total
    return cost


#: the modes' root iteration stops when no root moves by more than this, relative
_ROOT_RTOL = 4.0 * 2.220446049250313e-16
_ROOT_MAX_ITER = 200


@njit
def quartic_roots(c3: float, c2: float, c1: float, c0: float, z: np.ndarray, warm: bool = False) -> bool:
    """The four roots of ``s^4 + c3 s^3 + c2 s^2 + c1 s + c0`` into ``z`` (Aberth-Ehrlich); False if not converged.

    Why: see :func:`modes`. Simultaneous Newton steps with Aberth's correction converge
    cubically to simple roots (a few iterations from a circle of the roots' geometric mean;
    with ``warm``, from the four values ``z`` holds: a nearby set's roots, one or two
    iterations); a double root (critical damping) converges slowly and ill-conditioned, as it
    does for LAPACK, and the conditioning test then sends the set to the plain path anyway.
    """
    r = abs(c0) ** 0.25
    if not (r > 0.0 and math.isfinite(r)):
        return False
    if not warm:
        for k in range(4):
            ang = 0.4 + 0.5 * math.pi * k
            z[k] = complex(r * math.cos(ang), r * math.sin(ang))
    for _ in range(_ROOT_MAX_ITER):
        worst = 0.0
        for k in range(4):
            zk = z[k]
            p = (((zk + c3) * zk + c2) * zk + c1) * zk + c0
            if p == 0.0:
                continue
            dp = ((4.0 * zk + 3.0 * c3) * zk + 2.0 * c2) * zk + c1
            ratio = p / dp
            acc = 0j
            for j in range(4):
                if j != k:
                    acc += 1.0 / (zk - z[j])
            w = ratio / (1.0 - ratio * acc)
            z[k] = zk - w
            worst = max(worst, abs(w) / max(abs(z[k]), 1e-300))
        if not math.isfinite(worst):
            return False
        if worst <= _ROOT_RTOL:
            return True
    return False


@njit
def _invert_small(a: np.ndarray, out: np.ndarray) -> bool:
    """``out = a^-1`` for a small complex ``a`` (Gauss-Jordan, partial pivoting); False if singular."""
    n = a.shape[0]
    m = a.copy()
    for i in range(n):
        for j in range(n):
            out[i, j] = 1.0 if i == j else 0.0
    for k in range(n):
        p = k
        big = abs(m[k, k])
        for i in range(k + 1, n):
            if abs(m[i, k]) > big:
                big = abs(m[i, k])
                p = i
        if big == 0.0 or not math.isfinite(big):
            return False
        if p != k:
            for j in range(n):
                m[k, j], m[p, j] = m[p, j], m[k, j]
                out[k, j], out[p, j] = out[p, j], out[k, j]
        piv = 1.0 / m[k, k]
        for j in range(n):
            m[k, j] *= piv
            out[k, j] *= piv
        for i in range(n):
            if i != k:
                f = m[i, k]
                if f != 0.0:
                    for j in range(n):
                        m[i, j] -= f * m[k, j]
                        out[i, j] -= f * out[k, j]
    return True


@njit
def modes(theta: np.ndarray, cond_limit: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """Eigen-decompositions of the two-mass state matrices of ``B`` sets, and whether all are well conditioned.

    Why: numpy's ``eig`` and ``inv`` of a (5, 4, 4) batch, with the state matrices built around
    them, are a large share of a fit's time, mostly numpy's per-call checks; numba's ``eig``
    (complex ``zgeev``, a workspace query each call) is still slow for a 4 x 4 matrix. The
    two-mass matrix's modes have a closed structure: an eigenvalue ``s`` is a root of
    ``det(sI - A) = s^4 + c s^3 + (w1 (1 + lam) + w2) s^2 + c w1 s + w1 w2`` (``c = 2
    zeta sqrt(w2)``; from eliminating ``p2 = (1 + s^2 / w1) p1`` in the equations of motion),
    with eigenvector ``(1, s, q, s q)``, ``q = 1 + s^2 / w1``. Roots by :func:`quartic_roots`,
    the vectors scaled to unit norm as LAPACK's (so the conditioning test of
    :func:`running_load.model.msd.response_basis`, ``4 max |V^-1|``, reads the same), ``V^-1``
    by Gauss-Jordan. A set whose roots do not converge or whose ``V`` is singular reports
    ``ok=False`` (the caller takes the plain path).
    """
    n_sets = theta.shape[0]
    mu = np.empty((n_sets, 4), dtype=np.complex128)
    v = np.empty((n_sets, 4, 4), dtype=np.complex128)
    v_inv = np.empty((n_sets, 4, 4), dtype=np.complex128)
    z = np.empty(4, dtype=np.complex128)
    ok = modes_into(theta, cond_limit, mu, v, v_inv, z)
    return mu, v, v_inv, ok


@njit
def modes_into(
    theta: np.ndarray, cond_limit: float, mu: np.ndarray, v: np.ndarray, v_inv: np.ndarray, z: np.ndarray
) -> bool:
    """:func:`modes` into ``mu``, ``v``, ``v_inv`` (each set's roots warm-started from the previous set's, in ``z``)."""
    n_sets = theta.shape[0]
    vv = np.empty((4, 4), dtype=np.complex128)
    vi = np.empty((4, 4), dtype=np.complex128)
    ok = True
    warm = False
    for b in range(n_sets):
        lam, w1_sq, w2_sq, zeta = theta[b, 0], theta[b, 1], theta[b, 2], theta[b, 3]
        c = 2.0 * zeta * math.sqrt(w2_sq)
        c2, c1, c0 = w1_sq * (1.0 + lam) + w2_sq, c * w1_sq, w1_sq * w2_sq
        # the batches are a point and its forward-difference neighbours: from the previous set's
        # roots the iteration takes one or two steps, far fewer than from a cold start; a warm
        # start that fails is retried cold
        if not (warm and quartic_roots(c, c2, c1, c0, z, True)) and not quartic_roots(c, c2, c1, c0, z, False):
            ok = False
            warm = False
            continue
        warm = True
        for j in range(4):
            s_j = z[j]
            q = 1.0 + s_j * s_j / w1_sq
            norm = math.sqrt(1.0 + abs(s_j) ** 2 + abs(q) ** 2 + abs(s_j * q) ** 2)
            vv[0, j] = 1.0 / norm
            vv[1, j] = s_j / norm
            vv[2, j] = q / norm
            vv[3, j] = s_j * q / norm
        if not _invert_small(vv, vi):
            ok = False
            continue
        cond = 0.0
        for i in range(4):
            for j in range(4):
                cond = max(cond, abs(vi[i, j]))
        cond *= 4.0
        if not (math.isfinite(cond) and cond < cond_limit):
            ok = False
        mu[b] = z
        v[b] = vv
        v_inv[b] = vi
    return ok


@njit
def basis_from_modes(
    mu: np.ndarray, v: np.ndarray, v_inv: np.ndarray, theta: np.ndarray, t: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The response basis ``(trunk, grf)``, each ``(N, 4)``, of one parameter set (``msd.response_basis``' algebra).

    Why: the fit's final solve and its result need the basis of one set, for which numpy's
    basis and ``simulate`` (``eig``, an SVD for the condition number, a solve) are mostly
    per-call overhead.
    """
    n = t.shape[0]
    lam, w1_sq, w2_sq, zeta = theta[0], theta[1], theta[2], theta[3]
    trunk = np.empty((n, 4))
    grf = np.empty((n, 4))
    cv_t = np.empty(4, dtype=np.complex128)
    cv_f = np.empty(4, dtype=np.complex128)
    e = np.empty(4, dtype=np.complex128)
    for j in range(4):
        cv_t[j] = -w1_sq * (v[0, j] - v[2, j])
        cv_f[j] = (w2_sq * v[2, j] + 2.0 * zeta * math.sqrt(w2_sq) * v[3, j]) / (1.0 + lam)
    for k in range(n):
        for j in range(4):
            e[j] = np.exp(mu[j] * t[k])
        for c in range(4):
            st = 0j
            sg = 0j
            for j in range(4):
                st += cv_t[j] * e[j] * v_inv[j, c]
                sg += cv_f[j] * e[j] * v_inv[j, c]
            trunk[k, c] = st.real
            grf[k, c] = sg.real
    return trunk, grf


@njit
def hinged_residuals(a: np.ndarray, grf: np.ndarray, y: np.ndarray, rhs: np.ndarray, weight: float) -> np.ndarray:
    """``[a y - rhs, weight min(g + grf y, 0)]``: the residuals of the fit's final solve of the initial state.

    That solve is :func:`running_load.model.fitting.problem._final_initial_state`. Why: MINPACK
    calls it and :func:`hinged_jacobian` a few times each per fit; in numpy each call is five
    array operations, here one.
    """
    m = a.shape[0]
    n = grf.shape[0]
    ns = a.shape[1]
    out = np.empty(m + n)
    for k in range(m):
        s = 0.0
        for c in range(ns):
            s += a[k, c] * y[c]
        out[k] = s - rhs[k]
    for k in range(n):
        f = G
        for c in range(ns):
            f += grf[k, c] * y[c]
        out[m + k] = weight * min(f, 0.0)
    return out


@njit
def hinged_jacobian(a: np.ndarray, grf: np.ndarray, y: np.ndarray, weight: float) -> np.ndarray:
    """The Jacobian of :func:`hinged_residuals` in ``y`` (the hinge's rows where the force is negative)."""
    m = a.shape[0]
    n = grf.shape[0]
    ns = a.shape[1]
    out = np.zeros((m + n, ns))
    for k in range(m):
        for c in range(ns):
            out[k, c] = a[k, c]
    for k in range(n):
        f = G
        for c in range(ns):
            f += grf[k, c] * y[c]
        if f < 0.0:
            for c in range(ns):
                out[m + k, c] = weight * grf[k, c]
    return out


@njit
def difference_sets(
    x: np.ndarray,
    step: float,
    log_lo: np.ndarray,
    log_span: np.ndarray,
    h: np.ndarray,
    log_theta: np.ndarray,
    theta: np.ndarray,
) -> None:
    """The parameter sets of one evaluation into ``log_theta`` and ``theta`` (``(P + 1, P)``).

    The sets are ``x`` and ``x + h e_i``, through the bound transform.
    """
    n_par = x.shape[0]
    xs = np.empty((n_par + 1, n_par))
    for i in range(n_par):
        h[i] = step * max(1.0, abs(x[i]))
    for b in range(n_par + 1):
        for i in range(n_par):
            xs[b, i] = x[i]
        if b > 0:
            xs[b, b - 1] = x[b - 1] + h[b - 1]
    for b in range(n_par + 1):
        for i in range(n_par):
            log_theta[b, i] = log_lo[i] + log_span[i] * (1.0 / (1.0 + math.exp(-xs[b, i])))
            theta[b, i] = math.exp(log_theta[b, i])


@njit
def residuals_and_jacobian(
    x: np.ndarray,
    step: float,
    log_lo: np.ndarray,
    log_span: np.ndarray,
    cond_limit: float,
    t: np.ndarray,
    trunk_scale: float,
    cons: np.ndarray,
    rhs: np.ndarray,
    hinge_scale: float,
    prior_centre: np.ndarray,
    prior_scale: np.ndarray,
    use_prior: bool,
) -> tuple[bool, np.ndarray, np.ndarray]:
    """One local-stage evaluation: residuals at ``x`` and their forward-difference Jacobian.

    The evaluation of :class:`running_load.model.fitting.search._Objective`: the same five
    parameter sets as the plain path (``x`` and ``x + h e_i``, ``h = step max(1, |x|)``, through
    the logistic bound transform), their modes (:func:`modes`) and :func:`residuals_from_modes`,
    in one call: the Python around them (stacking, the transform, the differences) costs as much
    as the arithmetic. Returns ``ok=False`` when a set's modes are ill-conditioned (the caller
    then takes the plain path, scipy's ``expm``).
    """
    n_par = x.shape[0]
    h = np.empty(n_par)
    log_theta = np.empty((n_par + 1, n_par))
    theta = np.empty_like(log_theta)
    difference_sets(x, step, log_lo, log_span, h, log_theta, theta)
    mu, v, v_inv, ok = modes(theta, cond_limit)
    m = rhs.shape[0] + (t.shape[0] if hinge_scale > 0 else 0) + (n_par if use_prior else 0)
    r = np.empty(m)
    jac = np.empty((m, n_par))
    if not ok:
        return False, r, jac
    res, _ys = residuals_from_modes(
        mu, v, v_inv, theta, log_theta, t, trunk_scale, cons, rhs, hinge_scale, prior_centre, prior_scale, use_prior
    )
    for k in range(m):
        r[k] = res[0, k]
        for i in range(n_par):
            jac[k, i] = (res[i + 1, k] - res[0, k]) / h[i]
    return True, r, jac


@njit
def trapezoid_weights(t: np.ndarray) -> np.ndarray:
    """The trapezoid rule's weights on the samples ``t`` (the impulse row).

    The plain path's two slice additions in the same order, so the same doubles. Why: the plain
    path's four numpy calls (zeros, diff, two in-place adds) are mostly per-call overhead on a
    stance's samples.
    """
    n = t.shape[0]
    w = np.zeros(n)
    for i in range(n - 1):
        w[i] += 0.5 * (t[i + 1] - t[i])
    for i in range(1, n):
        w[i] += 0.5 * (t[i] - t[i - 1])
    return w


@njit
def best_points(cost: np.ndarray, prior_cost: np.ndarray, add_prior: bool, n_keep: int) -> np.ndarray:
    """The indices of the ``n_keep`` lowest totals, lowest first.

    The totals are ``cost`` plus ``prior_cost`` when ``add_prior``, non-finite ones taken as
    infinite. The plain path's ``argsort`` of those totals, its first ``n_keep``; among exactly
    equal totals the lower index comes first (argsort's order among ties is unspecified).
    Why: the plain path's four numpy calls (the sum, ``isfinite``, ``where``, ``argsort``) on the
    grid's totals are mostly per-call overhead; this is one selection pass.
    """
    n = cost.shape[0]
    keep = min(max(n_keep, 0), n)
    best = np.empty(keep, dtype=np.int64)
    best_total = np.empty(keep)
    filled = 0
    for g in range(n):
        total = cost[g] + prior_cost[g] if add_prior else cost[g]
        if not math.isfinite(total):
            total = np.inf
        if filled < keep:
            pos = filled
            filled += 1
        elif total < best_total[keep - 1]:
            pos = keep - 1
        else:
            continue
        while pos > 0 and best_total[pos - 1] > total:
            best_total[pos] = best_total[pos - 1]
            best[pos] = best[pos - 1]
            pos -= 1
        best_total[pos] = total
        best[pos] = g
    return best


__all__ = [
    "basis_from_modes",
    "best_points",
    "difference_sets",
    "grid_costs",
    "hinged_jacobian",
    "hinged_residuals",
    "modes",
    "modes_into",
    "n_residuals",
    "quartic_roots",
    "residuals_and_jacobian",
    "residual_workspace",
    "residuals_from_modes",
    "residuals_into",
    "solve_small",
    "solve_small_into",
    "trapezoid_weights",
]
