"""Config loading: the shipped configs load; bad input stops with a message naming the key."""

from pathlib import Path

import pytest
import yaml

from kmfdq import config
from kmfdq.sim import arm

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
    assert cfg.trials.n == 8 and cfg.controller.k == 4 and cfg.arm.dh == arm.PRESETS["paper3"]["dh"]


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
        ({"task": {"sigma": 0}}, "task.sigma", "σ > 0"),
        ({"task": {"sigma": -0.1}}, "task.sigma", "σ > 0"),
        ({"controller": {"initial_explore": 2}}, "controller.initial_explore", "at least k"),
        ({"controller": {"regression": {"tol": "small"}}}, "controller.regression.tol", "a number"),
        ({"arm": {"link_masses": [0.5, -1, 0.5]}}, "arm.link_masses", "masses > 0"),
        ({"arm": {"link_masses": [0.5, 0, 0.5]}}, "arm.link_masses", "masses > 0"),
        ({"arm": {"link_masses": 0.5}}, "arm.link_masses", "a list"),
        ({"arm": {"gravity": "no"}}, "arm.gravity", "true or false"),
        ({"controller": {"holding": "gravity"}}, "controller.holding", "one of"),
        ({"controller": {"probe": 0}}, "controller.probe", "(0, 1]"),
        ({"controller": {"probes": 0}}, "controller.probes", "≥ 1"),
        ({"controller": {"probes": 4}}, "controller.probes", "at most the arm's 3 joints"),
        ({"primitive": {"look": 0}}, "primitive.look", "a look phase > 0 s"),
        ({"arm": {"dh": [{"a": 0.5, "d": 0}] * 3}}, "arm.dh[0].alpha_deg", "missing"),
        ({"arm": {"dh": [{"a": 0.5, "d": 0, "alpha_deg": 0, "theta": 1}] * 3}}, "arm.dh[0].theta", "unknown key"),
        ({"arm": {"dh": [{"a": float("inf"), "d": 0, "alpha_deg": 0}] * 3}}, "arm.dh[0].a", "finite"),
        ({"arm": {"dh": [{"a": 0.5, "d": 0, "alpha_deg": 0}]}}, "arm.dh", "2 to 12 joint rows"),
        ({"arm": {"dh": [{"a": 0.5, "d": 0, "alpha_deg": 0}] * 13}}, "arm.dh", "2 to 12 joint rows"),
        ({"arm": {"dh": [{"a": 0.5, "d": 0, "alpha_deg": 0}] * 2}}, "arm.link_masses", "no preset"),
        ({"arm": {"preset": "ur10"}}, "arm.preset", "one of"),
        ({"arm": {"convention": "craig"}}, "arm.convention", "one of"),
        ({"arm": {"link_masses": [1, 1]}}, "arm.link_masses", "a list of 3"),
        ({"arm": {"torque_limit": [1, 2, 3, 4]}}, "arm.torque_limit", "a list of 3"),
        ({"arm": {"friction": -1}}, "arm.friction", "≥ 0"),
        ({"arm": {"joint_range_deg": [[0, -1], [0, 1], [0, 1]]}}, "arm.joint_range_deg[0]", "lo < hi"),
        ({"arm": {"joint_range_deg": [[0, 1], [0, 1]]}}, "arm.joint_range_deg", "3 [lo, hi] pairs"),
        ({"arm": {"tool": [0, 0]}}, "arm.tool", "3 finite coordinates"),
        ({"arm": {"preset": "ur5e"}, "trials": {"start_low_deg": [0, 0, 0]}}, "trials.start_low_deg", "6 joint bounds"),
        ({"arm": {"joint_range_deg": [[-90, 90]] * 3}, "trials": {"start_low_deg": [-180, -1, -1]}},
         "trials.start_low_deg", "within arm.joint_range_deg"),
        ({"arm": {"preset": "planar2"}, "controller": {"k": 4, "initial_explore": 3}}, "controller.initial_explore",
         "at least k"),
        ({"arm": {"timestep": float("nan")}}, "arm.timestep", "finite"),
        ({"trials": {"budget": 500}, "controller": {"memory": 256}}, "controller.memory", "room for every primitive"),
        ({"trials": {"start_low_deg": [0, 0, 0], "start_high_deg": [-1, 0, 0]}}, "trials.start_high_deg", "bounds"),
    ],
)
def test_bad_values_name_the_key(data, key, expected):
    with pytest.raises(config.ConfigError) as e:
        config.from_dict(config.SweepConfig, data)
    msg = str(e.value)
    assert msg.startswith(key + ":"), msg
    assert expected in msg, msg


