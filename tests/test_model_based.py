"""The model-based baseline (kmfdq.controllers.model_based) on the nominal arm: IK, inertia, one planned primitive,
edge cases, and a small study.

The one-step checks run the study's own programs (``rollout.make_rollout`` of the small config
below, one control step on hand-picked trials), so the file traces and compiles the controller once.
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from kmfdq.sim import mjx_arm
from kmfdq import config
from kmfdq.controllers import registry
from kmfdq.harness import family, rollout, sweep
from kmfdq.studies import study
from kmfdq.controllers import model_based as mb
from kmfdq.config import SweepConfig

from support import SMALL, ambient_dtype, lapack_calls  # the harness tests' small study: shared programs

CFG = config.from_dict(SweepConfig, SMALL)
TAU_MAX = CFG.arm.torque_limit[0]  # the same on every joint

# Eight trials on the nominal arm: random starts and goals near (rows 0-3) or far (4-5); row 6 starts
# stretched out (q = 0) with a goal π away on every joint (the wrap's edge); row 7's target is its pose.
RNG = np.random.default_rng(0)
Q = RNG.uniform(-np.pi, np.pi, (8, 3))
Q[6] = 0.0
GOAL = Q + np.concatenate([RNG.uniform(-0.3, 0.3, (4, 3)), RNG.uniform(-np.pi, np.pi, (2, 3)),
                           np.full((1, 3), np.pi), np.zeros((1, 3))])
NEAR, FAR, STRETCHED, AT_TARGET = slice(0, 4), slice(4, 6), 6, 7
WARM_START_NOISE = 0.3  # rad added to init's joint estimate before the step's warm-started pose IK
# |moved − planned| / |planned| of one primitive on the nominal arm, after the SHOOT = 2 corrections:
# measured ≤ 0.027 for whole (unsaturated) steps and ≤ 0.095 for torque-limited ones (32 random moves).
PLAN_RTOL_WHOLE, PLAN_RTOL_LIMITED = 0.05, 0.2


@pytest.fixture(scope="module")
def step():
    """init, then one control step (decide, the primitive on the MJX arm, record) of the eight trials."""
    dtype = ambient_dtype()
    fam = family.family(registry.get("model_based"), CFG)
    # the programs of the small study below (sweep.run's): compiled once
    ro = sweep.programs(CFG, fam, registry.get("model_based"))
    knobs = [family.knobs(fam, CFG)[k] for k in fam.knobs]
    arms = rollout.nominal_setup(CFG.arm, 8, 1, dtype)._replace(  # a budget of one control step
        sigma=jnp.full((8,), CFG.task.sigma, dtype), knobs=jnp.tile(jnp.asarray(knobs, dtype), (8, 1)))
    arms, q, goal = rollout.shard((arms, jnp.asarray(Q, dtype), jnp.asarray(GOAL, dtype)), ro.mesh)
    keys = rollout.shard(jax.random.split(jax.random.key(0), 8), ro.mesh)
    start = ro.start(arms, q, keys)
    init = jax.tree.map(np.asarray, start.cstate)
    noise = jnp.asarray(RNG.uniform(-WARM_START_NOISE, WARM_START_NOISE, (8, 3)), dtype)
    start = start._replace(cstate=start.cstate._replace(q=start.cstate.q + noise))
    lanes = rollout.shard(jnp.arange(8, dtype=jnp.int32), ro.mesh)  # one lane batch, as sweep.run takes it
    after, trace, _ = ro.run_chunk(*ro.take((arms, ro.fk(arms, goal), start), lanes))
    return dict(init=init, new=jax.tree.map(np.asarray, after.cstate), stats=jax.tree.map(np.asarray, after.stats),
                tau=np.asarray(trace.tau[0]), moved=np.asarray(mb.wrap(after.data.qpos - q)),
                summary=ro.summary(arms, after.cstate))


def test_ik_recovers_the_joint_angles_of_a_pose(step):
    # init: multi-start IK of the MJX arm's pose; decide: warm-started 0.3 rad off, and the target's IK.
    init, new = step["init"], step["new"]
    for est, true, res in ((init.q, Q, init.residual), (new.goal, GOAL, new.goal_residual)):
        assert np.all(res <= 1e-4)  # the residuals are DQdist(nominal FK(q̂), pose)
        assert np.abs(np.asarray(mb.wrap(jnp.asarray(est - true)))).max() <= 1e-3
    assert np.all(new.residual[:AT_TARGET] <= 1e-4)


def test_mass_matrix_equals_native_mujoco():
    dtype = ambient_dtype()
    mj_model, model = mjx_arm.build(CFG.arm, dtype)
    got = np.asarray(jax.jit(jax.vmap(lambda q: mb.mass_matrix(model, q)))(jnp.asarray(Q, dtype)))
    data = mujoco.MjData(mj_model)
    for q, m in zip(Q, got):
        data.qpos[:] = q
        mujoco.mj_forward(mj_model, data)
        want = np.zeros((3, 3))
        mujoco.mj_fullM(mj_model, data, want)
        np.testing.assert_allclose(m, want, rtol=1e-4, atol=1e-6)


def test_torque_within_the_limit_and_full_when_far(step):
    tau = step["tau"]
    assert np.all(np.isfinite(tau)) and np.all(np.abs(tau) <= TAU_MAX)
    # Far goals take the whole limit on one joint (one factor for all joints).
    assert np.all(np.abs(tau[np.r_[FAR, STRETCHED]]).max(axis=-1) >= 0.999 * TAU_MAX)


def test_one_primitive_moves_the_joints_as_planned(step, record_metric):
    # The plan is the step the controller expects: its next warm start minus the true start.
    planned = np.asarray(mb.wrap(jnp.asarray(step["new"].q - Q)))
    moved = step["moved"]
    rel = np.linalg.norm(moved - planned, axis=-1) / np.linalg.norm(planned, axis=-1)
    # Near goals are planned whole (the torque limit not reached); far ones torque-limited.
    np.testing.assert_allclose(planned[NEAR], np.asarray(mb.wrap(jnp.asarray(GOAL - Q)))[NEAR], atol=1e-3)
    whole, limited = rel[NEAR], rel[np.r_[FAR, STRETCHED]]
    record_metric("model_based one primitive |moved − planned|/|planned|, whole step", whole.max(), PLAN_RTOL_WHOLE)
    record_metric("model_based one primitive |moved − planned|/|planned|, torque-limited", limited.max(),
                  PLAN_RTOL_LIMITED)
    assert np.all(whole <= PLAN_RTOL_WHOLE) and np.all(limited <= PLAN_RTOL_LIMITED), rel


def test_target_reached_holds_with_finite_state(step):
    stats, new = step["stats"], step["new"]
    # decide said done at once for the trial started on its target only; the others stepped once.
    assert stats.done_step[AT_TARGET] == 0 and np.all(stats.done_step[:AT_TARGET] == -1)
    assert np.all(stats.steps[:AT_TARGET] == 1) and not stats.nan.any()
    assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves(new))
    assert all(np.all(np.isfinite(np.asarray(v))) for v in step["summary"].values())


def test_small_study_reaches_most_targets():
    r = study.run(SMALL, "model_based", progress=False)
    a = r.arrays
    assert a["reached"].sum() >= 6, a["done_step"]
    assert np.all(a["final_dist"][a["reached"]] < CFG.task.sigma)
    assert r.metrics["failures"]["nan"] == 0
    assert set(r.metrics["summary"]) == {"ik_residual", "goal_residual"}
    assert not lapack_calls(SMALL, "model_based")  # its IK's solves too (kmfdq.algebra.spd)
