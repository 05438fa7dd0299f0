"""The per-step fit: recovery on simulated stances, the constraints, multi-start agreement, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.errors import (
    ConstantSignalError,
    NonFiniteInputError,
    SaturatedSignalError,
    SettingsError,
    StanceTooShortError,
    TooFewSamplesError,
)
from running_load.model import (
    MsdFitter,
    MsdParameters,
    ParameterPrior,
    make_model,
    simulate,
)
from running_load.model.msd import equilibrium_state
from running_load.signal.stance import PreparedStance, Stance

TRUE = MsdParameters(9.0, 450.0, 9000.0, 0.6)


def _synthetic_stance(noise_mps2: float, seed: int = 0) -> tuple[PreparedStance, np.ndarray, float]:
    """A simulated stance: touch-down with both springs unloaded, falling at 0.9 m/s."""
    rng = np.random.default_rng(seed)
    x0 = np.array([0.0, 0.9, 0.0, 0.9])
    t_dense = np.linspace(0, 0.4, 4001)
    out = simulate(TRUE, x0, t_dense)
    # toe-off: the force returns to zero after its peak
    k_peak = int(np.argmax(out.grf_per_kg))
    k_to = k_peak + int(np.argmax(out.grf_per_kg[k_peak:] <= 0))
    tc = float(t_dense[k_to])
    dt = 1 / 250
    t = np.append(np.arange(0, tc - 1e-9, dt), tc)
    clean = simulate(TRUE, x0, t)
    f = clean.trunk_specific_force_mps2 + rng.normal(0, noise_mps2, len(t))
    return PreparedStance(t, f, dt, tc), clean.grf_per_kg, tc


def test_seed_fit_reaches_the_noise_level() -> None:
    noise = 0.3
    prep, _, _ = _synthetic_stance(noise)
    fit = MsdFitter(objective="seed", prior=ParameterPrior(weight=0.0), n_starts=2).fit(prep)
    # 8 parameters fitted to ~60 samples: the residual is the noise, reduced by the dof used
    dof = np.sqrt((len(prep.t_s) - 8) / len(prep.t_s))
    assert fit.trunk_rmse_mps2 == pytest.approx(noise * dof, rel=0.25)


def test_noise_free_fit_recovers_trunk_and_force() -> None:
    prep, grf_true, tc = _synthetic_stance(0.0)
    step = tc + 0.12
    fit = MsdFitter(objective="seed", prior=ParameterPrior(weight=0.0), n_starts=2, max_nfev=200, tolerance=1e-10).fit(
        prep, step
    )
    assert fit.trunk_rmse_mps2 < 1e-3 * G
    # the trunk determines the force when the model is exact
    assert np.sqrt(np.mean((fit.grf_per_kg - grf_true) ** 2)) / G < 0.02
    # and the initial state it found is the simulated one: the two masses fall at 0.9 m/s
    np.testing.assert_allclose(fit.initial_state[[1, 3]], 0.9, atol=0.05)


def test_constrained_fit_honours_its_constraints(shared_trials) -> None:
    from running_load.evaluation import reference_stances

    stances = reference_stances(shared_trials[3])[:6]
    con = make_model("msd")
    seed = make_model("msd", objective="seed", prior=ParameterPrior(weight=0.0))
    imp_err_con, imp_err_seed, edge_con, neg_con = [], [], [], []
    for rs in stances:
        e = con.estimate(rs.stance)
        s = seed.estimate(rs.stance)
        target = G * rs.stance.step_time_s
        imp_err_con.append(abs(np.trapezoid(e.grf_per_kg, e.t_s) - target) / target)
        imp_err_seed.append(abs(np.trapezoid(s.grf_per_kg, s.t_s) - target) / target)
        edge_con.append(max(abs(e.grf_per_kg[0]), abs(e.grf_per_kg[-1])) / G)
        neg_con.append(-min(e.grf_per_kg.min(), 0) / G)
    assert np.median(imp_err_con) < 0.03  # impulse within 3 % of body weight x step time
    assert np.median(imp_err_seed) > 2 * np.median(imp_err_con)  # the paper's objective does not
    assert max(edge_con) < 0.25  # force near zero at touch-down and toe-off (BW)
    assert max(neg_con) < 0.1  # never markedly negative (BW)


def test_result_does_not_depend_on_one_lucky_start(shared_trials) -> None:
    from running_load.evaluation import reference_stances

    """The grid's best point starts the local search near the optimum that more starts find."""
    for rs in reference_stances(shared_trials[6])[:6]:
        one = make_model("msd", n_starts=1).estimate(rs.stance)
        four = make_model("msd", n_starts=4).estimate(rs.stance)
        assert one.params["cost"] <= 1.05 * four.params["cost"]
        # more starts: no worse. The starts are ranked by the search's cost, the reported cost is
        # after the final non-negativity solve, so with the 12-evaluation budget they may differ a little
        assert four.params["cost"] <= one.params["cost"] * (1 + 1e-2)
        rmse = np.sqrt(np.mean((one.grf_per_kg - four.grf_per_kg) ** 2)) / G
        assert rmse < 0.1, rmse


