"""The batched harness end to end on small configs: outputs, determinism, batch independence, NaN."""

import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import yaml

from kmfdq import config, errors
from kmfdq.algebra import dq
from kmfdq.harness import results, sweep, trials
from kmfdq.studies import study
from kmfdq.controllers.kmf_dq import Controller, Decision, kmfdq
from support import robustness  # the CLI under test
from support import SMALL, TRAJECTORY, as_another_process, compiles

ROOT = Path(__file__).resolve().parents[1]

# One controller/arm/chunk setting for every test here (support.SMALL), so they share compiled code:
# the budget is a run-time argument, so the end-to-end run (budget 30) and the short batch-size and
# NaN checks (budget 3) compile one program per batch size.
BASE = SMALL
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
    # SMALL reaches 73 % of its trials within 30 control steps (282 of 384 over seeds 3-6); which of these
    # eight do moves with float32 round-off (3 to 5 of them), so the bound is P(≤ 2 of 8) ≈ 1 %.
    assert reached.sum() >= 3, "a small study should reach its targets at its usual rate within 30 control steps"


def test_same_config_same_metrics(small_run):
    cfg_path, out, m = small_run
    m2 = robustness.main(["--config", str(cfg_path), "--out", str(out.parent / "again")])
    m.pop("wall_s"), m2.pop("wall_s")
    p, p2 = m.pop("provenance"), m2.pop("provenance")
    assert p["config_sha256"] == p2["config_sha256"] and p["versions"]["jax"] == jax.__version__
    assert p["device_count"] == m["devices"]
    assert p["git"] is None or len(p["git"]["commit"]) == 40
    t = p2["time"]
    assert t["compile_s"] == pytest.approx(t["trace_s"] + t["lower_s"] + t["xla_s"])
    assert t["run_s"] == pytest.approx(t["wall_s"] - t["compile_s"]) and t["run_s"] > 0
    assert m["summary"].keys() == {"residual", "reexplored"}
    assert m == m2


def test_existing_run_directory_is_not_overwritten(small_run):
    cfg_path, out, _ = small_run
    before = (out / "metrics.json").read_text()
    with pytest.raises(errors.RunDirError, match="--overwrite"):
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


@pytest.fixture(scope="module")
def hundred():
    """SMALL with 100 trials: the same 8-lane program packs them, 13 batches a chunk at first."""
    return sweep.run(config.from_dict(config.SweepConfig, {**SMALL, "trials": {**SMALL["trials"], "n": 100}}))




def test_trial_result_does_not_depend_on_the_batch(small_run, hundred):
    # Trial i of 8 and trial i of 100 run in the same lane program, but in other lanes beside other
    # trials, repacked every chunk as others finish: their whole 30-step runs are bit-for-bit equal.
    _, out, _ = small_run
    r8 = np.load(out / "arrays.npz")
    assert len(set(hundred["steps"])) > 10  # trials finished at many different times: lanes were repacked
    for key in TRAJECTORY:
        np.testing.assert_array_equal(r8[key], hundred[key][:8], err_msg=key)


