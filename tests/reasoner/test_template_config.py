"""Every number the templates write into a program comes from the validated TemplateParams
([templates]): each field changes some task's program, and a goal outside its check's band
is refused naming the field."""

import json
from dataclasses import fields, replace
from pathlib import Path

import pytest

from resem3d.config import ConfigError
from resem3d.reasoner.templates import TemplateParams, build

DEFAULTS = json.loads((Path(__file__).parent / "data" / "planner_programs.json").read_text())["defaults"]


def programs(p):
    return [build(t, p).to_dict() for t in DEFAULTS.values()]


def test_every_field_is_read_by_some_template():
    base = TemplateParams()
    ref = programs(base)
    unused = [f.name for f in fields(TemplateParams)
              if programs(replace(base, **{f.name: getattr(base, f.name) * 1.1})) == ref]
    assert unused == []


@pytest.mark.parametrize("kw,field", [({"hover_m": 0.05}, "hover_m"), ({"pour_lip_m": 0.2}, "pour_lip_m"),
                                      ({"circle_above_min_m": 0.07}, "circle_above_m"),
                                      ({"container_radius_min_m": 0.09}, "container_radius_min_m"),
                                      ({"press_min_m": 0.07}, "press_min_m"),
                                      ({"stall_speed_m_s": -1.0}, "stall_speed_m_s"),
                                      ({"retreat_m": float("inf")}, "retreat_m")])
def test_inconsistent_values_are_refused_naming_the_field(kw, field):
    with pytest.raises(ConfigError, match=rf"\[templates\] {field} = "):
        TemplateParams(**kw)


def test_keyword_only():
    with pytest.raises(TypeError):
        TemplateParams(0.1)   # type: ignore[misc]
