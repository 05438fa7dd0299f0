"""Each step's 95 % intervals on the shared recordings, held out by runner, and the constants the package ships."""

from __future__ import annotations

from pathlib import Path

import pytest

from running_load.features import intervals as iv
from running_load.features.interval_constants import INTERVAL_CONSTANTS
from running_load.segmentation import DetectorSettings


@pytest.fixture(scope="module")
def steps(hamner: Path, shared_alcantara2022: Path):
    from lab.validation import generalisation as gen
    from lab.validation import intervals

    recs = gen.hamner_recordings(hamner) + gen.alcantara_recordings(shared_alcantara2022)
    return intervals.collect(recs, DetectorSettings(), log=lambda m: None)


@pytest.mark.slow
def test_held_out_coverage_per_feature_and_site(steps) -> None:
    """The coverage of docs/accuracy.md: 90-98 % where the held-out runners are like the others.

    The real sensor's runner is one runner, and the only one: held out, the marker runners cannot
    tell its impulse and contact-time offsets (slopes of +-10 degrees, a force normal to the belt,
    an accelerometer clipped at 0 g by its authors), so only its active peak is held to the range.
    """
    from lab.validation.intervals import held_out_coverage

    table = held_out_coverage(steps, log=lambda m: None)
    for site in ("sacrum", "c7"):
        for feature in iv.FEATURES[:3]:
            row = table[f"{feature}|{site}|all"]
            assert 90.0 <= row["coverage_pct"] <= 98.0, (feature, site, row)
            assert row["n"] >= 300
        assert table[f"loading_rate_avg_bwps|{site}|all"]["coverage_pct"] >= 85.0
    assert 90.0 <= table["active_peak_bw|alcantara|all"]["coverage_pct"] <= 98.0
    # and the figures that are below the range stay what docs/accuracy.md says of them
    assert table["impulse_bws|alcantara|all"]["coverage_pct"] < 70.0


@pytest.mark.slow
def test_the_shipped_constants_are_the_fit_on_every_runner(steps) -> None:
    """``running_load/features/interval_constants.py`` is what ``make validate`` fits now (regenerate it if not)."""
    from lab.validation.intervals import fit

    models = fit(steps)
    for feature, (coef, q_lo, q_hi) in INTERVAL_CONSTANTS.items():
        m = models[feature]
        assert m.coef == pytest.approx(coef, rel=1e-3, abs=1e-3), feature
        assert (m.q_lo, m.q_hi) == pytest.approx((q_lo, q_hi), rel=1e-3), feature
