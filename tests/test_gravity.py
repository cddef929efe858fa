"""Under gravity: the holding torque in a primitive, the learned holding scheme, the rest after success."""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from kmfdq import arm, dq, primitives, quat, registry, results, rollout
from kmfdq.config import ControllerConfig, Primitive, SweepConfig
from kmfdq.controller import Memory, from_tangent, hold_at, kmfdq
from kmfdq.regression import tangent
from kmfdq.robot import Arm

from support import ambient_dtype

PAPER = Arm(preset="paper3", gravity=True)
PRIM = Primitive()


def gravity_torque(desc: Arm, q: np.ndarray) -> np.ndarray:
    """The joint torques that hold the arm still at q (MuJoCo's inverse dynamics): the oracle the
    model-free scheme never sees."""
    m = mujoco.MjModel.from_xml_string(arm.mjcf(desc))
    d = mujoco.MjData(m)
    out = []
    for qi in np.atleast_2d(q):
        d.qpos[:], d.qvel[:], d.qacc[:] = qi, 0, 0
        mujoco.mj_inverse(m, d)
        out.append(d.qfrc_inverse.copy())
    return np.array(out)


@pytest.fixture(scope="module")
def model():
    return arm.build(PAPER, ambient_dtype())[1]


@pytest.fixture(scope="module")
def execute(model):
    """One program for the module: from rest at q (B, n), a primitive with an actuation → (the start
    pose, the pose after, the joint angles after)."""

    def one(q, tau, act):
        start = arm.reset(model, q)
        after = primitives.execute(model, start, tau, PRIM, PAPER.timestep, act)
        return arm.observe(start), arm.observe(after), after.qpos

    return jax.jit(jax.vmap(one))


def test_the_gravity_torque_holds_the_arm_and_no_torque_lets_it_sag(model, execute):
    rng = np.random.default_rng(0)
    q = rng.uniform(-1.5, 1.5, (4, 3))
    q[:, 2] = [0.0, 0.4, -0.4, 0.8]
    g = gravity_torque(PAPER, q)
    assert np.all(np.abs(g[:, 2]) > 1.0) and np.allclose(g[:, :2], 0, atol=1e-9)  # only joint 3 carries load
    dtype = ambient_dtype()
    zero, no = jnp.zeros((4, 3), dtype), jnp.zeros((4,), bool)
    start, _, _ = execute(jnp.asarray(q, dtype), zero, primitives.Actuation(zero, no))
    for braked in (False, True):
        held = execute(jnp.asarray(q, dtype), zero, primitives.Actuation(jnp.asarray(g, dtype), no | braked))[1]
        assert np.max(np.asarray(dq.dist(held, start))) < 1e-4
    sag = execute(jnp.asarray(q, dtype), zero, primitives.Actuation(zero, no))[1]
    assert np.min(np.asarray(dq.dist(sag, start))) > 0.05
    braked = execute(jnp.asarray(q, dtype), zero, primitives.Actuation(zero, ~no))[1]
    creep = np.asarray(dq.dist(braked, start))
    assert np.all(creep > 1e-3) and np.all(creep < 0.1 * np.asarray(dq.dist(sag, start)))  # the brake slows it

    rest = jax.jit(jax.vmap(lambda q, h: arm.observe(primitives.rest(model, arm.reset(model, q), h, 1.0, PRIM,
                                                                       PAPER.timestep))))
    still = np.asarray(dq.dist(rest(jnp.asarray(q, dtype), jnp.asarray(g, dtype)), start))
    slid = np.asarray(dq.dist(rest(jnp.asarray(q, dtype), zero), start))
    assert np.max(still) < 1e-4 and np.min(slid) > 1e-2  # a 1 s rest: held at G, creeping without it


def moved(pose, y):
    """The pose whose displacement from ``pose`` (``dq.rel``, in tangent coordinates: rotation in the body
    frame, translation in the world's) is y (6,)."""
    return dq.from_rt(quat.mul(dq.rotation(pose), dq.rotation(from_tangent(y))), dq.translation(pose) + 2 * y[3:])