def test_presets_and_overrides():
    ur = config.from_dict(config.SweepConfig, {"arm": {"preset": "ur5e", "link_masses": [1, 2, 3, 4, 5, 6]}})
    assert ur.arm.dh == arm.PRESETS["ur5e"]["dh"] and ur.arm.link_masses == (1, 2, 3, 4, 5, 6)
    assert ur.arm.torque_limit == (150, 150, 150, 28, 28, 28) and not ur.arm.joint_limits
    assert ur.controller.k == 7 and ur.controller.initial_explore == 14  # n + 1 and 2·(n + 1) for n = 6
    b = ur.trials.bounds(ur.arm)
    assert b["start_low_deg"] == (-360,) * 6 and b["target_high_deg"] == (360,) * 6  # the joint ranges
    # ranges given by the user switch the limits on; a preset's are there to draw from
    on = config.from_dict(config.SweepConfig, {"arm": {"joint_range_deg": [[-90, 90]] * 3}})
    assert on.arm.joint_limits and on.arm.preset == "paper3"
    assert config.from_dict(config.SweepConfig, {"arm": {"preset": "panda", "joint_limits": True}}).arm.joint_limits
    custom = config.from_dict(config.SweepConfig, {"arm": {
        "dh": [{"a": 0.3, "d": 0.1, "alpha_deg": 90, "offset_deg": 10}] * 4, "link_masses": [1] * 4,
        "torque_limit": 5, "convention": "modified"}})
    assert custom.arm.preset is None and custom.arm.n == 4 and custom.arm.torque_limit == (5.0,) * 4
    assert custom.arm.joint_range_deg == ((-180.0, 180.0),) * 4
    # the resolved arm written back loads to the same arm
    assert config.from_dict(config.SweepConfig, config.to_dict(custom)) == custom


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


def test_renamed_keys_still_load_with_one_warning_naming_the_new_key():
    from kmfdq.config.loader import KeyRenamed

    with pytest.warns(KeyRenamed, match=r"^controller\.sigma is deprecated: use task\.sigma$"):
        cfg = config.from_dict(config.SweepConfig, {"controller": {"sigma": 0.02, "k": 5}})
    assert cfg.task.sigma == 0.02 and cfg.controller.k == 5
    with pytest.warns(KeyRenamed, match="controller.confirm"):
        overrides, _ = config.parse_sets(["controller.confirm=2"])
    assert overrides == {"task.confirm": 2}
    with pytest.warns(KeyRenamed), pytest.raises(config.ConfigError, match=r"^task\.sigma: expected one value"):
        config.from_dict(config.SweepConfig, {"controller": {"sigma": 0.02}, "task": {"sigma": 0.03}})


def test_memory_is_derived_from_the_budget_and_a_small_one_is_still_named():
    derived = lambda data: config.from_dict(config.SweepConfig, data).controller.memory
    assert derived({}) == 160  # 8 + 100 + 40, rounded up to 32
    assert derived({"trials": {"budget": 150}}) == 224 and derived({"trials": {"budget": 500}}) == 576
    assert derived({"trials": {"budget": 150}, "controller": {"reexplore_max": 0}}) == 160
    assert derived({"controller": {"memory": 300}}) == 300
    with pytest.raises(config.ConfigError, match=r"controller\.memory: expected room for every primitive .* = 548"):
        config.from_dict(config.SweepConfig, {"trials": {"budget": 500}, "controller": {"memory": 256}})
    # --set KEY=null restores the derived default
    values, _ = config.parse_sets(["controller.memory=null", "trials.budget=150"])
    data = config.with_overrides({"controller": {"memory": 300}}, values)
    assert derived(data) == 224


def test_the_shipped_configs_write_out_only_what_differs_from_the_defaults():
    import copy

    for path in sorted((ROOT / "configs").rglob("*.yaml")):
        data = config.read(path)
        cls = (config.AdaptationConfig if "scenarios" in data else config.PolygonConfig if "targets" in data
               else config.SweepConfig)
        if "grid" in data:  # a grid's settings are its cells' (configs/grids: one memory for every cell)
            continue
        resolved = config.to_dict(config.from_dict(cls, data))
        for section, values in data.items():
            for key in (values if isinstance(values, dict) else {}):
                if isinstance(values[key], dict):
                    continue
                less = copy.deepcopy(data)
                del less[section][key]
                try:
                    same = config.to_dict(config.from_dict(cls, less)) == resolved
                except config.ConfigError:
                    same = False
                assert not same, f"{path.relative_to(ROOT)}: {section}.{key} is its default"


def test_exponent_floats_are_numbers_in_files_and_sets(tmp_path):
    # YAML 1.1 (PyYAML's default) reads 1e-3 as a string, which the number check then refused
    path = tmp_path / "c.yaml"
    path.write_text("task: {sigma: 2e-2}\nbaselines: {calibrating: {prior: 1E-5}}\ntrials: {n: 4}\n")
    cfg = config.load(path)
    assert cfg.task.sigma == 0.02 and cfg.baselines.calibrating.prior == 1e-5 and cfg.trials.n == 4
    assert isinstance(cfg.trials.n, int)
    single, axes = config.overrides.parse_sets(["task.sigma=5e-3", "controller.surprise_ratio=1e0,2.5"])
    assert single == {"task.sigma": 0.005} and axes == {"controller.surprise_ratio": [1.0, 2.5]}
