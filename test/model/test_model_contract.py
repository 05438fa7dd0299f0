"""The contract every registered load model keeps, run over the whole registry.

A model added to ``running_load.model.registry.REGISTRY`` is picked up here without another line:
a clean stance gives a finite force and features, a short one, NaN samples and a saturated one
raise the documented :class:`StanceInputError` subclass, a missing step time or body mass either
works or raises the documented error, and its parameters survive a parameter file.
"""

from __future__ import annotations

import pickle

from typing import Any

import numpy as np
import pytest
import yaml

from running_load.calibration import CALIBRATED_MODELS, CALIBRATORS
from running_load.pipeline.config import ESTIMATOR_PARAMS, load_model, read_params_file
from running_load.constants import STANDARD_GRAVITY_MPS2 as G
from running_load.errors import (
    NonFiniteInputError,
    SaturatedSignalError,
    SettingsError,
    StanceInputError,
    StanceTooShortError,
)
from running_load.features.loading import compute_features
from running_load.model import REGISTRY, make_model
from running_load.model.base import LoadModel, ModelEntry, StepEstimate
from running_load.pipeline.steps import estimate_step
from running_load.signal.stance import Stance, StanceFlag
from lab.validation.grf import model_table

NAMES = [e.name for e in REGISTRY]


def _values(entry: ModelEntry) -> dict[str, Any]:
    """The entry's parameters at their defaults (plus what an instance needs), model chosen."""
    values: dict[str, Any] = {s.name: s.default for s in entry.params if s.default != ()}
    values.update(entry.example_params)
    values["model"] = entry.name
    return values


def _model(entry: ModelEntry) -> LoadModel:
    return load_model(_values(entry))


def _stance(contact_s: float = 0.25, step_s: float | None = 0.7, rate_hz: float = 500.0, **kw: Any) -> Stance:
    """A running contact: a 2.5 g half-sine plus a small impact bump, 40 ms of flight either side."""
    t = np.arange(-0.04, contact_s + 0.04, 1.0 / rate_hz)
    inside = (t >= 0) & (t <= contact_s)
    s = np.clip(t / contact_s, 0.0, 1.0)
    f = np.where(inside, 2.5 * G * np.sin(np.pi * s) + 0.5 * G * np.exp(-(((s - 0.1) / 0.04) ** 2)), 0.05 * G)
    return Stance(t, f, 0.0, contact_s, step_s, **kw)


def _finite(est: StepEstimate) -> None:
    assert len(est.t_s) == len(est.grf_per_kg) >= 4
    assert np.all(np.isfinite(est.grf_per_kg)) and np.all(np.isfinite(est.t_s))
    assert np.all(np.isfinite(est.evaluate(np.linspace(-0.1, 0.4, 50))))
    assert est.touchdown_s <= est.t_s[0] + 1e-12 and est.t_s[-1] <= est.toeoff_s + 1e-9


@pytest.fixture(scope="module", params=NAMES)
def entry(request: pytest.FixtureRequest) -> ModelEntry:
    return next(e for e in REGISTRY if e.name == request.param)


def test_registry_names_are_unique_and_complete() -> None:
    assert len(NAMES) == len(set(NAMES))
    model_spec = next(s for s in ESTIMATOR_PARAMS if s.name == "model")
    assert model_spec.choices == tuple(NAMES) and model_spec.default == NAMES[0]
    # every model's parameters are estimator parameters, with valid defaults
    by_name = {s.name: s for s in ESTIMATOR_PARAMS}
    for e in REGISTRY:
        for spec in e.params:
            assert by_name[spec.name] == spec
            spec.check(spec.default)
    # every calibrated model has a calibrator, and the validation table has a row per variant
    assert set(CALIBRATED_MODELS) == set(CALIBRATORS)
    assert len(model_table()) == sum(len(e.variants) for e in REGISTRY)


def test_make_model_refuses_unknown_names_and_settings(entry: ModelEntry) -> None:
    with pytest.raises(SettingsError, match="unknown model"):
        make_model(entry.name + "_nope")
    with pytest.raises(SettingsError, match="no setting"):
        make_model(entry.name, no_such_setting=1.0)