def test_the_probe_measures_the_drift_matrix_and_finds_the_hold_in_a_linear_world():
    """The controller alone, in a world where a braked look drifts by D·(hold − G): after the first
    look and the n probe looks its hold is G (any D of full rank), and the next look sees no drift."""
    dtype = ambient_dtype()
    n = 3
    cfg = dataclasses.replace(ControllerConfig(), holding="learned", initial_explore=4)
    ctrl = kmfdq(cfg, n, 10.0)
    rng = np.random.default_rng(1)
    d_true = jnp.asarray(rng.normal(size=(6, n)) * 0.01, dtype)
    g = jnp.asarray([0.4, -1.2, 2.5], dtype)
    pose = dq.from_rt(jnp.asarray([1.0, 0, 0, 0], dtype), jnp.asarray([0.3, 0.2, 0.1], dtype))
    target = dq.from_rt(jnp.asarray([0.0, 1, 0, 0], dtype), jnp.asarray([-0.3, 0.2, 0.4], dtype))
    state = ctrl.init(jax.random.key(0), pose)

    def world(pose, act):
        return moved(pose, d_true @ (act.hold - g))

    for _ in range(n + 1):
        tau, state, decision = ctrl.decide(state, pose, target)
        act = ctrl.actuation(state)
        assert bool(act.braked) and np.all(np.asarray(tau) == 0) and not bool(decision.done)
        after = world(pose, act)
        state = ctrl.record(state, pose, tau, after)
        pose = after
    np.testing.assert_allclose(np.asarray(state.holding.hold), np.asarray(g), atol=2e-3 * float(jnp.max(jnp.abs(g))))
    np.testing.assert_allclose(np.asarray(state.holding.drift), np.asarray(d_true), rtol=0.05, atol=1e-5)
    tau, state, _ = ctrl.decide(state, pose, target)  # one more braked look, after the probe's correction
    act = ctrl.actuation(state)
    assert bool(act.braked)
    assert float(jnp.max(jnp.abs(tangent(dq.rel(pose, world(pose, act)))))) < 1e-4


def test_the_hold_map_predicts_a_hold_that_is_affine_in_the_pose_and_waits_for_enough_moves():
    """Holds that are an affine function of where the moves started, on a 3-D family of poses (an arm of
    three joints): the prediction at a pose of that family off to one side of all of them is that
    function's value (the neighbours' mean, or the nearest one, is not), and until ``kh`` moves are
    stored the hold is the fallback."""
    dtype = ambient_dtype()
    rng = np.random.default_rng(2)
    m, kh, n = 12, 6, 3
    base = dq.from_rt(jnp.asarray([0.9, 0.1, 0.3, 0.2], dtype) / jnp.linalg.norm(jnp.asarray([0.9, 0.1, 0.3, 0.2])),
                      jnp.asarray([0.3, -0.2, 0.5], dtype))
    span = rng.normal(size=(6, n))
    t = jnp.asarray((rng.normal(size=(m, n)) * 0.02 + 0.05) @ span.T, dtype)  # every start to one side of the query
    slope = jnp.asarray(rng.normal(size=(6, n)) * 5, dtype)
    c = jnp.asarray([0.2, -0.1, 2.4], dtype)
    holds = c + t @ slope
    starts = jax.vmap(lambda y: moved(base, y))(t)
    memory = Memory(start=starts, disp=jnp.zeros_like(starts), prim=jnp.zeros((m, n), dtype),
                    count=jnp.asarray(m, jnp.int32))
    limit, fallback = jnp.full((n,), 10.0, dtype), jnp.full((n,), -7.0, dtype)
    pred = hold_at(memory, holds, base, kh, fallback, limit)
    err = float(jnp.max(jnp.abs(pred - c)))
    idx = np.argsort(np.asarray(dq.dist(base, starts)))[:kh]
    assert err < 0.1 * float(jnp.max(jnp.abs(holds[idx].mean(0) - c)))
    assert err < 0.1 * float(jnp.max(jnp.abs(holds[idx[0]] - c)))
    few = memory._replace(count=jnp.asarray(kh - 1, jnp.int32))
    np.testing.assert_array_equal(np.asarray(hold_at(few, holds, base, kh, fallback, limit)), np.asarray(fallback))
    grad = jax.grad(lambda h: jnp.sum(hold_at(memory, h, base, kh, fallback, limit)))(holds)
    assert np.all(np.isfinite(np.asarray(grad)))


