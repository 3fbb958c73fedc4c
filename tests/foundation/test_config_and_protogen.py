from dataclasses import dataclass, field
from typing import Literal

import pytest

from resem3d import config as cfg
from resem3d import protogen
from resem3d.bus import BusConfig


@dataclass(kw_only=True)
class Example:
    rate_hz: float = 15.0
    steps: int = 3
    robot: Literal["panda", "ur5e"] = "panda"
    enabled: bool = True
    names: list[str] = field(default_factory=list)

    def __post_init__(self):
        cfg.check(self.rate_hz > 0, "example", "rate_hz", self.rate_hz, "a positive number of Hz")


def test_generated_code_is_up_to_date():
    files = protogen.generate()
    stale = [n for n, text in files.items()
             if not (protogen.PROTO_DIR / n).exists() or (protogen.PROTO_DIR / n).read_text() != text]
    assert not stale, f"run `python -m resem3d.protogen`: stale {stale}"


def test_precedence_defaults_toml_env_overrides():
    toml = {"example": {"rate_hz": 20, "steps": 4}}
    env = {"RESEM3D_EXAMPLE_STEPS": "5", "RESEM3D_EXAMPLE_NAMES": "a, b"}
    c = cfg.load(Example, "example", toml=toml, env=env, overrides={"robot": "ur5e"})
    assert (c.rate_hz, c.steps, c.robot, c.names) == (20.0, 5, "ur5e", ["a", "b"])


@pytest.mark.parametrize("values, message", [
    ({"rate_hz": "-1"}, r"\[example\] rate_hz = -1.0 is not valid: expected a positive number of Hz"),
    ({"rate_hz": "fast"}, r"rate_hz = 'fast' is not valid: expected float"),
    ({"steps": 2.5}, r"steps = 2.5 is not valid: expected an integer"),
    ({"robot": "kuka"}, r"robot = 'kuka' is not valid: expected one of \['panda', 'ur5e'\]"),
    ({"enabled": "maybe"}, r"enabled = 'maybe' is not valid: expected true or false"),
    ({"rate": 3}, r"unknown setting\(s\) \['rate'\]; known: \['enabled', 'names', 'rate_hz', 'robot', 'steps'\]"),
])
def test_bad_values_name_the_field_and_what_is_allowed(values, message):
    with pytest.raises(cfg.ConfigError, match=message):
        cfg.build(Example, "example", values)


def test_bad_toml_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[example\nrate_hz = 1")
    with pytest.raises(cfg.ConfigError, match="not valid TOML"):
        cfg.read_toml(bad)
    with pytest.raises(cfg.ConfigError, match="does not exist"):
        cfg.read_toml(tmp_path / "missing.toml")


def test_bus_config_validates_endpoints():
    assert BusConfig().mode == "peer" and not BusConfig().multicast_scouting
    with pytest.raises(cfg.ConfigError, match="an endpoint such as tcp/127.0.0.1:7447"):
        cfg.build(BusConfig, "bus", {"connect": "localhost:7447"})
    with pytest.raises(cfg.ConfigError, match="expected one of"):
        cfg.build(BusConfig, "bus", {"mode": "server"})


def test_overrides_syntax():
    assert cfg.parse_overrides(["a=1", "b = x"]) == {"a": "1", "b": "x"}
    with pytest.raises(cfg.ConfigError, match="expected KEY=VALUE"):
        cfg.parse_overrides(["novalue"])
