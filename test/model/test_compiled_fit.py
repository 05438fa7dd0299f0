"""The compiled fit against the plain path (numpy and scipy's MINPACK, where numba is missing), and numba's cache.

The two paths do the same arithmetic in another order: a residual differs by ~1e-14. MINPACK
stops where an iteration no longer reduces the cost by its tolerance (``MsdFitter.tolerance``,
1e-4 relative), so the two stop within that of each other; a search that the evaluation budget
(``max_nfev``) ends can stop an iteration apart. The stated agreement:

* events, stamps, stance windows and errors equal; the flags equal but for FIT_FAILED (the budget
  reached on one path and not the other);
* every feature and fitted parameter within :data:`STOP_REL_TOL` relative on all but
  :data:`BUDGET_SHARE` of the steps, and within :data:`BUDGET_REL_TOL` on every step; the force
  curve likewise, relative to its peak.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from running_load import compiled
from running_load.model import make_model
from running_load.pipeline.steps import StepPipeline, StepResult
from running_load.segmentation import DetectorSettings, StanceDetector
from running_load.signal.stance import StanceFlag
from running_load.signal.synthetic import rotation_matrix, running_stream

pytestmark = pytest.mark.skipif(not compiled.ENABLED, reason="RUNNING_LOAD_COMPILED=0: no kernel to compare")


#: MINPACK's relative tolerance (MsdFitter.tolerance): where the two paths' searches stop
STOP_REL_TOL = 1e-4


#: a search that the evaluation budget ended: the paths may stop an iteration apart
BUDGET_REL_TOL = 1e-2


#: the share of steps allowed beyond STOP_REL_TOL (on the shared recordings: 4 of 2066 detected stances)
BUDGET_SHARE = 0.01


@pytest.fixture
def reference_path(monkeypatch):
    """A callable that runs ``fn`` on the plain path (the kernels are bypassed at call time)."""

    def run(fn, *args, **kwargs):
        monkeypatch.setattr(compiled, "ENABLED", False)
        try:
            return fn(*args, **kwargs)
        finally:
            monkeypatch.setattr(compiled, "ENABLED", True)

    return run


def _rel(a: float, b: float, scale: float) -> float:
    if math.isnan(a) or math.isnan(b):
        return 0.0 if math.isnan(a) and math.isnan(b) else math.inf
    return abs(a - b) / max(abs(a), abs(b), scale)


def _assert_same_steps(fast: list[StepResult], plain: list[StepResult]) -> None:
    """The stated agreement (the module's docstring) between the two paths' steps."""
    assert len(fast) == len(plain) > 0
    worst: list[float] = []
    for f, p in zip(fast, plain):
        assert f.stance.touchdown_s == p.stance.touchdown_s and f.stance.toeoff_s == p.stance.toeoff_s
        assert np.array_equal(f.stance.t_s, p.stance.t_s)
        assert f.flags & ~StanceFlag.FIT_FAILED == p.flags & ~StanceFlag.FIT_FAILED and f.error == p.error
        if p.estimate is None:
            assert f.estimate is None
            continue
        assert f.estimate is not None and f.features is not None and p.features is not None
        peak = float(np.max(np.abs(p.estimate.grf_per_kg)))
        step = [float(np.max(np.abs(f.estimate.grf_per_kg - p.estimate.grf_per_kg))) / peak]
        step += [_rel(f.features.as_dict()[k], v, 1e-9) for k, v in p.features.as_dict().items()]
        # the initial state crosses zero: relative to 0.1 m or m/s
        step += [_rel(f.estimate.params[k], v, 0.1) for k, v in p.estimate.params.items() if k != "n_evaluations"]
        worst.append(max(step))
    w = np.array(worst)
    assert float(w.max()) <= BUDGET_REL_TOL, float(w.max())
    assert int(np.sum(w > STOP_REL_TOL)) <= BUDGET_SHARE * len(w), np.sort(w)[-10:]
    flags_apart = sum((f.flags ^ p.flags) & StanceFlag.FIT_FAILED != 0 for f, p in zip(fast, plain))
    assert flags_apart <= BUDGET_SHARE * len(fast)


def _steps(t: np.ndarray, acc: np.ndarray, model_name: str = "msd") -> list[StepResult]:
    pipe = StepPipeline(StanceDetector(DetectorSettings()), make_model(model_name), 70.0)
    return pipe.push_many(t, acc)


def test_fit_kernel_gives_the_reference_steps_on_the_shared_recordings(
    shared_trials, reference_path, monkeypatch
) -> None:
    from running_load.evaluation import reference_stances
    from running_load.model.fitting import search
    from running_load.pipeline.steps import estimate_step

    calls = []
    kernel = search.lm_search

    def counted(*a):
        out = kernel(*a)
        calls.append(out[0])
        return out

    monkeypatch.setattr(search, "lm_search", counted)
    model = make_model("msd")
    stances = [rs.stance for tr in shared_trials for rs in reference_stances(tr)]  # all 319
    assert len(stances) > 300
    fast = [estimate_step(s, model, 76.8) for s in stances]
    # the local stage's kernel ran and took its compiled modes (no silent fallback to the plain
    # path): a point with an ill-conditioned batch of modes is evaluated on the plain path and the
    # search run again (one call more: 7 of the 319 here)
    assert sum(calls) == len(stances) and len(calls) - sum(calls) < 0.05 * len(stances), (len(calls), sum(calls))
    n_fast = len(calls)
    plain = [reference_path(estimate_step, s, model, 76.8) for s in stances]
    assert len(calls) == n_fast
    _assert_same_steps(fast, plain)


@pytest.mark.parametrize("model_name", ["three_mass", "msd_impact"])
def test_other_fitted_models_give_the_reference_steps(shared_trials, reference_path, model_name: str) -> None:
    # models fitted by the same machinery with another LtiSystem: the grid kernel serves any state size
    from running_load.evaluation import reference_stances
    from running_load.pipeline.steps import estimate_step

    model = make_model(model_name)
    stances = [rs.stance for tr in shared_trials for rs in reference_stances(tr)][::25]
    fast = [estimate_step(s, model, 76.8) for s in stances]
    _assert_same_steps(fast, [reference_path(estimate_step, s, model, 76.8) for s in stances])


def test_fit_kernel_gives_the_reference_steps_on_property_streams(reference_path) -> None:
    # the hypothesis test's kinds of stream: tilted, in g, with a gap, a short fast stream
    base = running_stream(duration_s=6.0, seed=5)
    tilted = base.accel_mps2 @ rotation_matrix("x", 35.0).T
    keep = np.ones(len(base.t_s), bool)
    keep[1500:1600] = False
    streams = [
        (base.t_s, base.accel_mps2),
        (base.t_s, tilted / 9.80665),
        (base.t_s[keep], base.accel_mps2[keep]),
    ]
    fast_stream = running_stream(duration_s=4.0, seed=9, contact_s=0.18, step_s=0.3, peak_bw=2.9)
    streams.append((fast_stream.t_s, fast_stream.accel_mps2))
    for t, acc in streams:
        _assert_same_steps(_steps(t, acc), reference_path(_steps, t, acc))


def test_sosfiltfilt_kernel_is_scipys() -> None:
    import scipy.signal

    from running_load.signal.filters import lowpass_sos, sosfiltfilt

    rng = np.random.default_rng(3)
    checked = 0
    for order, cutoff_hz, rate_hz in ((2, 20.0, 500.0), (2, 5.0, 120.0), (4, 30.0, 250.0), (4, 60.0, 250.0)):
        sos = lowpass_sos(order, cutoff_hz, rate_hz)
        for n in (16, 17, 31, 40, 100, 257, 1200):
            if n <= 3 * (2 * len(sos) + 1):
                continue
            x = rng.normal(10.0, 5.0, n) + np.linspace(0, 30, n)
            np.testing.assert_allclose(sosfiltfilt(sos, x), scipy.signal.sosfiltfilt(sos, x), rtol=1e-12, atol=1e-12)
            checked += 1
    assert checked > 20
    with pytest.raises(ValueError):  # too short: scipy's own error
        sosfiltfilt(lowpass_sos(2, 20.0, 500.0), np.ones(9))


def test_modes_kernel_gives_the_exact_propagator_across_the_bounds() -> None:
    # the closed-form modes (quartic roots, eigenvectors) against scipy's expm of the state matrix
    import scipy.linalg

    from running_load.model import MsdBounds
    from running_load.model.msd import MODAL_COND_LIMIT, state_matrix
    from running_load.model.msd_kernels import modes

    lo, hi = (np.log(b) for b in MsdBounds().arrays())
    rng = np.random.default_rng(7)
    theta = np.exp(lo + (hi - lo) * rng.random((400, 4)))
    checked = 0
    for th in theta:
        mu, v, v_inv, ok = modes(th[None, :], MODAL_COND_LIMIT)
        if not ok:
            continue
        for t in (0.005, 0.1, 0.35):
            ref = scipy.linalg.expm(state_matrix(th) * t)
            got = ((v[0] * np.exp(mu[0] * t)) @ v_inv[0]).real
            assert np.max(np.abs(got - ref)) <= 1e-10 * np.max(np.abs(ref))
        checked += 1
    assert checked > 390  # the rest (near-critical damping) take the plain path


@pytest.mark.parametrize("n_starts", [1, 3])
def test_pruned_grid_keeps_the_full_scorings_best_points(shared_trials, reference_path, n_starts: int) -> None:
    from running_load.evaluation import reference_stances
    from running_load.model import MsdFitter
    from running_load.model.fitting import ConstraintWeights, ParameterPrior
    from running_load.model.fitting.problem import _Problem
    from running_load.constants import STANDARD_GRAVITY_MPS2 as G
    from running_load.signal.stance import prepare_stance

    fitter = MsdFitter(n_starts=n_starts)
    stances = [rs.stance for tr in shared_trials for rs in reference_stances(tr)][::9]
    for stance in stances:
        prep = prepare_stance(stance, 10.0, 250.0)
        prob = _Problem(
            prep.t_s, G - prep.f_vertical_mps2, stance.step_time_s, True, ConstraintWeights(), ParameterPrior()
        )
        fast = fitter._global_stage(prob, prep.dt_s)
        assert np.array_equal(fast, reference_path(fitter._global_stage, prob, prep.dt_s))


#: the compiled local search against scipy's MINPACK with the same residual kernels: measured 0.0
#: (bitwise the same iterates) on the 319 shared stances and the synthetic streams
LM_REL_TOL = 1e-9


@pytest.fixture
def scipy_lmder(monkeypatch):
    """A callable that runs ``fn`` with scipy's ``lmder`` and Python callbacks (the search and the final solve)."""
    from running_load.model.fitting import fitter as fitting, problem, search
    from running_load.model.msd_kernels import hinged_jacobian, hinged_residuals

    def hinged_by_scipy(a, grf, y0, rhs, weight, maxfev, ftol, xtol, gtol):
        sol = fitting.minpack_lm(
            lambda y: hinged_residuals(a, grf, y, rhs, weight),
            lambda y: hinged_jacobian(a, grf, y, weight),
            y0,
            maxfev,
            ftol,
            xtol,
            gtol,
        )
        return sol.x, sol.fun, 1

    def search_by_scipy(self, u0, max_nfev, tol):
        return fitting.minpack_lm(self.fun, self.jac, u0, max_nfev, tol, tol, tol)

    def run(fn, *args, **kwargs):
        with monkeypatch.context() as m:
            m.setattr(search._Objective, "search", search_by_scipy)
            m.setattr(problem, "lm_hinged", hinged_by_scipy)
            # the result stage step by step, so that its re-solve of the initial state is scipy's too
            m.setattr(fitting.MsdFitter, "_finish", fitting.MsdFitter._finish_staged)
            return fn(*args, **kwargs)

    return run


def _lm_difference(fast, ref) -> float:
    """The largest relative difference of two fits (parameters, initial state, cost, force).

    Asserts what must be equal.
    """
    assert fast.n_evaluations == ref.n_evaluations
    assert fast.success == ref.success and fast.message == ref.message
    worst = 0.0
    for a, b in (
        (fast.params.as_array(), ref.params.as_array()),
        (fast.initial_state, ref.initial_state),
        (fast.cost, ref.cost),
    ):
        worst = max(worst, float(np.max(np.abs(np.subtract(a, b)) / np.maximum(np.abs(b), 1e-3))))
    peak = float(np.max(np.abs(ref.grf_per_kg)))
    return max(worst, float(np.max(np.abs(fast.grf_per_kg - ref.grf_per_kg))) / peak)


def test_compiled_lm_takes_scipys_steps_on_the_shared_recordings(shared_trials, scipy_lmder) -> None:
    from running_load.evaluation import reference_stances
    from running_load.model import MsdFitter
    from running_load.model.fitting import search
    from running_load.signal.stance import prepare_stance

    fitter = MsdFitter()
    searched = []
    kernel = search.lm_search

    def counted(*a):
        out = kernel(*a)
        searched.append((out[0], len(a[-3])))  # ok, and how many points the plain path evaluated
        return out

    worst = 0.0
    stances = [rs.stance for tr in shared_trials for rs in reference_stances(tr)]
    for stance in stances:
        prep = prepare_stance(stance, 10.0, 250.0)
        step = (
            stance.balance_period_s
            if stance.balance_period_s and stance.balance_period_s > prep.contact_time_s
            else None
        )
        search.lm_search = counted
        try:
            fast = fitter.fit(prep, step)
        finally:
            search.lm_search = kernel
        worst = max(worst, _lm_difference(fast, scipy_lmder(fitter.fit, prep, step)))
    assert worst <= LM_REL_TOL, worst
    # the compiled search ran; some starts met ill-conditioned modes, whose points the plain
    # path evaluated for the kernel (the same steps: the comparison above covers them)
    assert sum(ok for ok, _ in searched) >= len(stances)
    assert 0 < sum(1 for ok, k in searched if ok and k) < 0.05 * len(stances)


def test_compiled_lm_takes_scipys_steps_on_property_streams(scipy_lmder) -> None:
    from running_load.model import MsdFitter, ParameterPrior
    from running_load.signal.stance import prepare_stance

    base = running_stream(duration_s=6.0, seed=5)
    fast_stream = running_stream(duration_s=4.0, seed=9, contact_s=0.18, step_s=0.3, peak_bw=2.9)
    stances = [
        d.stance for s in (base, fast_stream) for d in StanceDetector(DetectorSettings()).push_many(s.t_s, s.accel_mps2)
    ]
    assert len(stances) > 20
    fitters = [
        MsdFitter(),
        MsdFitter(objective="seed", prior=ParameterPrior(weight=0.0), n_starts=2),
        MsdFitter(max_nfev=40, tolerance=1e-8),
    ]
    for fitter in fitters:
        for stance in stances:
            prep = prepare_stance(stance, 10.0, 250.0)
            step = (
                stance.balance_period_s
                if stance.balance_period_s and stance.balance_period_s > prep.contact_time_s
                else None
            )
            assert _lm_difference(fitter.fit(prep, step), scipy_lmder(fitter.fit, prep, step)) <= LM_REL_TOL


def test_result_kernel_gives_the_staged_result(shared_trials, monkeypatch) -> None:
    """``final_state`` (the result stage in one kernel) against its steps one by one.

    On the shared and the property stances.
    """
    from running_load.evaluation import reference_stances
    from running_load.model import MsdFitter, ParameterPrior
    from running_load.model.fitting import fitter as fitting
    from running_load.signal.stance import prepare_stance

    base = running_stream(duration_s=6.0, seed=5)
    stances = [rs.stance for tr in shared_trials for rs in reference_stances(tr)]
    stances += [d.stance for d in StanceDetector(DetectorSettings()).push_many(base.t_s, base.accel_mps2)]
    kernel_calls = []
    kernel = fitting.final_state

    def counted(*a):
        out = kernel(*a)
        kernel_calls.append(out[-1])
        return out

    worst = 0.0
    for fitter in (MsdFitter(), MsdFitter(objective="seed", prior=ParameterPrior(weight=0.0))):
        for stance in stances:
            prep = prepare_stance(stance, 10.0, 250.0)
            step = (
                stance.balance_period_s
                if stance.balance_period_s and stance.balance_period_s > prep.contact_time_s
                else None
            )
            with monkeypatch.context() as m:
                m.setattr(fitting, "final_state", counted)
                fast = fitter.fit(prep, step)
            with monkeypatch.context() as m:
                m.setattr(fitting.MsdFitter, "_finish", fitting.MsdFitter._finish_staged)
                staged = fitter.fit(prep, step)
            worst = max(worst, _lm_difference(fast, staged))
            assert math.isclose(fast.trunk_mse_mps2sq, staged.trunk_mse_mps2sq, rel_tol=LM_REL_TOL)
    assert worst <= LM_REL_TOL, worst
    # the kernel ran on (nearly) every stance, and its re-solve of the initial state on some
    assert len(kernel_calls) > 1.9 * len(stances) and any(info > 0 for info in kernel_calls)