def test_clean_stance_gives_a_finite_force_and_features(entry: ModelEntry) -> None:
    model = _model(entry)
    stance = _stance()
    est = model.estimate(stance)
    _finite(est)
    assert est.model.split(":")[0] == entry.name
    assert all(np.isfinite(v) for v in est.params.values())
    f = compute_features(est.t_s - stance.touchdown_s, est.grf_per_kg, stance.contact_time_s, stance.step_time_s, 70.0)
    for k, v in f.as_dict().items():
        # NaN by definition: the loading rates without a rising edge, the impact peak without a transient
        if not k.startswith("loading_rate") and not (k.startswith("impact_peak") and not f.has_impact_transient):
            assert np.isfinite(v), k
    step = estimate_step(stance, model, 70.0)
    assert step.estimate is not None and step.features is not None, step.error


def test_estimate_and_step_pickle_with_the_same_force(entry: ModelEntry) -> None:
    """reprocess_bag's fit processes send their steps back pickled: the copy must evaluate the same force."""
    model = _model(entry)
    stance = _stance()
    step = estimate_step(stance, model, 70.0)
    assert step.estimate is not None, step.error
    copy = pickle.loads(pickle.dumps(step))
    t = np.linspace(-0.05, 0.35, 81)
    assert np.array_equal(copy.estimate.evaluate(t), step.estimate.evaluate(t))
    assert np.array_equal(copy.estimate.grf_per_kg, step.estimate.grf_per_kg)
    a, b = copy.features.as_dict(), step.features.as_dict()
    assert a.keys() == b.keys() and all(a[k] == b[k] or (a[k] != a[k] and b[k] != b[k]) for k in a)
    # and the model itself (a fit process gets it once)
    assert np.array_equal(pickle.loads(pickle.dumps(model)).estimate(stance).grf_per_kg, step.estimate.grf_per_kg)


def test_short_stance_raises_the_documented_error(entry: ModelEntry) -> None:
    with pytest.raises(StanceTooShortError):
        _model(entry).estimate(_stance(contact_s=0.03))


def test_nan_samples_raise_the_documented_error(entry: ModelEntry) -> None:
    s = _stance()
    f = s.f_vertical_mps2.copy()
    f[40] = np.nan
    with pytest.raises(NonFiniteInputError):
        _model(entry).estimate(Stance(s.t_s, f, s.touchdown_s, s.toeoff_s, s.step_time_s))


def test_clipped_stance_is_flagged_or_refused(entry: ModelEntry) -> None:
    model = _model(entry)
    # a few samples at the sensor range: fitted, flagged
    est = model.estimate(_stance(flags=StanceFlag.CLIPPED, extra={"saturated_fraction": 0.05}))
    _finite(est)
    assert est.flags & StanceFlag.CLIPPED
    # most of the stance at the range: refused
    with pytest.raises(SaturatedSignalError):
        model.estimate(_stance(flags=StanceFlag.CLIPPED, extra={"saturated_fraction": 0.6}))


def test_no_step_time_works_or_raises_the_documented_error(entry: ModelEntry) -> None:
    model = _model(entry)
    try:
        est = model.estimate(_stance(step_s=None))
    except StanceInputError as exc:
        assert "step time" in str(exc)
        return
    _finite(est)
    assert est.step_time_s is None


def test_no_body_mass_gives_per_kg_features(entry: ModelEntry) -> None:
    step = estimate_step(_stance(), _model(entry), None)
    assert step.features is not None, step.error
    f = step.features
    assert np.isnan(f.active_peak_n) and np.isnan(f.body_mass_kg)
    assert np.isfinite(f.active_peak_bw) and np.isfinite(f.impulse_bws)


def test_parameters_round_trip_through_a_parameter_file(entry: ModelEntry, tmp_path) -> None:
    values = _values(entry)
    path = tmp_path / "params.yaml"
    plain = {k: list(v) if isinstance(v, tuple) else v for k, v in values.items()}
    path.write_text(yaml.safe_dump({"load_estimator": {"ros__parameters": plain}}))
    back = read_params_file(path)["load_estimator"]
    assert set(back) == set(values)
    a, b = load_model(values).estimate(_stance()), load_model(back).estimate(_stance())
    assert a.model == b.model
    np.testing.assert_array_equal(a.grf_per_kg, b.grf_per_kg)