def test_bounds_are_respected() -> None:
    prep, _, tc = _synthetic_stance(0.5, seed=3)
    fitter = MsdFitter()
    fit = fitter.fit(prep, tc + 0.1)
    lo, hi = fitter.bounds.arrays()
    theta = fit.params.as_array()
    assert np.all(theta >= lo * (1 - 1e-9)) and np.all(theta <= hi * (1 + 1e-9))


def _stance(f: np.ndarray, rate: float = 500.0, **kw) -> Stance:
    t = np.arange(len(f)) / rate
    return Stance(t, f, kw.pop("td", 0.02), kw.pop("to", t[-1] - 0.02), kw.pop("step", 0.35), **kw)


def _good_signal(n: int = 150) -> np.ndarray:
    return G * (1 + 1.5 * np.sin(np.linspace(0, np.pi, n)))


def test_nan_is_refused_with_its_index() -> None:
    f = _good_signal()
    f[40] = np.nan
    with pytest.raises(NonFiniteInputError, match="index 40"):
        make_model("msd").estimate(_stance(f))


def test_too_few_samples() -> None:
    f = _good_signal(100)
    with pytest.raises(TooFewSamplesError, match="samples"):
        make_model("msd").estimate(_stance(f, rate=60.0, td=0.02, to=0.12))


def test_constant_signal() -> None:
    with pytest.raises(ConstantSignalError, match="constant"):
        make_model("msd").estimate(_stance(np.full(150, 12.0)))


def test_stance_shorter_than_the_model_resolves() -> None:
    with pytest.raises(StanceTooShortError, match="ms"):
        make_model("msd").estimate(_stance(_good_signal(), td=0.10, to=0.13))


def test_saturated_stance() -> None:
    with pytest.raises(SaturatedSignalError, match="%"):
        make_model("msd").estimate(_stance(_good_signal(), extra={"saturated_fraction": 0.5}))


@pytest.mark.parametrize(
    "name,settings,match",
    [
        ("msd", {"objective": "gradient"}, "objective"),
        ("knee", {}, "unknown model"),
        ("direct", {"objective": "seed"}, "no setting"),
        ("msd", {"cutoff_hz": float("nan")}, "cutoff_hz"),
        ("msd", {"n_starts": 0}, "n_starts"),
    ],
)
def test_bad_settings_are_named(name: str, settings: dict, match: str) -> None:
    with pytest.raises(SettingsError, match=match):
        make_model(name, **settings)


def test_step_time_shorter_than_contact_is_refused_by_the_fitter() -> None:
    prep, _, tc = _synthetic_stance(0.1)
    with pytest.raises(SettingsError, match="step_time_s"):
        MsdFitter().fit(prep, tc * 0.5)


def test_equilibrium_signal_fits_to_standing_force() -> None:
    """A stance whose trunk reads exactly g stays at body weight: no invented dynamics."""
    p = MsdParameters(10.0, 400.0, 9000.0, 0.7)
    t = np.append(np.arange(0, 0.2, 1 / 250), 0.2)
    out = simulate(p, equilibrium_state(p.as_array()), t)
    assert np.allclose(out.grf_per_kg, G)


def test_longer_contacts_share_the_grown_grid_bases() -> None:
    """Contacts past ``max_contact_s`` of several lengths reuse one grown set of grid bases (a rebuild is ~10 ms)."""
    from running_load.model.fitting.fitter import _grid_bases

    prep, _, _ = _synthetic_stance(0.05)
    fitter = MsdFitter(max_contact_s=0.1)  # shorter than the synthetic contact: every fit needs more samples
    _grid_bases.cache_clear()
    fits = []
    for n_cut in (0, 3, 7, 11):  # four contact lengths, all past the cached span
        n = len(prep.t_s) - n_cut
        cut = PreparedStance(prep.t_s[:n], prep.f_vertical_mps2[:n], prep.dt_s, float(prep.t_s[n - 1]))
        fits.append(fitter.fit(cut))
    assert all(f.success or np.isfinite(f.cost) for f in fits)
    assert _grid_bases.cache_info().misses == 1
