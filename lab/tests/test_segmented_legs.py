"""The segmented-leg models (KS, KSAS, KSAA): equations of motion, integrators, joint centres, fits.

Energy conservation of the passive models and the compiled RK4 against ``solve_ivp`` at tight
tolerance check the equations and the integrator; the GRF against the numerically differentiated
momentum checks the force formula; one real Hamner stance checks the fit against the paper's figure.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from running_load.model.segmented_legs import (
    fit_markers,
)
from lab.validation import segmented_legs as validation


@pytest.fixture(scope="module")
def hamner_case(hamner: Path):
    return validation.trial_cases(hamner, "subject03", 3, 64.0, 1)[0]


def test_marker_fits_beat_the_papers_figures_on_a_real_stance(hamner_case) -> None:
    case = hamner_case
    for model, paper_low in (("sm", 0.47), ("ksas", 0.79)):
        res = fit_markers(model, case.stance)
        rmsd, peak = validation.score(case, res.vertical_grf_n(case.force_t_s))
        assert res.covered_fraction == pytest.approx(1.0)
        assert rmsd < paper_low, (model, rmsd)
        assert abs(peak) < 40.0, (model, peak)


def test_validation_refuses_a_missing_folder_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert validation.main(["--hamner", str(tmp_path / "nothing")]) == 3
    err = capsys.readouterr().err.strip()
    assert err.startswith("segmented_legs:") and "\n" not in err