def test_after_a_move_the_hold_is_the_hold_maps_prediction_and_a_braked_look_follows():
    """The wiring of ``hold_map``: a moving primitive's record stores the hold it ran at and sets the hold
    to the prediction at the pose it ended at; with ``hold_map: 0`` the hold is kept."""
    dtype = ambient_dtype()
    n, m = 3, 16
    rng = np.random.default_rng(3)
    base = dq.from_rt(jnp.asarray([1.0, 0, 0, 0], dtype), jnp.asarray([0.4, 0.1, 0.2], dtype))
    span = rng.normal(size=(6, n))
    t = jnp.asarray(rng.normal(size=(m, n)) * 0.05 @ span.T, dtype)
    starts = jax.vmap(lambda y: moved(base, y))(t)
    holds = jnp.asarray([0.0, 0.0, 2.0], dtype) + t @ jnp.asarray(rng.normal(size=(6, n)), dtype)
    after = moved(base, jnp.asarray(np.asarray([0.02, -0.01, 0.01]) @ span.T, dtype))
    for kh in (6, 0):
        ctrl = kmfdq(dataclasses.replace(ControllerConfig(), holding="learned", memory=m, hold_map=kh), n, 10.0)
        state = ctrl.init(jax.random.key(0), base)
        mem = state.memory._replace(start=starts, disp=starts, prim=jnp.zeros((m, n), dtype),
                                    count=jnp.asarray(m - 1, jnp.int32))
        hold = jnp.asarray([0.1, -0.1, 1.5], dtype)
        state = state._replace(memory=mem, holding=state.holding._replace(
            holds=holds, hold=hold, settle=jnp.zeros((), bool), ready=jnp.ones((), bool)))
        tau = jnp.asarray([0.5, -0.5, 0.2], dtype)
        out = ctrl.record(state, base, tau, after)
        assert bool(out.holding.settle) and int(out.memory.count) == m
        np.testing.assert_array_equal(np.asarray(out.holding.holds[m - 1]), np.asarray(hold))
        if kh:
            expected = hold_at(out.memory, out.holding.holds, after, kh, hold, jnp.full((n,), 10.0, dtype))
            np.testing.assert_allclose(np.asarray(out.holding.hold), np.asarray(expected), rtol=1e-5, atol=1e-6)
            assert float(jnp.max(jnp.abs(out.holding.hold - hold))) > 0.01
        else:
            np.testing.assert_array_equal(np.asarray(out.holding.hold), np.asarray(hold))


def small_gravity_cfg(holding: str) -> SweepConfig:
    base = SweepConfig()
    return dataclasses.replace(
        base, seed=3, arm=dataclasses.replace(base.arm, gravity=True),
        trials=dataclasses.replace(base.trials, n=4, budget=6),
        controller=dataclasses.replace(base.controller, holding=holding, memory=48, initial_explore=4,
                                       reexplore_max=4),
        run=dataclasses.replace(base.run, chunk=6, lanes=4))


def test_on_the_mjx_arm_the_probe_finds_the_gravity_torque_without_the_model():
    """Six primitives of the learned scheme on the paper arm under gravity (a look, three probe looks,
    the look after the probe's correction, the first exploratory primitive): at the fifth the hold is
    within a few percent of the true gravity torque at the pose the arm is at, which the controller
    never saw."""
    from kmfdq import sweep, trials

    cfg = small_gravity_cfg("learned")
    ctrl = registry.build("kmfdq", cfg)
    assert ctrl.actuation is not None and registry.build("kmfdq", SweepConfig()).actuation is None
    ro = sweep.programs(cfg, ctrl)
    d = trials.sample(cfg, jnp.arange(4))
    setup = rollout.setup_of(d, 100, cfg.controller.sigma, rollout.Physics.of(cfg.arm, cfg.primitive, 1))
    targets = ro.fk(setup, d.q_target)
    carry = ro.start(setup, d.q_start, d.key)
    q0 = np.asarray(carry.data.qpos)
    carry, trace, _ = ro.run_chunk(setup, targets, carry)
    tau = np.asarray(trace.tau)  # (chunk, B, n)
    assert np.all(tau[:5] == 0) and np.all(np.abs(tau[5]).sum(-1) > 0)  # five braked looks, then it moves
    q5 = np.asarray(trace.qpos[4])
    g = gravity_torque(PAPER, q5)
    assert np.all(np.abs(q5 - q0).max(-1) < 0.15)  # the braked looks let it creep, no more
    hold = np.asarray(carry.cstate.holding.hold)
    np.testing.assert_allclose(hold, g, atol=0.05 * np.abs(g).max() + 0.02)


def test_rest_metrics_count_only_reached_poses_still_within_sigma():
    r = {"final_pose": np.tile(np.asarray([1.0, 0, 0, 0, 0, 0, 0, 0], np.float32), (4, 1)),
         "rest_pose": np.tile(np.asarray([1.0, 0, 0, 0, 0, 0.002, 0, 0], np.float32), (4, 1)),
         "rest_drift": np.asarray([0.001, 0.001, 0.02, 0.0]), "rest_dist": np.asarray([0.005, 0.02, 0.005, 0.0])}
    ok = np.asarray([True, True, True, False])
    m = results.rest_metrics(ok, r, 0.01)
    assert m["success_rate_held"] == 0.5 and m["held_of_reached"] == pytest.approx(2 / 3)
    assert m["drift_max"] == 0.02 and m["drift_mm_max"] == pytest.approx(4.0)
