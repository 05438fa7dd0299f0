"""config/params.yaml documents every parameter and stays in step with the catalogue."""

from __future__ import annotations

from pathlib import Path

import pytest

from running_load.pipeline.config import (
    DETECTOR_PARAMS,
    ESTIMATOR_PARAMS,
    detector_settings,
    load_model,
    read_params_file,
    render_params_yaml,
)
from running_load.errors import SettingsError

REPO = Path(__file__).resolve().parents[1]


def test_params_yaml_is_the_rendered_catalogue() -> None:
    assert (REPO / "config" / "params.yaml").read_text() == render_params_yaml()


def test_params_yaml_loads_into_both_configs() -> None:
    p = read_params_file(REPO / "config" / "params.yaml")
    assert set(p["stance_detector"]) == {s.name for s in DETECTOR_PARAMS}
    # array parameters have no default a parameter file can hold (an empty list has no type)
    assert set(p["load_estimator"]) == {s.name for s in ESTIMATOR_PARAMS if s.default != ()}
    detector_settings(p["stance_detector"])
    load_model(p["load_estimator"])


def test_unknown_key_and_bad_values_are_named(tmp_path: Path) -> None:
    f = tmp_path / "p.yaml"
    f.write_text("load_estimator:\n  ros__parameters:\n    body_mas_kg: 70.0\n")
    with pytest.raises(SettingsError, match="body_mas_kg"):
        read_params_file(f)
    with pytest.raises(SettingsError, match="lam_min"):
        load_model({"lam_min": 30.0})  # above lam_max: an inconsistent pair
    with pytest.raises(SettingsError, match="body_mass_kg"):
        load_model({"body_mass_kg": float("nan")})
    with pytest.raises(SettingsError, match="min_contact_s"):
        detector_settings({"min_contact_s": 0.9, "max_contact_s": 0.5})
