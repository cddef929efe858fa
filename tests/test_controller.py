"""The KMF-DQ controller in isolation: pose-only inputs, holding, exploring, recording, surprise."""

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from kmfdq.controllers import kmf_dq
from kmfdq.algebra import dq, quat
from kmfdq.config import ControllerConfig, TaskConfig

ROOT = Path(__file__).resolve().parents[1]
CFG = ControllerConfig(k=4, memory=16, initial_explore=4, reexplore_count=2, reexplore_max=3)
CTRL = kmf_dq.kmfdq(CFG, n_joints=3, tau_max=10.0)
DECIDE = jax.jit(CTRL.decide)
RECORD = jax.jit(CTRL.record)


def pose(angle, t):
    return dq.from_rt(quat.from_axis_angle(jnp.array([0.0, 0.0, 1.0]), angle), jnp.asarray(t, jnp.float32))


def test_explores_first_then_regresses():
    p = pose(0.0, [0.5, 0.0, 0.0])
    target = pose(0.3, [0.4, 0.2, 0.1])
    s = CTRL.init(jax.random.key(0), p)
    for i in range(CFG.initial_explore):
        scale = float(s.scale)  # explore_scale at first, then sized to the moves seen (explore_size)
        tau, s, d = DECIDE(s, p, target)
        assert (bool(s.exploring) and bool(d.exploring) and not bool(d.done)
                and np.all(np.abs(np.asarray(tau)) <= scale * 10.0 * (1 + 1e-6)))
        assert i > 0 or scale == np.float32(CFG.explore_scale)
        # A fake arm whose displacement is linear in the torque.
        p2 = dq.mul(p, pose(0.05 * tau[2], 0.01 * tau))
        s = RECORD(s, p, tau, p2)
    assert int(s.memory.count) == CFG.initial_explore
    tau, s2, d = DECIDE(s, p, target)
    assert not bool(s2.exploring) and not bool(s2.done) and not bool(d.exploring)
    assert np.all(np.isfinite(np.asarray(tau))) and np.all(np.abs(np.asarray(tau)) <= 10.0)
    assert int(s2.explore_left) == 0


def test_exploration_sized_to_the_arm():
    """explore_size: on a fake arm whose displacement is linear in the torque, with a gain no setting
    knows, the exploratory moves after the first have the DQdist ``explore_size`` asks for (on average:
    a uniform draw's size varies), whatever the gain."""
    cfg = dataclasses.replace(CFG, initial_explore=12, memory=16, explore_size=0.02)
    ctrl = kmf_dq.kmfdq(cfg, n_joints=3, tau_max=10.0)
    decide, record = jax.jit(ctrl.decide), jax.jit(ctrl.record)
    p, target = pose(0.0, [0.5, 0.0, 0.0]), pose(0.3, [0.4, 0.2, 0.1])
    for gain in (1.0, 10.0):
        s, moved = ctrl.init(jax.random.key(3), p), []
        for _ in range(cfg.initial_explore):
            tau, s, _ = decide(s, p, target)
            p2 = dq.mul(p, pose(0.01 * gain * tau[2], 0.01 * gain * tau))
            moved.append(float(dq.dist(p, p2)))
            s = record(s, p, tau, p2)
        assert 0.5 * cfg.explore_size < np.exp(np.mean(np.log(moved[1:]))) < 1.5 * cfg.explore_size, (gain, moved)
        assert moved[0] > 2 * cfg.explore_size if gain == 10.0 else moved[0] < 0.5 * cfg.explore_size