def test_finished_trials_are_not_stepped(hundred):
    # Lanes stepped: each trial's own steps, at most a chunk (8) past each trial's end, and the empty
    # lanes of each chunk's last batch (< 8 per chunk) — not every trial for as long as the longest.
    steps, chunks = hundred["steps"], -(-hundred["steps"].max() // 8)
    assert hundred["lane_steps"] <= steps.sum() + 7 * 100 + 7 * 8 * chunks < 100 * 8 * chunks
    # After a trial's last primitive its trace holds still: zero torque, its final pose and distance.
    for i in np.flatnonzero(steps < steps.max() - 8):
        after = slice(steps[i] + 1, None)
        assert np.all(hundred["tau_trace"][i, steps[i]:] == 0)
        np.testing.assert_array_equal(hundred["pose_trace"][i, after], np.broadcast_to(
            hundred["final_pose"][i], hundred["pose_trace"][i, after].shape))
        np.testing.assert_allclose(hundred["dist_trace"][i, after], hundred["final_dist"][i], atol=1e-6)  # jit vs eager


def test_a_study_of_any_size_calls_programs_of_one_shape():
    """The device holds the trials in blocks of one lane batch: studies of 8 and of 20 trials call each
    program with the same shapes (a grid's cells together compile nothing a cell alone did not)."""
    from kmfdq.controllers import registry
    from kmfdq.harness import family
    from kmfdq.harness import rollout

    cfgs = [config.from_dict(config.SweepConfig, {**TINY, "trials": {**TINY["trials"], "n": n}}) for n in (8, 20)]
    sweep.run(cfgs[0])  # (compiled here if no other test of this process ran them)
    rollout.make_rollout.cache_clear()  # the programs' own count of the shapes they were called with
    with compiles() as compiled:
        a, b = (sweep.run(c) for c in cfgs)
    # made afresh, the rollout's stored programs are the ones this process compiled: no compile, no cache read
    assert "jit(call)" not in compiled, compiled
    ro = sweep.programs(cfgs[0], family.family(registry.get("kmfdq"), cfgs[0]), registry.get("kmfdq"))
    for name in ("start", "take", "put", "summary"):
        assert getattr(ro, name)._cache_size() == 1, name
    for key in TRAJECTORY:  # and trial i is the same trial in both
        np.testing.assert_array_equal(a[key], b[key][:8], err_msg=key)


def test_lane_batches_pack_every_running_trial_once():
    running = np.array([[1, 0, 1, 1, 0, 1, 1], [0, 0, 0, 0, 0, 0, 1]], bool)  # 2 devices, blocks of 7
    batches = sweep.lane_batches(running, 2)
    assert [b.shape for b in batches] == [(2, 2)] * 3  # device 0 has 5 running: 3 batches of 2 lanes
    idx = np.stack(batches, axis=1).reshape(2, -1)
    np.testing.assert_array_equal(idx[0], [0, 2, 3, 5, 6, 7])  # in order, padded with 7 (= block: dropped)
    np.testing.assert_array_equal(idx[1], [6, 7, 7, 7, 7, 7])


def test_nan_trial_is_marked_and_leaves_others_untouched(tiny_run):
    cfg = config.from_dict(config.SweepConfig, TINY)
    good = kmfdq(cfg.controller, n_joints=3, tau_max=cfg.arm.torque_limit)

    def decide(state, pose, target):
        tau, state, decision = good.decide(state, pose, target)
        poison = dq.translation(target)[0] > 0  # trials with targets at x > 0: the torque turns NaN
        return jnp.where(poison, jnp.nan, tau), state, decision

    bad = good._replace(decide=decide)
    r_good, r_bad = tiny_run, sweep.run(cfg, controller=bad)
    poisoned = np.asarray(dq.translation(r_bad["target"]))[:, 0] > 0
    assert poisoned.any() and (~poisoned).any()
    assert np.all(r_bad["reason"][poisoned] == results.Reason.NAN)
    assert not np.any(r_bad["reached"][poisoned])
    for key in ("steps", "reason", "final_pose", "dist_trace"):
        np.testing.assert_array_equal(r_good[key][~poisoned], r_bad[key][~poisoned], err_msg=key)
    m = results.metrics(cfg.trials.budget, r_bad)
    assert m["failures"]["nan"] == int(poisoned.sum())


def test_any_controller_state_runs_through_the_harness(tiny_run):
    # A controller whose whole state is a PRNG key: random torques, never done, never exploring.
    def init(key, pose):
        return key

    def decide(key, pose, target):
        key, sub = jax.random.split(key)
        tau = jax.random.uniform(sub, (3,), pose.dtype, -1, 1)
        return tau, key, Decision(done=jnp.zeros((), bool), exploring=jnp.zeros((), bool))

    rand = Controller(init, decide, lambda key, before, tau, after: key, lambda key: {})
    cfg = config.from_dict(config.SweepConfig, TINY)
    r = study.run(cfg, controller=rand, progress=False)
    assert r.metrics["success_rate"] == 0 and r.metrics["controller"] == "custom"
    assert np.all(r.arrays["reason"] == results.Reason.BUDGET)
    assert r.metrics["failures"] == {"budget": 8, "nan": 0, "off_target": 0, "over_budget_with_exploration": 0}
    assert np.all(r.arrays["steps"] == 3) and np.all(r.arrays["control_steps"] == 3)
    assert r.arrays["dist_trace"].shape == (8, 3) and r.metrics["summary"] == {}
    # The torques sent are the key's draws, in order: the harness passed the state through untouched.
    key = jax.random.key_data(trials.sample(cfg, jnp.arange(8)).key)
    for i in (0, 5):
        k = jax.random.wrap_key_data(key[i])
        for step in range(3):
            k, sub = jax.random.split(k)
            np.testing.assert_array_equal(r.arrays["tau_trace"][i, step],
                                          jax.random.uniform(sub, (3,), r.arrays["tau_trace"].dtype, -1, 1))


def test_python_entry_point_writes_a_run_directory(tmp_path, small_run):
    import kmfdq

    cfg_path, out, m = small_run
    r = kmfdq.run(cfg_path, out=tmp_path / "api", progress=False)
    assert r.path == tmp_path / "api" and (r.path / "metrics.json").is_file()
    saved = json.loads((r.path / "metrics.json").read_text())
    assert saved["success_rate"] == r.metrics["success_rate"] == m["success_rate"]
    with np.load(r.path / "arrays.npz") as a:
        assert set(a.files) == set(r.arrays)
        np.testing.assert_array_equal(a["done_step"], r.arrays["done_step"])


def test_a_study_in_a_fresh_process_takes_its_programs_from_the_background_prefetch(small_run):
    """What a new process does (``kmfdq.harness.prefetch``): the CLI starts loading the study's stored programs, as the
    index names them, before the study needs them; the study takes them and its results are unchanged."""
    from kmfdq.controllers import registry
    from kmfdq.harness import prefetch, rollout
    from kmfdq._runtime import stored

    cfg_path, out, m = small_run
    cfg = config.load(cfg_path)
    if stored.directory() is None:
        pytest.skip("no compilation cache: nothing is stored")
    rollout.make_rollout.cache_clear()  # as in a fresh process: no program loaded yet
    sweep.run(cfg)  # now the index names the programs of this study's shapes (other tests share its programs)
    rollout.make_rollout.cache_clear()
    as_another_process()
    before = set(stored._AHEAD)
    assert {"run_chunk", "take", "put", "start", "summary"} <= prefetch.start(cfg, registry.get("kmfdq"))
    ahead = {p.name.split("-")[0]: p for p in set(stored._AHEAD) - before}
    assert {"run_chunk", "take", "put", "start", "summary"} <= set(ahead)
    prefetch.start(cfg, registry.get("kmfdq"))  # again: nothing loads twice
    assert {p.name.split("-")[0]: p for p in set(stored._AHEAD) - before} == ahead
    r = sweep.run(cfg)
    assert not set(ahead.values()) & set(stored._AHEAD)  # all taken by the study
    with np.load(out / "arrays.npz") as a:
        for k in ("done_step", "final_dist", "dist_trace", "tau_trace"):
            np.testing.assert_array_equal(r[k], a[k])
    prefetch.start(cfg, registry.get("kmfdq"))  # loaded in this process: not prefetched again
    assert not set(ahead.values()) & set(stored._AHEAD)


SHARDED = """
import json
import jax
from kmfdq import config
from kmfdq.harness import sweep
assert len(jax.devices()) == 2, jax.devices()
r = sweep.run(config.from_dict(config.SweepConfig, json.loads({cfg!r})))
print(json.dumps({{k: r[k].tolist() for k in {keys!r}}}))
"""


def test_sharded_over_two_devices_gives_the_same_results(hundred):
    import os
    import subprocess

    import jax

    # 16 trials over 2 devices: 8 per device, each stepping the same 8-lane batches as on one device.
    flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=2".strip()  # and this process's
    env = {**os.environ, "XLA_FLAGS": flags,
           "JAX_COMPILATION_CACHE_DIR": jax.config.jax_compilation_cache_dir}
    cfg = {**SMALL, "trials": {**SMALL["trials"], "n": 16}}
    code = SHARDED.format(cfg=json.dumps(cfg), keys=TRAJECTORY)
    # As many devices as this 2-core machine has pool threads: the batched-LAPACK deadlock of
    # kmfdq/_runtime/xla_flags.py is possible (never seen in this short run); a hang fails here, not CI's clock.
    p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    two = {k: np.asarray(v, hundred[k].dtype) for k, v in json.loads(p.stdout.strip().splitlines()[-1]).items()}
    one = {k: hundred[k][:16] for k in two}
    # Every trial is drawn, started and aimed where it would be on one device, and explores alike.
    for key in ("q_start", "q_target", "target"):
        np.testing.assert_array_equal(two[key], one[key], err_msg=key)
    # The same draws: the exploration's scale follows the moves it has seen, so equal up to round-off.
    explore = cfg["controller"]["initial_explore"]
    np.testing.assert_allclose(two["tau_trace"][:, :explore], one["tau_trace"][:, :explore], rtol=1e-5, atol=1e-6)
    # XLA compiles the 2-partition program apart from the 1-device one, so the two differ at float32
    # round-off (docs/reproducibility.md), which DQreg's stopping test and the closed loop grow: the
    # first regressed torques agree to 1e-4 of the 10 N·m limit but where the stopping test flips (on
    # this CI's CPU trial 13's differs by 0.38 N·m, before the prefetch as after it), and each trial's
    # outcome to a couple of primitives. (A trial stepped on another's lane, or a lane mapped wrong,
    # would miss all by far.)
    first = np.abs(two["tau_trace"][:, explore] - one["tau_trace"][:, explore]).max(axis=1)
    assert (first <= 1e-3).sum() >= 14, first
    same = two["reason"] == one["reason"]
    assert same.sum() >= 14, (two["reason"], one["reason"])
    assert np.abs(two["steps"] - one["steps"])[same].max() <= 3, (two["steps"], one["steps"])
    assert (two["steps"] == one["steps"]).mean() >= 0.5, (two["steps"], one["steps"])
