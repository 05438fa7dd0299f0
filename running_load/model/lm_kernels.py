"""MINPACK's Levenberg-Marquardt (``lmder``) compiled with the fit's residuals: the whole local search in one call.

Why: scipy's MINPACK ``lmder`` needs Python callbacks into the compiled residual kernel, and
the callbacks' Python (argument marshalling, the cache test, the Jacobian's transpose) costs more
than the arithmetic. Here ``lmder`` with its ``lmpar``, ``qrfac``, ``qrsolv`` and ``enorm`` is
ported to numba from scipy's bundled MINPACK (the C translation of Moré, Garbow and
Hillstrom's Fortran, Argonne National Laboratory, 1980; "This product includes software developed
by the University of Chicago, as Operator of Argonne National Laboratory"): the same operations
in the same order, ``mode`` 1 (``diag`` from the Jacobian's column norms), the same
``ftol``/``xtol``/``gtol``/``maxfev`` tests and ``info`` codes. Fed the same residuals it takes
the same steps as scipy's (``test/test_compiled.py`` compares the two on the shared stances).

Arrays follow MINPACK's column-major layout: the Jacobian is a flat array ``a`` with
``a[i + m * j]`` the derivative of residual ``i`` in parameter ``j`` (one spare element at the
end, see :func:`qrfac`).
"""

from __future__ import annotations

import math

import numpy as np

from running_load.compiled import njit
from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.model.msd_kernels import (
    basis_from_modes,
    difference_sets,
    hinged_jacobian,
    hinged_residuals,
    modes_into,
    n_residuals,
    residual_workspace,
    residuals_from_modes,
    residuals_into,
)

_EPSMCH = 2.220446049250313e-16  # MINPACK's dpmpar(1)
_DWARF = 2.2250738585072014e-308  # dpmpar(2)
_RGIANT = 2.0**63.5  # scipy's enorm constants
_RDWARF = 0.5 / _RGIANT


@njit(ieee_division=True)
def _fmax(a: float, b: float) -> float:
    """C's ``fmax`` (a NaN argument yields the other), as scipy's MINPACK uses it."""
    if a != a:
        return b
    if b != b:
        return a
    return a if a >= b else b


@njit(ieee_division=True)
def _fmin(a: float, b: float) -> float:
    """C's ``fmin``."""
    if a != a:
        return b
    if b != b:
        return a
    return a if a <= b else b


@njit(ieee_division=True)
def enorm(x: np.ndarray, start: int, count: int) -> float:
    """The Euclidean norm of ``x[start:start + count]`` as MINPACK's ``enorm`` (three scaled sums).

    When every component is intermediate (neither tiny nor huge: the usual case) the result is
    ``sqrt`` of the plain sum of squares in order, which the general loop also returns then; that
    case is tested first, without the loop's branches per component.
    """
    agiant = _RGIANT / count
    plain = True
    for i in range(start, start + count):
        xabs = abs(x[i])
        plain &= (xabs > _RDWARF) & (xabs < agiant)
    if plain:
        s2 = 0.0
        for i in range(start, start + count):
            s2 += x[i] * x[i]
        return math.sqrt(s2)
    s1 = 0.0
    s2 = 0.0
    s3 = 0.0
    x1max = 0.0
    x3max = 0.0
    for i in range(start, start + count):
        xabs = abs(x[i])
        if xabs <= _RDWARF or xabs >= agiant:
            if xabs > _RDWARF:
                if xabs > x1max:
                    q = x1max / xabs
                    s1 = 1.0 + s1 * (q * q)
                    x1max = xabs
                else:
                    q = xabs / x1max
                    s1 += q * q
            else:
                if xabs > x3max:
                    q = x3max / xabs
                    s3 = 1.0 + s3 * (q * q)
                    x3max = xabs
                elif xabs != 0.0:
                    q = xabs / x3max
                    s3 += q * q
        else:
            s2 += xabs * xabs
    if s1 != 0.0:
        return x1max * math.sqrt(s1 + (s2 / x1max) / x1max)
    if s2 != 0.0:
        if s2 >= x3max:
            return math.sqrt(s2 * (1.0 + (x3max / s2) * (x3max * s3)))
        return math.sqrt(x3max * ((s2 / x3max) + (x3max * s3)))
    return x3max * math.sqrt(s3)


