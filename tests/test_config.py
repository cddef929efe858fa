"""Config loading: the shipped configs load; bad input stops with a message naming the key."""

from pathlib import Path

import pytest
import yaml

from kmfdq import config

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name,cls", [("robustness.yaml", config.SweepConfig), ("polygon.yaml", config.PolygonConfig)])
def test_shipped_configs_load(name, cls):
    cfg = config.load(ROOT / "configs" / name, cls)
    assert isinstance(cfg, cls)


def test_round_trip_through_yaml(tmp_path):
    cfg = config.load(ROOT / "configs" / "robustness.yaml")
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump(config.to_dict(cfg)))
    assert config.load(p) == cfg


def test_defaults_fill_omitted_keys():
    cfg = config.from_dict(config.SweepConfig, {"trials": {"n": 8, "budget": 30}})
    assert cfg.trials.n == 8 and cfg.controller.k == 4 and cfg.arm.link_lengths == (0.5, 0.5, 0.5)


@pytest.mark.parametrize(
    "data,key,expected",
    [
        ({"sed": 1}, "sed", "unknown key"),
        ({"trials": {"n": 8, "bugdet": 3}}, "trials.bugdet", "unknown key"),
        ({"trials": {"n": "8"}}, "trials.n", "an integer"),
        ({"trials": {"n": True}}, "trials.n", "an integer"),
        ({"trials": {"n": -1}}, "trials.n", "at least 1"),
        ({"trials": {"budget": 0}}, "trials.budget", "budget"),
        ({"controller": {"k": 300}}, "controller.k", "k ≤ controller.memory"),
        ({"controller": {"sigma": 0}}, "controller.sigma", "σ > 0"),
        ({"controller": {"sigma": -0.1}}, "controller.sigma", "σ > 0"),
        ({"controller": {"initial_explore": -2}}, "controller.initial_explore", "at least k"),
        ({"controller": {"regression": {"tol": "small"}}}, "controller.regression.tol", "a number"),
        ({"arm": {"link_lengths": [0.5, -1, 0.5]}}, "arm.link_lengths", "positive"),
        ({"arm": {"link_lengths": [0.5, 0, 0.5]}}, "arm.link_lengths", "positive"),
        ({"arm": {"link_lengths": 0.5}}, "arm.link_lengths", "a list"),
        ({"arm": {"gravity": "no"}}, "arm.gravity", "true or false"),
        ({"arm": {"timestep": float("nan")}}, "arm.timestep", "finite"),
        ({"trials": {"budget": 500}}, "controller.memory", "room for every primitive"),
        ({"trials": {"start_low_deg": [0, 0, 0], "start_high_deg": [-1, 0, 0]}}, "trials.start_high_deg", "bounds"),
    ],
)
def test_bad_values_name_the_key(data, key, expected):
    with pytest.raises(config.ConfigError) as e:
        config.from_dict(config.SweepConfig, data)
    msg = str(e.value)
    assert msg.startswith(key + ":"), msg
    assert expected in msg, msg


def test_polygon_needs_targets_and_memory():
    with pytest.raises(config.ConfigError, match="^targets:"):
        config.from_dict(config.PolygonConfig, {})
    t = {"position": [0, 0, 0], "euler_xyz": [0, 0, 0]}
    with pytest.raises(config.ConfigError, match=r"^targets\[0\].position:"):
        config.from_dict(config.PolygonConfig, {"targets": [{"position": [0, 0], "euler_xyz": [0, 0, 0]}]})
    with pytest.raises(config.ConfigError, match=r"^targets\[0\].euler_xyz: missing"):
        config.from_dict(config.PolygonConfig, {"targets": [{"position": [0, 0, 0]}]})
    assert config.from_dict(config.PolygonConfig, {"targets": [t], "controller": {"memory": 200}}).budget == 100


def test_top_level_must_be_a_mapping(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("- 1\n- 2\n")
    with pytest.raises(config.ConfigError, match="^config:"):
        config.load(p)
