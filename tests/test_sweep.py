"""The batched harness end to end on small configs: outputs, determinism, batch independence, NaN."""

import json
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
import yaml

from kmfdq import config, dq, sweep
from kmfdq.controller import Controller, kmfdq

ROOT = Path(__file__).resolve().parents[1]
import sys

sys.path.insert(0, str(ROOT / "experiments"))
import robustness  # noqa: E402

# One controller/arm/chunk setting for every test here, so they share compiled code: the budget is
# a run-time argument, so the end-to-end run (budget 30) and the short batch-size and NaN checks
# (budget 3) compile one program per batch size.
BASE = {
    "seed": 3,
    "trials": {"n": 8, "budget": 30},
    "controller": {"memory": 48, "initial_explore": 4, "reexplore_max": 4},
    "run": {"chunk": 8},
}
SMALL = BASE
TINY = {**BASE, "seed": 5, "trials": {"n": 8, "budget": 3}}


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "small"
    cfg_path = out.parent / "small.yaml"
    cfg_path.write_text(yaml.safe_dump(SMALL))
    m = robustness.main(["--config", str(cfg_path), "--out", str(out)])
    return cfg_path, out, m


def test_small_sweep_writes_a_run_directory(small_run):
    cfg_path, out, m = small_run
    for name in ("config.yaml", "metrics.json", "arrays.npz", "success.png"):
        assert (out / name).is_file(), name
    saved = json.loads((out / "metrics.json").read_text())
    for key in ("success_rate", "success_rate_control_steps", "steps_median", "steps_p90",
                "pos_err_mm_median", "ori_err_deg_median", "failures"):
        assert key in saved
    assert config.load(out / "config.yaml") == config.load(cfg_path)
    a = np.load(out / "arrays.npz")
    assert a["reached"].shape == (8,) and a["dist_trace"].shape[0] == 8
    assert 0 <= saved["success_rate"] <= saved["success_rate_control_steps"] <= 1
    # Every trial is either reached, out of budget, or NaN; reached ones are within σ.
    reached = a["reached"]
    assert np.all(a["final_dist"][reached] < 0.01)
    assert np.all((a["control_steps"][~reached] >= 30) | (a["reason"][~reached] == 2))
    assert reached.sum() >= 4, "most small trials should reach their target within 30 control steps"


def test_same_config_same_metrics(small_run):
    cfg_path, out, m = small_run
    m2 = robustness.main(["--config", str(cfg_path), "--out", str(out.parent / "again")])
    m.pop("wall_s"), m2.pop("wall_s")
    assert m == m2


def test_existing_run_directory_is_not_overwritten(small_run):
    cfg_path, out, _ = small_run
    before = (out / "metrics.json").read_text()
    with pytest.raises(FileExistsError, match="--overwrite"):
        robustness.main(["--config", str(cfg_path), "--out", str(out)])
    assert (out / "metrics.json").read_text() == before


def test_bad_config_stops_before_any_work(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"controller": {"k": 0}}))
    with pytest.raises(config.ConfigError, match=r"^controller\.k:"):
        robustness.main(["--config", str(bad), "--out", str(tmp_path / "never")])
    assert not (tmp_path / "never").exists()


@pytest.fixture(scope="module")
def tiny_run():
    return sweep.run(config.from_dict(config.SweepConfig, TINY))


def test_trial_result_does_not_depend_on_the_batch(tiny_run):
    cfg100 = config.from_dict(config.SweepConfig, {**TINY, "trials": {**TINY["trials"], "n": 100}})
    r8, r100 = tiny_run, sweep.run(cfg100)
    # What a trial draws from fold_in(seed, i) is exactly the same, and so is its exploration phase.
    for key in ("q_start", "q_target", "link_lengths", "target", "steps", "reason"):
        np.testing.assert_array_equal(r8[key], r100[key][:8], err_msg=key)
    explore = cfg100.controller.initial_explore
    np.testing.assert_array_equal(r8["dist_trace"][:, :explore + 1], r100["dist_trace"][:8, :explore + 1])
    # Control steps run inside programs XLA compiles per batch shape: equal up to float32 round-off
    # (the README's reproducibility note; measured 1.2e-7 here).
    np.testing.assert_allclose(r8["dist_trace"], r100["dist_trace"][:8], atol=1e-4)
    np.testing.assert_allclose(r8["final_pose"], r100["final_pose"][:8], atol=1e-4)


def test_nan_trial_is_marked_and_leaves_others_untouched(tiny_run):
    cfg = config.from_dict(config.SweepConfig, TINY)
    good = kmfdq(cfg.controller, n_joints=3, tau_max=cfg.arm.torque_limit)

    def decide(state, pose, target):
        tau, state = good.decide(state, pose, target)
        poison = dq.translation(target)[0] > 0  # trials with targets at x > 0: the torque turns NaN
        return jnp.where(poison, jnp.nan, tau), state

    bad = Controller(good.init, decide, good.record)
    r_good, r_bad = tiny_run, sweep.run(cfg, controller=bad)
    poisoned = np.asarray(dq.translation(r_bad["target"]))[:, 0] > 0
    assert poisoned.any() and (~poisoned).any()
    assert np.all(r_bad["reason"][poisoned] == sweep.REASONS.index("nan"))
    assert not np.any(r_bad["reached"][poisoned])
    for key in ("steps", "reason", "final_pose", "dist_trace"):
        np.testing.assert_array_equal(r_good[key][~poisoned], r_bad[key][~poisoned], err_msg=key)
    m = sweep.metrics(cfg, r_bad)
    assert m["failures"]["nan"] == int(poisoned.sum())


SHARDED = """
import json, sys
sys.path.insert(0, {root!r})
import jax
from kmfdq import config, sweep
assert len(jax.devices()) == 2, jax.devices()
r = sweep.run(config.from_dict(config.SweepConfig, json.loads({cfg!r})))
print(json.dumps({{k: r[k].tolist() for k in ("steps", "reason", "final_pose")}}))
"""


def test_sharded_over_two_devices_gives_the_same_results(tiny_run):
    import os
    import subprocess

    import jax

    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2",
           "JAX_COMPILATION_CACHE_DIR": jax.config.jax_compilation_cache_dir}
    code = SHARDED.format(root=str(ROOT), cfg=json.dumps(TINY))
    p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert p.returncode == 0, p.stderr[-3000:]
    two = json.loads(p.stdout.strip().splitlines()[-1])
    np.testing.assert_array_equal(two["steps"], tiny_run["steps"])
    np.testing.assert_array_equal(two["reason"], tiny_run["reason"])
    np.testing.assert_allclose(two["final_pose"], tiny_run["final_pose"], atol=1e-4)  # round-off, see above