@njit(ieee_division=True)
def qrfac(
    m: int, n: int, a: np.ndarray, ipvt: np.ndarray, rdiag: np.ndarray, acnorm: np.ndarray, wa: np.ndarray
) -> None:
    """Householder QR with column pivoting of the ``m x n`` matrix in ``a`` (lda ``m``): MINPACK's ``qrfac``.

    The column norm's recomputation after cancellation reads ``m - j`` elements from row ``j + 1``
    as scipy's translation does (one past the column: the next column's first element; for the
    last column the spare zero at the end of ``a``, which adds nothing to a norm).
    """
    for j in range(n):
        acnorm[j] = enorm(a, m * j, m)
        rdiag[j] = acnorm[j]
        wa[j] = rdiag[j]
        ipvt[j] = j
    minmn = n if m > n else m
    for j in range(minmn):
        kmax = j
        for k in range(j, n):
            if rdiag[k] > rdiag[kmax]:
                kmax = k
        if kmax != j:
            for i in range(m):
                temp = a[i + m * j]
                a[i + m * j] = a[i + m * kmax]
                a[i + m * kmax] = temp
            rdiag[kmax] = rdiag[j]
            wa[kmax] = wa[j]
            k = ipvt[j]
            ipvt[j] = ipvt[kmax]
            ipvt[kmax] = k
        ajnorm = enorm(a, m * j + j, m - j)
        if ajnorm == 0.0:
            rdiag[j] = -ajnorm
            continue
        if a[m * j + j] < 0.0:
            ajnorm = -ajnorm
        for i in range(j, m):
            a[i + m * j] /= ajnorm
        a[j + m * j] += 1.0
        if j == n - 1:
            rdiag[j] = -ajnorm
            continue
        for k in range(j + 1, n):
            ssum = 0.0
            for i in range(j, m):
                ssum += a[i + m * j] * a[i + m * k]
            temp = ssum / a[j + m * j]
            for i in range(j, m):
                a[i + m * k] -= temp * a[i + m * j]
            if rdiag[k] != 0.0:
                temp = a[j + m * k] / rdiag[k]
                rdiag[k] *= math.sqrt(_fmax(0.0, 1.0 - temp * temp))
                q = rdiag[k] / wa[k]
                if 0.05 * (q * q) <= _EPSMCH:
                    rdiag[k] = enorm(a, (j + 1) + m * k, min(m - j, a.shape[0] - ((j + 1) + m * k)))
                    wa[k] = rdiag[k]
        rdiag[j] = -ajnorm


@njit(ieee_division=True)
def qrsolv(
    n: int,
    r: np.ndarray,
    ldr: int,
    ipvt: np.ndarray,
    diag: np.ndarray,
    qtb: np.ndarray,
    x: np.ndarray,
    sdiag: np.ndarray,
    wa: np.ndarray,
) -> None:
    """The least-squares solution of ``a x = b, d x = 0`` from ``a``'s QR (Givens rotations): MINPACK's ``qrsolv``."""
    for j in range(n):
        for i in range(j, n):
            r[i + j * ldr] = r[j + i * ldr]
        x[j] = r[j + j * ldr]
        wa[j] = qtb[j]
    for j in range(n):
        lj = ipvt[j]
        if diag[lj] != 0.0:
            for k in range(j, n):
                sdiag[k] = 0.0
            sdiag[j] = diag[lj]
            qtbpj = 0.0
            for k in range(j, n):
                if sdiag[k] != 0.0:
                    if abs(r[ldr * k + k]) < abs(sdiag[k]):
                        ccotan = r[ldr * k + k] / sdiag[k]
                        ssin = 0.5 / math.sqrt(0.25 + 0.25 * (ccotan * ccotan))
                        ccos = ssin * ccotan
                    else:
                        ttan = sdiag[k] / r[ldr * k + k]
                        ccos = 0.5 / math.sqrt(0.25 + 0.25 * (ttan * ttan))
                        ssin = ccos * ttan
                    r[ldr * k + k] *= ccos
                    r[ldr * k + k] += ssin * sdiag[k]
                    temp = ccos * wa[k] + ssin * qtbpj
                    qtbpj = -ssin * wa[k] + ccos * qtbpj
                    wa[k] = temp
                    if k != n - 1:
                        for i in range(k + 1, n):
                            temp = ccos * r[i + ldr * k] + ssin * sdiag[i]
                            sdiag[i] = -ssin * r[i + ldr * k] + ccos * sdiag[i]
                            r[i + ldr * k] = temp
        sdiag[j] = r[ldr * j + j]
        r[ldr * j + j] = x[j]
    nsing = n
    for j in range(n):
        if sdiag[j] == 0.0 and nsing == n:
            nsing = j
        if nsing < n:
            wa[j] = 0.0
    for k in range(1, nsing + 1):
        j = nsing - k
        ssum = 0.0
        for i in range(j + 1, nsing):
            ssum += r[i + j * ldr] * wa[i]
        wa[j] = (wa[j] - ssum) / sdiag[j]
    for j in range(n):
        x[ipvt[j]] = wa[j]


