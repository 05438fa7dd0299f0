"""config/params.yaml and docs/parameters.md document every parameter, by tier, as the declarations say."""

from __future__ import annotations

from pathlib import Path

import pytest

import yaml

from running_load.errors import SettingsError
from running_load.parameters import USER
from running_load.pipeline.config import (
    NODE_DECLARED_PARAMS,
    detector_settings,
    load_model,
    read_params_file,
    render_parameters_md,
    render_params_yaml,
)

REPO = Path(__file__).resolve().parents[2]


def test_params_yaml_and_the_reference_are_the_rendered_declarations() -> None:
    assert (REPO / "config" / "params.yaml").read_text() == render_params_yaml()
    assert (REPO / "docs" / "parameters.md").read_text() == render_parameters_md()


def test_params_yaml_sets_the_users_tier_and_templates_the_rest() -> None:
    import re

    text = (REPO / "config" / "params.yaml").read_text()
    raw = yaml.safe_load(text)
    blocks = re.split(r"^(?=\w+:$)", text, flags=re.M)
    for node, specs in NODE_DECLARED_PARAMS.items():
        active = raw[node]["ros__parameters"]
        assert set(active) == {s.name for s in specs if s.tier == USER}
        block = next(b for b in blocks if b.startswith(f"{node}:"))
        # every other parameter is in the node's template, commented, with its default
        template = dict(re.findall(r"^    # (\w+): (.+)$", block, flags=re.M))
        for s in specs:
            if s.tier == USER:
                assert active[s.name] == s.default, s.name
            elif s.default == ():
                assert template[s.name].startswith("[]"), s.name
            else:
                value = yaml.safe_load(template[s.name])
                assert (tuple(value) if isinstance(value, list) else value) == s.default, s.name
    p = read_params_file(REPO / "config" / "params.yaml")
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