def test_a_fit_that_is_not_finite_is_never_sent():
    """A local model that answers NaN (a degenerate neighbourhood) gives an exploratory primitive instead:
    the torques a trial sends are always finite."""
    nan_fit = lambda desired, psi, a, tau_max: kmf_dq.LocalFit(jnp.full((3,), jnp.nan), jnp.full((8,), jnp.nan),
                                                               jnp.asarray(jnp.nan))
    ctrl = kmf_dq.kmfdq(CFG, n_joints=3, tau_max=10.0, local_model=nan_fit)
    p, target = pose(0.0, [0.5, 0.0, 0.0]), pose(0.3, [0.4, 0.2, 0.1])
    s = ctrl.init(jax.random.key(4), p)
    for i in range(CFG.initial_explore + 3):
        tau, s, d = ctrl.decide(s, p, target)
        assert np.all(np.isfinite(np.asarray(tau))) and bool(d.exploring), i
        p2 = dq.mul(p, pose(0.05 * tau[2], 0.01 * tau))
        s = ctrl.record(s, p, tau, p2)
        assert int(s.explore_left) >= 0 and np.isfinite(float(s.residual))


def test_holds_at_target_and_freezes():
    p = pose(0.1, [0.5, 0.2, 0.0])
    s = CTRL.init(jax.random.key(1), p)
    near = dq.mul(p, pose(1e-4, [1e-4, 0, 0]))
    tau, s, d = DECIDE(s, p, near)
    assert bool(s.done) and bool(d.done) and np.all(np.asarray(tau) == 0)
    s2 = RECORD(s, p, tau, pose(1.0, [1.0, 1.0, 1.0]))
    assert int(s2.memory.count) == 0  # frozen: nothing recorded once done


def test_confirm_looks_again_before_holding():
    ctrl = kmf_dq.kmfdq(CFG, n_joints=3, tau_max=10.0, task=TaskConfig(confirm=2))
    p = pose(0.1, [0.5, 0.2, 0.0])
    near = dq.mul(p, pose(1e-4, [1e-4, 0, 0]))
    s = ctrl.init(jax.random.key(1), p)
    tau, s, d = ctrl.decide(s, p, near)  # the first look within σ: zero torque, not yet held
    assert (not bool(d.done) and not bool(d.exploring) and bool(kmf_dq.looked(s.done, s.within))
            and np.all(np.asarray(tau) == 0))
    assert int(s.explore_left) == CFG.initial_explore  # a look is not an exploration
    s = ctrl.record(s, p, tau, p)
    assert int(s.memory.count) == 0  # and teaches nothing
    away = pose(0.3, [0.2, 0.2, 0.0])
    _, s_away, d_away = ctrl.decide(s, away, near)  # seen outside σ again: the count starts over
    assert not bool(d_away.done) and int(s_away.within) == 0
    tau, s, d = ctrl.decide(s, p, near)  # the second look in a row: hold
    assert bool(d.done) and int(s.within) == 2


def test_surprise_triggers_bounded_reexploration():
    p = pose(0.0, [0.5, 0.0, 0.0])
    s = CTRL.init(jax.random.key(2), p)._replace(explore_left=jnp.zeros((), jnp.int32))
    anticipated = pose(0.0, [0.04, 0.0, 0.0])
    s = s._replace(anticipated=anticipated, exploring=jnp.zeros((), bool))
    # Achieved as anticipated: no surprise.
    s_ok = RECORD(s, p, jnp.ones(3), dq.mul(p, anticipated))
    assert int(s_ok.explore_left) == 0
    # Achieved something else: re-explore reexplore_count primitives, at most reexplore_max in all.
    far = dq.from_rt(dq.rotation(p), dq.translation(p) + jnp.array([0.0, 0.1, 0.0]))
    s1 = RECORD(s, p, jnp.ones(3), far)
    assert int(s1.explore_left) == 2 and int(s1.reexplored) == 2
    s1 = s1._replace(explore_left=jnp.zeros((), jnp.int32))
    s2 = RECORD(s1, p, jnp.ones(3), far)
    assert int(s2.explore_left) == 1 and int(s2.reexplored) == 3  # capped at reexplore_max = 3
    s3 = RECORD(s2._replace(explore_left=jnp.zeros((), jnp.int32)), p, jnp.ones(3), far)
    assert int(s3.explore_left) == 0