@njit(ieee_division=True)
def lmpar(
    n: int,
    r: np.ndarray,
    ldr: int,
    ipvt: np.ndarray,
    diag: np.ndarray,
    qtb: np.ndarray,
    delta: float,
    par: float,
    x: np.ndarray,
    sdiag: np.ndarray,
    wa1: np.ndarray,
    wa2: np.ndarray,
) -> float:
    """The Levenberg-Marquardt parameter for the step bound ``delta`` (MINPACK's ``lmpar``); returns the new ``par``."""
    nsing = n
    for j in range(n):
        wa1[j] = qtb[j]
        if r[j + j * ldr] == 0.0 and nsing == n:
            nsing = j
        if nsing < n:
            wa1[j] = 0.0
    for k in range(1, nsing + 1):
        j = nsing - k
        wa1[j] /= r[j + j * ldr]
        temp = wa1[j]
        for i in range(j):
            wa1[i] -= r[i + j * ldr] * temp
    for j in range(n):
        x[ipvt[j]] = wa1[j]
    it = 0
    for j in range(n):
        wa2[j] = diag[j] * x[j]
    dxnorm = enorm(wa2, 0, n)
    fp = dxnorm - delta
    if fp <= 0.1 * delta:
        return 0.0  # iter == 0: the Gauss-Newton step is accepted
    parl = 0.0
    if nsing == n:
        for j in range(n):
            lj = ipvt[j]
            wa1[j] = diag[lj] * (wa2[lj] / dxnorm)
        for j in range(n):
            ssum = 0.0
            for i in range(j):
                ssum += r[i + j * ldr] * wa1[i]
            wa1[j] = (wa1[j] - ssum) / r[j + j * ldr]
        temp = enorm(wa1, 0, n)
        parl = ((fp / delta) / temp) / temp
    for j in range(n):
        ssum = 0.0
        for i in range(j + 1):
            ssum += r[i + j * ldr] * qtb[i]
        wa1[j] = ssum / diag[ipvt[j]]
    gnorm = enorm(wa1, 0, n)
    paru = gnorm / delta
    if paru == 0.0:
        paru = _DWARF / _fmin(delta, 0.1)
    par = _fmin(_fmax(par, parl), paru)
    if par == 0.0:
        par = gnorm / dxnorm
    while True:
        it += 1
        if par == 0.0:
            par = _fmax(_DWARF, paru * 0.001)
        temp = math.sqrt(par)
        for j in range(n):
            wa1[j] = temp * diag[j]
        qrsolv(n, r, ldr, ipvt, wa1, qtb, x, sdiag, wa2)
        for j in range(n):
            wa2[j] = diag[j] * x[j]
        dxnorm = enorm(wa2, 0, n)
        temp = fp
        fp = dxnorm - delta
        if abs(fp) <= 0.1 * delta or (parl == 0.0 and fp <= temp and temp < 0.0) or it == 10:
            return par
        for j in range(n):
            lj = ipvt[j]
            wa1[j] = diag[lj] * (wa2[lj] / dxnorm)
        for j in range(n):
            wa1[j] /= sdiag[j]
            temp = wa1[j]
            if j != n - 1:
                for i in range(j + 1, n):
                    wa1[i] -= r[i + j * ldr] * temp
        temp = enorm(wa1, 0, n)
        parc = ((fp / delta) / temp) / temp
        if fp > 0.0:
            parl = _fmax(parl, par)
        if fp < 0.0:
            paru = _fmin(paru, par)
        par = _fmax(parl, par + parc)


