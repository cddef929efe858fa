"""Under gravity: the holding torque in a primitive, the learned holding scheme, the rest after success."""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from kmfdq.sim import mjx_arm, primitives
from kmfdq.algebra import dq, quat
from kmfdq.controllers import registry
from kmfdq.harness import results, rollout
from kmfdq.config import ControllerConfig, Primitive, SweepConfig
from kmfdq.controllers.contract import Actuation
from kmfdq.controllers.kmf_dq import from_tangent, kmfdq
from kmfdq.sim.arm import Arm

from support import ambient_dtype, lapack_calls

PAPER = Arm(preset="paper3", gravity=True)
PRIM = Primitive()


def gravity_torque(desc: Arm, q: np.ndarray) -> np.ndarray:
    """The joint torques that hold the arm still at q (MuJoCo's inverse dynamics): the oracle the
    model-free scheme never sees."""
    m = mujoco.MjModel.from_xml_string(mjx_arm.mjcf(desc))
    d = mujoco.MjData(m)
    return np.array([mjx_arm.gravity_torque(m, d, qi) for qi in np.atleast_2d(q)])


@pytest.fixture(scope="module")
def model():
    return mjx_arm.build(PAPER, ambient_dtype())[1]


@pytest.fixture(scope="module")
def execute(model):
    """One program for the module: from rest at q (B, n), a primitive with an actuation → (the start
    pose, the pose after, the joint angles after)."""

    def one(q, tau, act):
        start = mjx_arm.reset(model, q)
        after = primitives.execute(model, start, tau, PRIM, PAPER.timestep, act)
        return mjx_arm.observe(start), mjx_arm.observe(after), after.qpos

    return jax.jit(jax.vmap(one))


def test_the_gravity_torque_holds_the_arm_and_no_torque_lets_it_sag(model, execute):
    rng = np.random.default_rng(0)
    q = rng.uniform(-1.5, 1.5, (4, 3))
    q[:, 2] = [0.0, 0.4, -0.4, 0.8]
    g = gravity_torque(PAPER, q)
    assert np.all(np.abs(g[:, 2]) > 1.0) and np.allclose(g[:, :2], 0, atol=1e-9)  # only joint 3 carries load
    dtype = ambient_dtype()
    zero, none = jnp.zeros((4, 3), dtype), jnp.zeros((4, 0, 3), dtype)
    start, sag, _ = execute(jnp.asarray(q, dtype), zero, Actuation(zero, none, none))
    held = execute(jnp.asarray(q, dtype), zero, Actuation(jnp.asarray(g, dtype), none, none))[1]
    assert np.max(np.asarray(dq.dist(held, start))) < 1e-4
    assert np.min(np.asarray(dq.dist(sag, start))) > 0.05

    rest = jax.jit(jax.vmap(lambda q, h, s: mjx_arm.observe(primitives.rest(model, mjx_arm.reset(model, q), h, s, PRIM,
                                                                          PAPER.timestep)), (0, 0, None)),
                   static_argnums=2)
    still = np.asarray(dq.dist(rest(jnp.asarray(q, dtype), jnp.asarray(g, dtype), 1.0), start))
    slid = np.asarray(dq.dist(rest(jnp.asarray(q, dtype), zero, 1.0), start))
    assert np.max(still) < 1e-4 and np.min(slid) > 1e-2  # a 1 s rest: held at G, creeping without it
    creep = np.asarray(dq.dist(rest(jnp.asarray(q, dtype), zero, PRIM.look), start))  # one look phase
    assert np.all(creep > 1e-3) and np.all(creep < 0.1 * np.asarray(dq.dist(sag, start)))  # the brake slows it


def test_a_look_phase_brakes_each_joint_by_its_own_factor(model):
    """``primitives.rest`` with one brake damping per joint (the scaled-brake look of a redundant arm):
    with joint 3's brake doubled, joint 3 (which carries the load) creeps about half as far at a zero
    hold, the heavily braked creep being its torque over its damping."""
    dtype = ambient_dtype()
    q = jnp.asarray(np.random.default_rng(1).uniform(-1.5, 1.5, (4, 3)), dtype)
    rest = jax.jit(jax.vmap(lambda q, b: primitives.rest(model, mjx_arm.reset(model, q), jnp.zeros(3, dtype), PRIM.look,
                                                         PRIM, PAPER.timestep, PRIM.brake_damping * b).qpos,
                            (0, None)))
    one = np.asarray(rest(q, jnp.ones(3, dtype)) - q)[:, 2]
    stiff = np.asarray(rest(q, jnp.asarray([1.0, 1.0, 2.0], dtype)) - q)[:, 2]
    assert np.all(np.abs(one) > 1e-3)
    np.testing.assert_allclose(stiff / one, 0.5, atol=0.05)


