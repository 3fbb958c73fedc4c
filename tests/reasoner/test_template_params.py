"""The templates' numbers are configuration values: validated, and read from [templates] /
RESEM3D_TEMPLATES_<FIELD> (the held-out discipline of the task benchmark, planner.TemplateParams)."""

import pytest

from resem3d.config import ConfigError
from resem3d.reasoner.planner import TemplateBackend, TemplateParams, load_params


def test_geometric_bounds_are_checked():
    TemplateParams()
    with pytest.raises(ConfigError, match=r"\[templates\] stir_deg = 800.0 is not valid: expected >= 900"):
        TemplateParams(stir_deg=800.0)
    with pytest.raises(ConfigError, match="insert_depth_m"):
        TemplateParams(insert_depth_m=0.004)          # the tube's end would stay above the rack's top plate
    with pytest.raises(ConfigError, match="pour_reach_w"):
        TemplateParams(pour_reach_w=0.0)
    with pytest.raises(ConfigError, match="move_timeout_s"):
        TemplateParams(move_timeout_s=float("nan"))


def test_the_template_planner_reads_its_numbers_from_the_configuration(monkeypatch, tmp_path):
    toml = tmp_path / "c.toml"
    toml.write_text("[templates]\nstir_deg = 1500.0\n")
    monkeypatch.setenv("RESEM3D_CONFIG", str(toml))
    monkeypatch.setenv("RESEM3D_TEMPLATES_INSERT_DEPTH_M", "0.025")
    p = TemplateBackend().params
    assert p.stir_deg == 1500.0 and p.insert_depth_m == 0.025
    assert load_params({"stir_deg": 1000.0}).stir_deg == 1000.0
    monkeypatch.setenv("RESEM3D_TEMPLATES_STIR_DEG", "600")
    with pytest.raises(ConfigError, match="stir_deg"):
        load_params()
