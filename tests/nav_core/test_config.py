from dataclasses import dataclass, field

import pytest

from nav_core.config import ConfigError, from_mapping, from_yaml, override, require_positive, to_mapping
from nav_core.control import ControllerConfig
from nav_core.params import NavConfig


@dataclass(frozen=True)
class Inner:
    speed: float = 1.0
    count: int = 3
    name: str = "a"
    flag: bool = False

    def __post_init__(self):
        require_positive("speed", self.speed)


@dataclass(frozen=True)
class Outer:
    inner: Inner = field(default_factory=Inner)
    gain: float = 2.0


def test_defaults_and_partial_override():
    cfg = from_mapping(Outer, {"inner": {"speed": 3}})
    assert cfg.inner.speed == 3.0 and isinstance(cfg.inner.speed, float)
    assert cfg.inner.count == 3 and cfg.gain == 2.0


@pytest.mark.parametrize(
    "data, key, words",
    [
        ({"inner": {"sped": 1.0}}, "inner.sped", "unknown key"),
        ({"gian": 1.0}, "gian", "unknown key"),
        ({"inner": {"speed": "fast"}}, "inner.speed", "number"),
        ({"inner": {"speed": float("nan")}}, "inner.speed", "NaN"),
        ({"inner": {"speed": -1.0}}, "inner.speed", "> 0"),
        ({"inner": {"count": 2.5}}, "inner.count", "integer"),
        ({"inner": {"flag": 1}}, "inner.flag", "true or false"),
        ({"inner": 5}, "inner", "mapping"),
    ],
)
def test_errors_name_the_key_path(data, key, words):
    with pytest.raises(ConfigError) as err:
        from_mapping(Outer, data)
    assert err.value.key == key
    assert words in str(err.value)


def test_override_and_round_trip():
    cfg = override(Outer(), {"inner": {"name": "b"}})
    assert cfg.inner.name == "b"
    assert from_mapping(Outer, to_mapping(cfg)) == cfg
    with pytest.raises(ConfigError, match="inner.nmae"):
        override(Outer(), {"inner": {"nmae": "b"}})


def test_yaml_loading(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("inner:\n  speed: 0.5\n")
    assert from_yaml(Outer, p).inner.speed == 0.5
    p.write_text("")
    with pytest.raises(ConfigError, match="empty"):
        from_yaml(Outer, p)
    p.write_text("inner: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        from_yaml(Outer, p)
    with pytest.raises(ConfigError, match="cannot read"):
        from_yaml(Outer, tmp_path / "nope.yaml")


def test_nav_config_tree_names_nested_keys():
    cfg = NavConfig()
    assert cfg.controller.goal_checker.xy_goal_tolerance == 0.25  # the seed's goal_threshold
    with pytest.raises(ConfigError) as err:
        from_mapping(NavConfig, {"controller": {"goal_checker": {"xy_goal_tolerance": -0.1}}})
    assert err.value.key == "controller.goal_checker.xy_goal_tolerance"
    with pytest.raises(ConfigError) as err:
        from_mapping(NavConfig, {"costmap": {"inflation_radius": 0}})
    assert err.value.key == "costmap.inflation_radius"
    with pytest.raises(ConfigError) as err:
        from_mapping(NavConfig, {"planner": {"path_spacing": "x"}})
    assert err.value.key == "planner.path_spacing"
    with pytest.raises(ConfigError) as err:
        ControllerConfig(min_lookahead_dist=0.5, max_lookahead_dist=0.3)
    assert err.value.key == "min_lookahead_dist"
