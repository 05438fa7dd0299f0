"""The models that draw an impact: the three-mass physics, Clark's impulses, the impact outputs."""

from __future__ import annotations

import numpy as np

from running_load.model import make_model

THETA = np.array([5.25, 850.0, 10000.0, 0.7, 1.2, 1400.0])


def test_held_out_tuning_uses_only_the_other_conditions(shared_trials) -> None:
    from running_load.evaluation import reference_stances
    from lab.validation.impact import CachedModel, held_out, impact_window_rmse_bw

    trials = [t for t in shared_trials if t.index in (2, 3, 8)]  # three conditions
    groups = {(t.speed_mps, t.slope_deg): [rs for rs in reference_stances(t)][:6] for t in trials}
    msd = CachedModel(make_model("msd"))
    grid = {"impact_velocity_mps": (0.5, 3.0), "half_width_ratio": (0.5,), "trunk_prominence_bw": (0.2,)}
    score, chosen = held_out("msd_impact", groups, msd, grid)
    assert score.row()["n"] == 18 and [g for g, _ in chosen] == list(groups)
    for g, best in chosen:
        others = [rs for h, st in groups.items() if h != g for rs in st]
        crit = {}
        for v in grid["impact_velocity_mps"]:
            model = make_model("msd_impact", impact_velocity_mps=v, half_width_ratio=0.5)
            model.msd = msd
            crit[v] = np.mean([impact_window_rmse_bw(model, rs) for rs in others])
        assert best["impact_velocity_mps"] == min(crit, key=crit.get)


def test_the_input_filter_bounds_what_any_model_of_it_can_score(shared_trials) -> None:
    """The force through the trunk's 20 Hz low-pass misses the transient targets; through 50 Hz it keeps them."""
    from lab.validation.impact import force_through_the_input_filter

    trials = [t for t in shared_trials if t.index in (3, 11, 13)]  # level, and downhill with the largest transients
    at_input = force_through_the_input_filter(trials, 20.0)
    wide = force_through_the_input_filter(trials, 50.0)
    assert at_input["stances"] == wide["stances"] > 30
    # at the input's band the filtered force itself loses transients and a share of its loading rate
    assert at_input["agreement"] < 0.9 and at_input["lr_mape"] > 20.0 and at_input["kept"] < at_input["with_transient"]
    assert at_input["peak_change_bw"] < -0.03 and at_input["impact_loa_high_bw"] < 0.05
    # a 50 Hz band keeps nearly all of them: the limit is the input's, not the feature definitions'
    assert wide["agreement"] > 0.95 and wide["lr_mape"] < 5.0 and wide["kept"] >= wide["with_transient"] - 1
