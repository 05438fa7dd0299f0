"""Accuracy on the shared treadmill recordings (stances from the force)."""

from __future__ import annotations

import numpy as np

from running_load.model import ParameterPrior, make_model
from running_load.evaluation import reference_stances, score_model


def test_constrained_msd_meets_the_targets_on_real_data(shared_trials) -> None:
    stances = [rs for tr in shared_trials[::2] for rs in reference_stances(tr)]
    assert len(stances) > 140
    rows = {
        name: score_model(name, model, stances).row()
        for name, model in [
            ("default", make_model("msd")),
            ("seed", make_model("msd", objective="seed", prior=ParameterPrior(weight=0.0))),
            ("direct", make_model("direct")),
            ("balanced", make_model("direct_balanced")),
        ]
    }
    d = rows["default"]
    assert d["failed"] == 0 and d["n"] == len(stances)  # every stance fitted
    assert d["rmse_median"] <= 0.27
    assert d["rmse_median"] < rows["seed"]["rmse_median"]
    assert d["rmse_median"] < rows["direct"]["rmse_median"]
    assert d["rmse_median"] < rows["balanced"]["rmse_median"]
    assert d["active_mape"] <= 7.0
    assert d["impulse_mape"] <= 5.0
    assert np.isfinite(d["ba"]["impulse"].loa_low)