def test_nearest_uses_start_poses_and_ignores_empty_slots():
    p = pose(0.0, [0.5, 0.0, 0.0])
    s = CTRL.init(jax.random.key(3), p)
    starts = [pose(0.0, [0.5 + 0.1 * i, 0, 0]) for i in range(6)]
    for st in starts:
        s = RECORD(s, st, jnp.zeros(3), st)
    idx = np.asarray(kmf_dq.nearest(s.memory, pose(0.0, [0.78, 0, 0]), 4))
    assert sorted(idx.tolist()) == [1, 2, 3, 4]  # starts 0.6–0.9 are nearest to 0.78; slots ≥ 6 are empty


def test_nearest_prefers_fresh_entries_and_falls_back_on_stale_ones():
    p = pose(0.0, [0.5, 0.0, 0.0])
    s = CTRL.init(jax.random.key(3), p)
    for i in range(6):
        st = pose(0.0, [0.5 + 0.1 * i, 0, 0])
        s = RECORD(s, st, jnp.zeros(3), st)
    q = pose(0.0, [0.78, 0, 0])
    # entries 0-2 stale: the three fresh ones first, then the nearest stale one (start 0.7)
    assert sorted(np.asarray(kmf_dq.nearest(s.memory, q, 4, 3)).tolist()) == [2, 3, 4, 5]
    assert sorted(np.asarray(kmf_dq.nearest(s.memory, q, 4, 0)).tolist()) == [1, 2, 3, 4]
    # the ring's write indices: slot j of a memory of 16 that has seen 20 entries holds write 16 + j (j < 4)
    ring = s.memory._replace(count=jnp.asarray(20, jnp.int32))
    assert np.asarray(kmf_dq.written_at(ring)).tolist() == [16, 17, 18, 19] + list(range(4, 16))


def test_forget_on_surprise_makes_older_entries_stale():
    ctrl = kmf_dq.kmfdq(dataclasses.replace(CFG, forget="surprise"), n_joints=3, tau_max=10.0)
    p = pose(0.0, [0.5, 0.0, 0.0])
    s = ctrl.init(jax.random.key(2), p)._replace(explore_left=jnp.zeros((), jnp.int32))
    for _ in range(3):
        s = ctrl.record(s, p, jnp.ones(3), p)
    anticipated = pose(0.0, [0.04, 0.0, 0.0])
    s = s._replace(anticipated=anticipated, exploring=jnp.zeros((), bool))
    assert int(ctrl.record(s, p, jnp.ones(3), dq.mul(p, anticipated)).fresh_from) == 0  # as anticipated
    far = dq.from_rt(dq.rotation(p), dq.translation(p) + jnp.array([0.0, 0.1, 0.0]))
    s1 = ctrl.record(s, p, jnp.ones(3), far)
    assert int(s1.fresh_from) == 3 and int(s1.memory.count) == 4  # the surprising entry is the first fresh one
    keep = kmf_dq.kmfdq(dataclasses.replace(CFG, forget="none"), n_joints=3, tau_max=10.0)
    assert int(keep.record(s, p, jnp.ones(3), far).fresh_from) == 0  # forget: none keeps every entry fresh


def test_subgoal_is_capped_and_on_the_screw_path():
    p, t = pose(0.0, [0.5, 0.0, 0.0]), pose(1.0, [0.0, 0.5, 0.3])
    g = kmf_dq.subgoal(p, t, 0.05)
    assert abs(float(dq.dist(p, g)) - 0.05) < 0.01
    assert float(dq.dist(g, t)) < float(dq.dist(p, t))
    close = dq.mul(p, pose(0.001, [0.001, 0, 0]))
    assert float(dq.dist(kmf_dq.subgoal(p, close, 0.05), close)) < 1e-6


def test_decide_vmaps_over_trials():
    ps = jax.vmap(lambda a: pose(a, [0.5, a, 0.0]))(jnp.linspace(0, 0.3, 5))
    s = jax.vmap(CTRL.init)(jax.random.split(jax.random.key(4), 5), ps)
    tau, s2, d = jax.jit(jax.vmap(CTRL.decide))(s, ps, ps[::-1])
    assert tau.shape == (5, 3) and s2.memory.start.shape == (5, 16, 8) and d.done.shape == (5,)
