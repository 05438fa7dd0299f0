"""Each step's 95 % intervals: the model's fit, the shipped constants, the union without a site, the confidence."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from running_load.features import intervals as iv
from running_load.features.interval_constants import INTERVAL_CONSTANTS
from running_load.features.loading import compute_features
from running_load.features.step_metrics import METRIC_FIELDS, compute_step_metrics
from running_load.signal.stance import STANCE_CUES, STANCE_SITES, Stance, StanceFlag, stance_code


def _step(site: str = "pelvis", flags: StanceFlag = StanceFlag.NONE, spread_s: float = 0.005):
    t = np.arange(-0.05, 0.30, 0.002)
    grf = np.where((t >= 0) & (t <= 0.25), 2.3 * 9.80665 * np.sin(np.pi * np.clip(t, 0, 0.25) / 0.25), 0.0)
    stance = Stance(
        t_s=t,
        f_vertical_mps2=grf,
        touchdown_s=0.0,
        toeoff_s=0.25,
        step_time_s=0.33,
        flags=flags,
        extra={
            "sensor_site_code": stance_code(STANCE_SITES, site),
            "toeoff_cue_code": stance_code(STANCE_CUES, "edge"),
            "cue_spread_s": spread_s,
        },
    )
    features = compute_features(t, grf, 0.25, 0.33, 70.0)
    return stance, features


def test_shipped_constants_fit_the_predictors() -> None:
    assert set(INTERVAL_CONSTANTS) == set(iv.FEATURES)
    for coef, q_lo, q_hi in INTERVAL_CONSTANTS.values():
        assert len(coef) == len(iv.PREDICTORS) and q_lo < 0 < q_hi


def test_every_interval_holds_its_estimate_and_is_a_step_field() -> None:
    stance, features = _step()
    m = compute_step_metrics(stance, features, StanceFlag.NONE, 1.2)
    assert set(iv.INTERVAL_FIELDS) <= set(METRIC_FIELDS)
    for feature in iv.FEATURES:
        lo, hi = getattr(m, f"{feature}_ci95_lo"), getattr(m, f"{feature}_ci95_hi")
        assert lo < getattr(features, feature) < hi, feature
    # the contact time's interval is tens of ms, the active peak's a few to twenty percent
    assert 0.005 < (m.contact_time_s_ci95_hi - m.contact_time_s_ci95_lo) / 2 < 0.06
    assert 0.02 < (m.active_peak_bw_ci95_hi - m.active_peak_bw_ci95_lo) / 2 / features.active_peak_bw < 0.25
    assert 0.0 < m.confidence < 1.0


def test_without_a_declared_site_the_interval_is_the_union_of_both_sites() -> None:
    out = {}
    for site in ("pelvis", "upper_back", "auto"):
        stance, features = _step(site)
        out[site] = iv.step_intervals(stance, StanceFlag.NONE, 1.2, features)
    for feature in iv.FEATURES:
        lo, hi = f"{feature}_ci95_lo", f"{feature}_ci95_hi"
        assert out["auto"][lo] == min(out["pelvis"][lo], out["upper_back"][lo])
        assert out["auto"][hi] == max(out["pelvis"][hi], out["upper_back"][hi])


def test_a_doubtful_step_gets_a_wider_interval_and_a_lower_confidence() -> None:
    stance, features = _step()
    clean = compute_step_metrics(stance, features, StanceFlag.NONE, 1.0)
    doubtful_stance, _ = _step(spread_s=0.06)
    doubtful = compute_step_metrics(doubtful_stance, features, StanceFlag.NONE, 4.0)
    width = lambda m: m.contact_time_s_ci95_hi - m.contact_time_s_ci95_lo  # noqa: E731
    assert width(doubtful) > 1.2 * width(clean)
    assert doubtful.confidence < clean.confidence


def test_an_implausible_step_has_no_interval_and_no_confidence() -> None:
    stance, features = _step()
    m = compute_step_metrics(stance, features, StanceFlag.IMPLAUSIBLE, 1.0)
    assert all(math.isnan(getattr(m, f)) for f in iv.INTERVAL_FIELDS) and m.confidence == 0.0


def test_the_fit_covers_95_percent_of_new_groups_where_the_scale_depends_on_a_predictor() -> None:
    """Errors whose spread doubles with a predictor, with an offset per group: new groups are covered 93-97 %."""
    rng = np.random.default_rng(3)

    def groups(n_groups: int, seed_offset: int):
        x, e, g = [], [], []
        for k in range(n_groups):
            offset = rng.normal(0.0, 0.3)
            u = rng.uniform(0.0, 1.0, 200)
            x.append(np.c_[np.ones(200), u])
            e.append(offset * 0.01 + rng.normal(0.0, 0.01 * np.exp(np.log(2.0) * u)))
            g += [k + seed_offset] * 200
        return np.vstack(x), np.concatenate(e), np.array(g)

    x, e, g = groups(8, 0)
    model = iv.fit_interval_model("contact_time_s", x, e, g)
    assert model.coef[1] == pytest.approx(math.log(2.0), abs=0.25)  # the scale doubles over the predictor
    x_new, e_new, _ = groups(40, 100)
    est = 0.25 + e_new
    inside = [lo <= 0.25 <= hi for lo, hi in (model.interval(xi, ei) for xi, ei in zip(x_new, est))]
    assert 0.93 <= np.mean(inside) <= 0.97
    # a ratio feature's interval is a ratio of its estimate
    ratio = dataclasses.replace(model, feature="active_peak_bw")
    lo, hi = ratio.interval(x_new[0], 2.0)
    assert lo == pytest.approx(2.0 * math.exp(-model.q_hi * model.scale(x_new[0])))
    assert hi == pytest.approx(2.0 * math.exp(-model.q_lo * model.scale(x_new[0])))