# the scalars of a run between its pieces
_DELTA, _PAR, _FNORM, _XNORM, _GNORM, _PNORM, _ITER = 0, 1, 2, 3, 4, 5, 6


@njit(ieee_division=True)
def _outer(
    m: int,
    n: int,
    a: np.ndarray,
    x: np.ndarray,
    fvec: np.ndarray,
    ipvt: np.ndarray,
    diag: np.ndarray,
    qtf: np.ndarray,
    wa1: np.ndarray,
    wa2: np.ndarray,
    wa3: np.ndarray,
    wa4: np.ndarray,
    st: np.ndarray,
    factor: float,
    gtol: float,
) -> int:
    """``lmder``'s outer iteration from its Jacobian in ``a``: QR, scaling, ``Q^T f``, the gradient test.

    Returns ``info`` (4 or 0).
    """
    qrfac(m, n, a, ipvt, wa1, wa2, wa3)
    if st[_ITER] == 1.0:
        for j in range(n):
            diag[j] = wa2[j]
            if wa2[j] == 0.0:
                diag[j] = 1.0
        for j in range(n):
            wa3[j] = diag[j] * x[j]
        st[_XNORM] = enorm(wa3, 0, n)
        st[_DELTA] = factor * st[_XNORM]
        if st[_DELTA] == 0.0:
            st[_DELTA] = factor
    for i in range(m):
        wa4[i] = fvec[i]
    for j in range(n):
        if a[j + m * j] != 0.0:
            ssum = 0.0
            for i in range(j, m):
                ssum += a[i + m * j] * wa4[i]
            temp = -ssum / a[j + m * j]
            for i in range(j, m):
                wa4[i] += a[i + m * j] * temp
        a[j + m * j] = wa1[j]
        qtf[j] = wa4[j]
    fnorm = st[_FNORM]
    gnorm = 0.0
    if fnorm != 0.0:
        for j in range(n):
            lj = ipvt[j]
            if wa2[lj] != 0.0:
                ssum = 0.0
                for i in range(j + 1):
                    ssum += a[i + m * j] * (qtf[i] / fnorm)
                gnorm = _fmax(gnorm, abs(ssum / wa2[lj]))
    st[_GNORM] = gnorm
    if gnorm <= gtol:
        return 4
    for j in range(n):
        diag[j] = _fmax(diag[j], wa2[j])
    return 0


@njit(ieee_division=True)
def _trial(
    m: int,
    n: int,
    a: np.ndarray,
    x: np.ndarray,
    ipvt: np.ndarray,
    diag: np.ndarray,
    qtf: np.ndarray,
    wa1: np.ndarray,
    wa2: np.ndarray,
    wa3: np.ndarray,
    wa4: np.ndarray,
    st: np.ndarray,
) -> None:
    """``lmder``'s inner iteration up to the evaluation: the step ``wa1`` and the trial point ``wa2``."""
    st[_PAR] = lmpar(n, a, m, ipvt, diag, qtf, st[_DELTA], st[_PAR], wa1, wa2, wa3, wa4)
    for j in range(n):
        wa1[j] = -wa1[j]
        wa2[j] = x[j] + wa1[j]
        wa3[j] = diag[j] * wa1[j]
    st[_PNORM] = enorm(wa3, 0, n)
    if st[_ITER] == 1.0:
        st[_DELTA] = _fmin(st[_DELTA], st[_PNORM])