def moved(pose, y):
    """The pose whose displacement from ``pose`` (``dq.rel``, in tangent coordinates: rotation in the body
    frame, translation in the world's) is y (6,)."""
    return dq.from_rt(quat.mul(dq.rotation(pose), dq.rotation(from_tangent(y))), dq.translation(pose) + 2 * y[3:])


def linear_world(n, seed):
    """A world in which a look phase creeps the arm by D·diag(1/brake)·(hold − G) and a primitive moves it by y (6,) of
    its torque (a fixed linear map), and the controller that lives in it."""
    dtype = ambient_dtype()
    rng = np.random.default_rng(seed)
    d_true = jnp.asarray(rng.normal(size=(6, n)) * 0.01, dtype)
    g = jnp.asarray(rng.uniform(-3, 3, n), dtype)
    wave = jnp.asarray(rng.normal(size=(6, n)) * 0.02, dtype)

    def step(ctrl, state, pose, target):
        """One primitive: decide, move, record, the look phases, watch → (tau, state, pose after, creeps)."""
        tau, state, decision = ctrl.decide(state, pose, target)
        act = ctrl.actuation(state)
        settled = moved(pose, wave @ tau)
        state = ctrl.record(state, pose, tau, settled)
        looks, at = [], settled
        brakes = jnp.concatenate([jnp.ones_like(act.brake[:1]), act.brake])
        for h, brake in zip(jnp.concatenate([act.hold[None], act.hold + act.probe]), brakes):
            at = moved(at, (d_true / brake) @ (h - g))  # a braked joint turns at its torque over its damping
            looks.append(at)
        state = ctrl.watch(state, settled, jnp.stack(looks))
        return tau, state, at, decision

    pose = dq.from_rt(jnp.asarray([1.0, 0, 0, 0], dtype), jnp.asarray([0.3, 0.2, 0.1], dtype))
    target = dq.from_rt(jnp.asarray([0.0, 1, 0, 0], dtype), jnp.asarray([-0.3, 0.2, 0.4], dtype))
    return d_true, g, step, pose, target


@pytest.mark.parametrize("n, probes", [(3, None), (3, 1), (7, None)])
def test_the_looks_measure_the_drift_matrix_and_find_the_hold_in_a_linear_world(n, probes):
    """In a linear world (look phases creep by D·diag(1/brake)·(hold − G)): the first primitives only
    look, one per ``probes`` columns of D (n / probes of them, not stored as observations); once every
    column is measured the hold is G and the drift matrix D (any D of full rank), and the controller
    moves, the hold staying G and the columns probed in turn. With seven joints D (6, 7) has a null
    space that no look at one brake sees: the last look phase, at a brake scaled per joint, finds G's
    component in it too."""
    cfg = dataclasses.replace(ControllerConfig(), holding="learned", initial_explore=4, probes=probes)
    ctrl = kmfdq(cfg, n, 10.0)
    d_true, g, step, pose, target = linear_world(n, 1)
    state = ctrl.init(jax.random.key(0), pose)
    per = probes or n
    extra = int(n > 6)
    for i in range(n // per):
        assert not bool(jnp.all(state.holding.measured))
        act = ctrl.actuation(state)
        assert act.probe.shape == act.brake.shape == (per + extra, n)
        assert np.count_nonzero(np.asarray(act.probe)) == per
        assert np.count_nonzero(np.asarray(act.brake) != 1) == extra * (n - 1)  # r_1 = 1, the rest distinct
        tau, state, pose, decision = step(ctrl, state, pose, target)
        assert np.all(np.asarray(tau) == 0) and not bool(decision.exploring) and int(state.memory.count) == 0
    assert bool(jnp.all(state.holding.measured))
    tol = 2e-3 * float(jnp.max(jnp.abs(g)))
    np.testing.assert_allclose(np.asarray(state.holding.hold), np.asarray(g), atol=tol)
    np.testing.assert_allclose(np.asarray(state.holding.drift), np.asarray(d_true), rtol=0.05, atol=1e-5)
    for i in range(3):
        column = int(state.holding.column)
        tau, state, pose, decision = step(ctrl, state, pose, target)
        assert bool(decision.exploring) and np.abs(np.asarray(tau)).sum() > 0 and int(state.memory.count) == i + 1
        assert int(state.holding.column) == (column + per) % n
        np.testing.assert_allclose(np.asarray(state.holding.hold), np.asarray(g), atol=tol)


def test_without_the_learned_scheme_the_controller_neither_holds_nor_watches():
    ctrl = kmfdq(ControllerConfig(), 3, 10.0)
    assert ctrl.actuation is None and ctrl.watch is None and ctrl.init(jax.random.key(0), dq.identity()).holding is None


def small_gravity_cfg(holding: str) -> SweepConfig:
    base = SweepConfig()
    return dataclasses.replace(
        base, seed=3, arm=dataclasses.replace(base.arm, gravity=True),
        trials=dataclasses.replace(base.trials, n=4, budget=6),
        controller=dataclasses.replace(base.controller, holding=holding, memory=48, initial_explore=4,
                                       reexplore_max=4),
        run=dataclasses.replace(base.run, chunk=6, lanes=4))


def test_on_the_mjx_arm_the_looks_find_the_gravity_torque_without_the_model():
    """Six primitives of the learned scheme on the paper arm under gravity: the first only looks (its wave
    zero), then it explores; after them the hold is within 1 % of the limit of the true gravity torque at
    the pose the arm is at, which the controller never saw (joint 3, which carries the load, within 0.03
    N·m). The braked lag makes the unloaded joints' corrections overshoot, so they converge over several
    primitives rather than one."""
    from kmfdq.harness import sweep, trials

    cfg = small_gravity_cfg("learned")
    ctrl = registry.get("kmfdq").build(cfg)
    assert ctrl.actuation is not None and ctrl.watch is not None
    assert registry.get("kmfdq").build(SweepConfig()).watch is None
    ro = sweep.programs(cfg, ctrl)
    d = trials.sample(cfg, jnp.arange(4))
    setup = rollout.setup_of(d, 100, cfg.task.sigma, rollout.Physics.of(cfg.arm, cfg.primitive, 1))
    targets = ro.fk(setup, d.q_target)
    carry = ro.start(setup, d.q_start, d.key)
    carry, trace, _ = ro.run_chunk(setup, targets, carry)
    tau = np.asarray(trace.tau)  # (chunk, B, n)
    assert np.all(tau[0] == 0) and np.all(np.abs(tau[1:]).sum(-1) > 0)  # a look, then it moves
    q = np.asarray(carry.data.qpos)
    g = gravity_torque(PAPER, q)
    hold = np.asarray(carry.cstate.holding.hold)
    np.testing.assert_allclose(hold, g, atol=0.01 * 10.0)
    np.testing.assert_allclose(hold[:, 2], g[:, 2], atol=0.03)
    assert not lapack_calls(cfg, ctrl)  # the hold's least squares too (kmfdq.algebra.spd)


def test_rest_metrics_count_only_reached_poses_still_within_sigma():
    r = {"final_pose": np.tile(np.asarray([1.0, 0, 0, 0, 0, 0, 0, 0], np.float32), (4, 1)),
         "rest_pose": np.tile(np.asarray([1.0, 0, 0, 0, 0, 0.002, 0, 0], np.float32), (4, 1)),
         "rest_drift": np.asarray([0.001, 0.001, 0.02, 0.0]), "rest_dist": np.asarray([0.005, 0.02, 0.005, 0.0])}
    ok = np.asarray([True, True, True, False])
    m = results.rest_metrics(ok, r, 0.01)
    assert m["success_rate_held"] == 0.5 and m["held_of_reached"] == pytest.approx(2 / 3)
    assert m["drift_max"] == 0.02 and m["drift_mm_max"] == pytest.approx(4.0)