@njit(ieee_division=True)
def _judge(
    m: int,
    n: int,
    a: np.ndarray,
    x: np.ndarray,
    fvec: np.ndarray,
    ipvt: np.ndarray,
    diag: np.ndarray,
    wa1: np.ndarray,
    wa2: np.ndarray,
    wa3: np.ndarray,
    wa4: np.ndarray,
    st: np.ndarray,
    nfev: int,
    maxfev: int,
    ftol: float,
    xtol: float,
) -> tuple[int, bool]:
    """``lmder``'s inner iteration after the evaluation (``wa4``): the ratio, the step bound, acceptance and the tests.

    Returns ``(info, accepted)``; ``info`` 0 goes on.
    """
    fnorm = st[_FNORM]
    pnorm = st[_PNORM]
    par = st[_PAR]
    delta = st[_DELTA]
    fnorm1 = enorm(wa4, 0, m)
    if 0.1 * fnorm1 < fnorm:
        q = fnorm1 / fnorm
        actred = 1.0 - q * q
    else:
        actred = -1.0
    for j in range(n):
        wa3[j] = 0.0
        temp = wa1[ipvt[j]]
        for i in range(j + 1):
            wa3[i] += a[i + m * j] * temp
    temp1 = enorm(wa3, 0, n) / fnorm
    temp2 = (math.sqrt(par) * pnorm) / fnorm
    prered = temp1 * temp1 + temp2 * temp2 / 0.5
    dirder = -(temp1 * temp1 + temp2 * temp2)
    ratio = actred / prered if prered != 0.0 else 0.0
    if ratio <= 0.25:
        temp = (0.5 * dirder) / (dirder + 0.5 * actred) if actred < 0.0 else 0.5
        if 0.1 * fnorm1 >= fnorm or temp < 0.1:
            temp = 0.1
        delta = temp * _fmin(delta, pnorm / 0.1)
        par /= temp
    elif par == 0.0 or ratio >= 0.75:
        delta = pnorm / 0.5
        par *= 0.5
    st[_DELTA] = delta
    st[_PAR] = par
    accepted = ratio >= 0.0001
    if accepted:
        for j in range(n):
            x[j] = wa2[j]
            wa2[j] = diag[j] * x[j]
        for i in range(m):
            fvec[i] = wa4[i]
        st[_XNORM] = enorm(wa2, 0, n)
        st[_FNORM] = fnorm1
        st[_ITER] += 1.0
    xnorm = st[_XNORM]
    info = 0
    if abs(actred) <= ftol and prered <= ftol and 0.5 * ratio <= 1.0:
        info = 1
    if delta <= xtol * xnorm:
        info = 2
    if abs(actred) <= ftol and prered <= ftol and 0.5 * ratio <= 1.0 and info == 2:
        info = 3
    if info != 0:
        return info, accepted
    if nfev >= maxfev:
        info = 5
    if abs(actred) <= _EPSMCH and prered <= _EPSMCH and 0.5 * ratio <= 1.0:
        info = 6
    if delta <= _EPSMCH * xnorm:
        info = 7
    if st[_GNORM] <= _EPSMCH:
        info = 8
    return info, accepted


@njit(ieee_division=True)
def _load_jacobian(jac: np.ndarray, a: np.ndarray) -> None:
    """``jac`` (m, n), row-major, into MINPACK's column-major ``a`` (as scipy's wrapper transposes it)."""
    m, n = jac.shape
    for j in range(n):
        for i in range(m):
            a[i + m * j] = jac[i, j]
    a[m * n] = 0.0


@njit(ieee_division=True)
def _same_bits(x: np.ndarray, y: np.ndarray) -> bool:
    """``x.tobytes() == y.tobytes()``: the callbacks' cache test (a -0.0 is not 0.0)."""
    xi = x.view(np.int64)
    yi = y.view(np.int64)
    for i in range(xi.shape[0]):
        if xi[i] != yi[i]:
            return False
    return True


@njit(ieee_division=True)
def _jacobian_into(res: np.ndarray, h: np.ndarray, m: int, a: np.ndarray) -> None:
    """The forward-difference Jacobian from the evaluated sets' residuals, column-major.

    ``res`` rows 1..P against row 0.
    """
    n = h.shape[0]
    for k in range(m):
        for i in range(n):
            a[k + m * i] = (res[i + 1, k] - res[0, k]) / h[i]
    a[m * n] = 0.0


@njit(ieee_division=True)
def _known_index(x: np.ndarray, known_x: np.ndarray) -> int:
    """The row of ``known_x`` that is ``x`` bit for bit, or -1."""
    for k in range(known_x.shape[0]):
        if _same_bits(x, known_x[k]):
            return k
    return -1


@njit(ieee_division=True)
def _workspace(
    m: int, n: int, fvec: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The work arrays of ``lmder`` for ``m`` residuals and ``n`` parameters, and its state at the start.

    The state at the start: ``fvec``'s norm, iteration 1.
    """
    st = np.zeros(7)
    st[_FNORM] = enorm(fvec, 0, m)
    st[_ITER] = 1.0
    return (
        np.empty(m * n + 1),
        np.empty(n, dtype=np.int64),
        np.empty(n),
        np.empty(n),
        np.empty(n),
        np.empty(n),
        np.empty(n),
        np.empty(m),
        st,
    )


@njit(ieee_division=True)
def lm_search(
    u0: np.ndarray,
    maxfev: int,
    ftol: float,
    xtol: float,
    gtol: float,
    factor: float,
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
    known_x: np.ndarray,
    known_r: np.ndarray,
    known_jac: np.ndarray,
) -> tuple[bool, np.ndarray, np.ndarray, int, int]:
    """One local-stage start: ``lmder`` from ``u0`` on :func:`~running_load.model.msd_kernels.residuals_and_jacobian`.

    The evaluations are those of :class:`running_load.model.fitting.search._Objective` around scipy's
    ``lmder`` (through :func:`running_load.model.fitting.minpack.minpack_lm`): each new point is one
    batch of five parameter sets (the point and its forward differences), the Jacobian at an
    accepted point is the one its batch gave, and ``least_squares``' evaluation of the Jacobian
    at the answer counts when the answer is not the last point evaluated. Returns ``(ok, x,
    fvec, info, n_evaluations)``. A batch whose modes are ill-conditioned returns ``ok`` False
    with that point as ``x``: the caller evaluates it on the plain path (scipy's ``expm``, as the
    callbacks do), adds it to ``known_x`` (k, P), ``known_r`` (k, m) and ``known_jac`` (k, m, P),
    and runs the start again, which takes those values at that point (the earlier points
    again the same: the kernel is deterministic).

    Work that cannot change the result is left out: the four difference sets' residuals are
    computed only when MINPACK takes that point's Jacobian (not at a rejected trial, nor at the
    last point), and the Jacobian at the answer is counted, not recomputed (its value is
    unused). All five sets' modes are computed at every point, so ``ok`` is the batch's.

    Why hand-rolled: scipy's ``lmder`` with Python callbacks spends more in the callbacks'
    Python than in the arithmetic (see the module text); ``lab/benchmarks/bench_fit.py`` prints
    this kernel's share of a fit's time.
    """
    n = u0.shape[0]
    x = u0.copy()
    # the batch of the last point evaluated: its sets, modes and residuals
    h = np.empty(n)
    log_theta = np.empty((n + 1, n))
    theta = np.empty((n + 1, n))
    mu = np.empty((n + 1, 4), dtype=np.complex128)
    v = np.empty((n + 1, 4, 4), dtype=np.complex128)
    v_inv = np.empty((n + 1, 4, 4), dtype=np.complex128)
    z = np.empty(4, dtype=np.complex128)
    m = n_residuals(t.shape[0], cons.shape[0], hinge_scale, use_prior)
    res = np.empty((n + 1, m))
    ys = np.empty((n + 1, 4))
    work = residual_workspace(t.shape[0], cons.shape[0])
    n_eval = 5
    known = _known_index(x, known_x)  # the batch in hand: evaluated by the caller (its row), or -1
    if known >= 0:
        for i in range(m):
            res[0, i] = known_r[known, i]
    else:
        difference_sets(x, step, log_lo, log_span, h, log_theta, theta)
        if not modes_into(theta, cond_limit, mu, v, v_inv, z):
            return False, x, res[0], 0, n_eval
        residuals_into(
            mu,
            v,
            v_inv,
            theta,
            log_theta,
            0,
            1,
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
            work,
        )
    fvec = res[0].copy()
    last = x.copy()
    a, ipvt, diag, qtf, wa1, wa2, wa3, wa4, st = _workspace(m, n, fvec)
    nfev = 1
    info = 0
    if m < n or maxfev <= 0 or ftol < 0.0 or xtol < 0.0 or gtol < 0.0 or factor <= 0.0:
        return True, x, fvec, 0, n_eval
    while info == 0:
        # the Jacobian at x: the batch in hand is x's (the start, or the trial just accepted)
        if known >= 0:
            _load_jacobian(known_jac[known], a)
        else:
            residuals_into(
                mu,
                v,
                v_inv,
                theta,
                log_theta,
                1,
                n + 1,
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
                work,
            )
            _jacobian_into(res, h, m, a)
        info = _outer(m, n, a, x, fvec, ipvt, diag, qtf, wa1, wa2, wa3, wa4, st, factor, gtol)
        if info != 0:
            break
        while True:
            _trial(m, n, a, x, ipvt, diag, qtf, wa1, wa2, wa3, wa4, st)
            if not _same_bits(wa2, last):  # else the callbacks' cache: the batch in hand
                n_eval += 5
                known = _known_index(wa2, known_x)
                if known >= 0:
                    for i in range(m):
                        res[0, i] = known_r[known, i]
                else:
                    difference_sets(wa2, step, log_lo, log_span, h, log_theta, theta)
                    if not modes_into(theta, cond_limit, mu, v, v_inv, z):
                        return False, wa2.copy(), fvec, 0, n_eval
                    residuals_into(
                        mu,
                        v,
                        v_inv,
                        theta,
                        log_theta,
                        0,
                        1,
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
                        work,
                    )
                for j in range(n):
                    last[j] = wa2[j]
            nfev += 1
            for i in range(m):
                wa4[i] = res[0, i]
            info, accepted = _judge(m, n, a, x, fvec, ipvt, diag, wa1, wa2, wa3, wa4, st, nfev, maxfev, ftol, xtol)
            if info != 0 or accepted:
                break
    if not _same_bits(x, last):
        n_eval += 5  # least_squares' Jacobian at the answer: a point evaluated before, its value unused
    return True, x, fvec, info, n_eval


@njit(ieee_division=True)
def lm_hinged(
    a_rows: np.ndarray,
    grf: np.ndarray,
    y0: np.ndarray,
    rhs: np.ndarray,
    weight: float,
    maxfev: int,
    ftol: float,
    xtol: float,
    gtol: float,
) -> tuple[np.ndarray, np.ndarray, int]:
    """``lmder`` on :func:`~running_load.model.msd_kernels.hinged_residuals` and its Jacobian from ``y0``.

    Returns ``(y, fvec, info)``. The final solve of the initial state
    (:func:`running_load.model.fitting.problem._final_initial_state`), ``factor`` 100 as there.
    """
    factor = 100.0
    n = y0.shape[0]
    x = y0.copy()
    fvec = hinged_residuals(a_rows, grf, x, rhs, weight)
    m = fvec.shape[0]
    if m < n or maxfev <= 0 or ftol < 0.0 or xtol < 0.0 or gtol < 0.0:
        return x, fvec, 0
    a, ipvt, diag, qtf, wa1, wa2, wa3, wa4, st = _workspace(m, n, fvec)
    nfev = 1
    info = 0
    while info == 0:
        _load_jacobian(hinged_jacobian(a_rows, grf, x, weight), a)
        info = _outer(m, n, a, x, fvec, ipvt, diag, qtf, wa1, wa2, wa3, wa4, st, factor, gtol)
        if info != 0:
            break
        while True:
            _trial(m, n, a, x, ipvt, diag, qtf, wa1, wa2, wa3, wa4, st)

            r_t = hinged_residuals(a_rows, grf, wa2, rhs, weight)
            nfev += 1
            for i in range(m):
                wa4[i] = r_t[i]
            info, accepted = _judge(m, n, a, x, fvec, ipvt, diag, wa1, wa2, wa3, wa4, st, nfev, maxfev, ftol, xtol)
            if info != 0 or accepted:
                break
    return x, fvec, info


@njit(ieee_division=True)
def final_state(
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
    constrained: bool,
    w_final: float,
    f_measured: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float, int]:
    """The fit's result at the chosen dynamics in one call.

    Returns ``(initial state, trunk model, force, trunk MSE, cost, info)``.

    ``theta``/``log_theta`` are ``(1, 4)``, ``mu``, ``v``, ``v_inv`` their modes. The steps of
    :meth:`running_load.model.fitting.MsdFitter._finish`: the initial offset of
    :func:`~running_load.model.msd_kernels.residuals_from_modes`, the response basis
    (:func:`~running_load.model.msd_kernels.basis_from_modes`), for the constrained objective
    :func:`running_load.model.fitting.problem._final_initial_state`'s re-solve with the final
    non-negativity weight (:func:`lm_hinged`, ``maxfev`` 400, tolerances 1e-10 / 1e-10 / 1e-8,
    only while the force dips below zero), then the state (offset plus the static equilibrium),
    the model's trunk specific force and force per kg on ``t``, the mean squared trunk residual
    against ``f_measured`` and the cost ``0.5 |r|^2``. ``info`` is MINPACK's (-1: no re-solve);
    outside 1-5 the caller raises as that function does.
    Why: in Python those steps are about 30 numpy calls, closures and result arithmetic around
    three kernels, whose overhead exceeds the arithmetic. Sums run in order here (numpy's matmul
    and mean block theirs): the two paths agree to rounding.
    """
    res_all, ys = residuals_from_modes(
        mu, v, v_inv, theta, log_theta, t, trunk_scale, cons, rhs, hinge_scale, prior_centre, prior_scale, use_prior
    )
    trunk, grf = basis_from_modes(mu[0], v[0], v_inv[0], theta[0], t)
    n = t.shape[0]
    y = ys[0].copy()
    res = res_all[0]
    info = -1
    if constrained:
        m_c = cons.shape[0]
        a = np.empty((n + m_c, 4))
        for k in range(n):
            for c in range(4):
                a[k, c] = trunk[k, c] * trunk_scale
        for r in range(m_c):
            for c in range(4):
                s = 0.0
                for k in range(n):
                    s += cons[r, k] * grf[k, c]
                a[n + r, c] = s
        dips = False
        for k in range(n):
            s = 0.0
            for c in range(4):
                s += grf[k, c] * y[c]
            dips |= G + s < 0.0
        if w_final > 0 and dips:
            y_lm, _f, info = lm_hinged(a, grf, y, rhs, w_final, 100 * 4, 1e-10, 1e-10, 1e-8)
            if info < 1 or info > 5:
                return y, y, y, math.nan, math.nan, info
            finite = True
            for c in range(4):
                finite &= math.isfinite(y_lm[c])
            if finite:
                y = y_lm
        # the residuals at the final state: the rows and the hinge (zeros where it has no weight) as the
        # re-solve saw them, then the prior's, which does not move with the state
        res = hinged_residuals(a, grf, y, rhs, hinge_scale)
        if use_prior:
            prior = np.empty(4)
            for j in range(4):
                prior[j] = (log_theta[0, j] - prior_centre[j]) * prior_scale[j]
            res = np.concatenate((res, prior))
    cost = 0.0
    for k in range(res.shape[0]):
        cost += res[k] * res[k]
    # msd.equilibrium_state's arithmetic: both springs carry the body's weight
    lam, w1_sq, w2_sq = theta[0, 0], theta[0, 1], theta[0, 2]
    x_eq2 = G * (1.0 + lam) / w2_sq
    x0 = np.empty(4)
    x0[0] = y[0] + (G / w1_sq + x_eq2)
    x0[1] = y[1] + 0.0
    x0[2] = y[2] + x_eq2
    x0[3] = y[3] + 0.0
    trunk_sf = np.empty(n)
    force = np.empty(n)
    sq = 0.0
    for k in range(n):
        st = 0.0
        sg = 0.0
        for c in range(4):
            st += trunk[k, c] * y[c]
            sg += grf[k, c] * y[c]
        trunk_sf[k] = G - st
        force[k] = G + sg
        d = trunk_sf[k] - f_measured[k]
        sq += d * d
    return x0, trunk_sf, force, sq / n, 0.5 * cost, info


__all__ = ["enorm", "final_state", "lm_hinged", "lm_search", "lmpar", "qrfac", "qrsolv"]
