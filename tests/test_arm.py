"""The MJX arm (kmfdq.sim.mjx_arm) and its primitives (kmfdq.sim.primitives) against native MuJoCo and Table 2."""

import dataclasses

import mujoco
import numpy as np
import pytest

import jax
import jax.numpy as jnp
from kmfdq.sim.engine import mjx

from kmfdq.sim import mjx_arm, arm
from kmfdq.algebra import dq, quat
from kmfdq.sim import primitives as P
from kmfdq.errors import ConfigError
from support import FAST_COMPILE, native_rollout

PARAMS = arm.Arm()
PRIM = P.Primitive()
RESIDUAL_SPEED_BOUND = 0.1  # rad/s, max |qvel| after the 0.1 s brake; measured worst ~0.06 (experiments/bench_sim.py)

# Table 2 of the paper (start, targets 1-4): joint angles (deg) that reach them, position (m), Euler XYZ (rad).
TABLE2 = [
    ((125.0, 0.0, -15.0), (-0.85059, 1.2148, -0.12941), (-1.5708, 0.9599, 2.8798)),
    ((165.468, -61.958, 45.481), (-0.6827, 0.9525, 0.3565), (-1.5710, 1.3350, -2.3476)),
    ((135.0, -60.0, 50.0), (-0.1410, 1.1470, 0.3830), (1.5706, 1.3089, 0.8729)),
    ((105.0, -30.0, 20.0), (0.1216, 1.4198, 0.1710), (1.5709, 1.3090, 0.3489)),
    ((125.0, 0.0, -15.0), (-0.8506, 1.2148, -0.1294), (-1.5709, 0.9599, 2.8797)),
]

# Eight arms of different link lengths and masses (the first is Table 1's), starts and primitives.
B = 8
LENGTHS = np.array([[0.5, 0.5, 0.5], [0.4, 0.6, 0.3], [0.7, 0.3, 0.45], [0.3, 0.3, 0.3],
                    [0.6, 0.6, 0.6], [0.5, 0.2, 0.8], [0.45, 0.55, 0.5], [0.8, 0.7, 0.2]])
MASSES = np.array([[1.0, 1.0, 1.0], [1.5, 0.7, 0.4], [0.8, 1.2, 2.0], [0.5, 0.5, 0.5],
                   [2.0, 1.0, 0.5], [1.0, 3.0, 0.3], [0.9, 1.1, 1.0], [0.6, 0.6, 2.5]])
Q0 = np.deg2rad(np.array([[125.0, 0.0, -15.0], [30, 40, 50], [-90, 20, -60], [10, -120, 170],
                          [0, 0, 0], [-170, 90, 45], [60, -30, -90], [135, -60, 50]]))
TAU = np.array([[6.0, -4.0, 3.0], [-2, 8, -9], [10, 10, -10], [-10, 10, 10],
                [10, -10, 10], [3, 0, -7], [14, -25, 0.5], [-10, -10, -10]])  # row 6 exceeds the limit
VARIATION = mjx_arm.Variation(LENGTHS / 0.5, MASSES)  # the eight arms as the paper arm's per-link factors


def paper_arm(lengths, masses=(1.0, 1.0, 1.0)) -> arm.Arm:
    """The paper's arm with other link lengths and masses, as its own DH table."""
    rows = [arm.DH(float(a), 0.0, alpha) for a, alpha in zip(lengths, (0.0, 90.0, 0.0))]
    return arm.Arm(dh=rows, link_masses=tuple(float(m) for m in masses), torque_limit=10.0,
                     joint_range_deg=PARAMS.joint_range_deg, joint_limits=False)


def native_pose(d):
    """The native site pose as a DQ, by the same conversion as mjx_arm.observe."""
    r = quat.from_matrix(jnp.asarray(d.site_xmat[0].reshape(3, 3)))
    return dq.from_rt(r, jnp.asarray(d.site_xpos[0]))


def pose_error(x, y):
    """(position error m, rotation angle rad) between pose DQs x and y."""
    pos = float(jnp.linalg.norm(dq.translation(x) - dq.translation(y)))
    rot = float(quat.angle(quat.mul(quat.conj(dq.rotation(x)), dq.rotation(y))))
    return pos, rot


@pytest.fixture(scope="module")
def model():
    return mjx_arm.build(PARAMS)


@pytest.fixture(scope="module")
def fk():
    return jax.jit(mjx_arm.fk)


@pytest.fixture(scope="module")
def traces():
    return {"execute": 0}


@pytest.fixture(scope="module")
def single(model, traces):
    """Jitted single-instance reset and execute (execute counts its traces)."""

    def counted(m, d, tau, prim, dt):
        traces["execute"] += 1
        return P.execute(m, d, tau, prim, dt)

    return jax.jit(mjx_arm.reset), jax.jit(counted, static_argnames=("prim", "dt"), compiler_options=FAST_COMPILE)


@pytest.fixture(scope="module")
def batch(model):
    """The eight instances after one primitive each, all in one vmapped, jitted call."""
    _, mx = model
    bm, axes = mjx_arm.instances(mx, PARAMS, VARIATION)
    reset = jax.vmap(mjx_arm.reset, in_axes=(axes, 0))
    execute = jax.vmap(P.execute, in_axes=(axes, 0, 0, None, None))
    run = jax.jit(lambda m, q, t: execute(m, reset(m, q), t, PRIM, PARAMS.timestep), compiler_options=FAST_COMPILE)
    data = run(bm, jnp.asarray(Q0), jnp.asarray(TAU))
    return bm, data, jax.vmap(mjx_arm.observe)(data)


def test_params_validate():
    with pytest.raises(ConfigError, match="dh\\[1\\].a"):
        arm.Arm(dh=[arm.DH(0.5, 0, 0), dict(a=float("inf"), d=0, alpha_deg=0)], link_masses=(1, 1),
                  torque_limit=1.0)
    with pytest.raises(ConfigError, match="link_masses"):
        arm.Arm(link_masses=(1.0, 1.0))
    with pytest.raises(ConfigError, match="torque_limit"):
        arm.Arm(torque_limit=0.0)
    with pytest.raises(ConfigError, match="timestep"):
        arm.Arm(timestep=float("nan"))
    with pytest.raises(ConfigError, match="damping"):
        arm.Arm(damping=-1.0)
    with pytest.raises(ConfigError, match="brake_damping"):
        P.Primitive(brake_damping=-1.0)
    with pytest.raises(ConfigError, match="duration"):
        P.Primitive(duration=0.0)
    # one description, however it is spelled: hashable, so a jit static argument
    assert hash(arm.Arm(preset="paper3", link_masses=[1, 1, 1], torque_limit=[10, 10, 10])) == hash(PARAMS)
    assert paper_arm((0.5, 0.5, 0.5)).dh == PARAMS.dh


def test_square_wave_eq18():
    tau = jnp.array([2.0, -1.0, 0.5])
    t = jnp.array([-0.01, 0.0, 0.1499, 0.15, 0.2, 0.3, 0.3001])
    w = P.square_wave(tau, t, 0.3)
    expected = np.array([0, 1, 1, -1, -1, -1, 0])[:, None] * np.asarray(tau)
    np.testing.assert_array_equal(np.asarray(w), expected)


@pytest.mark.parametrize("dt", [0.0005, 0.001, 0.002, 0.004, 0.005, 0.007, 0.01])
def test_schedule_is_eq18_per_step(dt):
    factor, braking = P.schedule(PRIM, dt)
    n_wave, n_brake = P.n_steps(PRIM, dt)
    assert factor.shape == braking.shape == (n_wave + n_brake,)
    assert abs(factor.sum()) < 1e-9  # zero net impulse, whatever dt
    assert abs(np.abs(factor).sum() * dt - PRIM.duration) <= dt * (1 + 1e-9)  # |tau| held all the wave but <= 1 step
    assert not braking[:n_wave].any() and braking[n_wave:].all() and not factor[n_wave:].any()
    # where a step lies inside one half of the wave, it holds eq. 18's value
    mid = (np.arange(n_wave) + 0.5) * dt
    inside = np.abs(np.abs(factor[:n_wave]) - 1) < 1e-12
    sampled = np.asarray(P.square_wave(jnp.ones(1), mid, PRIM.duration))[:, 0]
    np.testing.assert_array_equal(factor[:n_wave][inside], sampled[inside])


def test_mjcf_site_is_dh_frame3():
    other = paper_arm((0.4, 0.6, 0.3))
    m = mujoco.MjModel.from_xml_string(mjx_arm.mjcf(other))
    d = mujoco.MjData(m)
    for q in np.random.default_rng(0).uniform(-np.pi, np.pi, (10, 3)):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        rot, pos = mjx_arm.dh_fk_matrix(other, q)
        np.testing.assert_allclose(d.site_xpos[0], pos, atol=1e-6)
        np.testing.assert_allclose(d.site_xmat[0].reshape(3, 3), rot, atol=1e-6)


def test_fk_reproduces_table2(model, fk, record_metric):
    _, mx = model
    for q, pos, euler in TABLE2:
        q = np.deg2rad(q)
        x = fk(mx, q)
        assert bool(dq.is_unit(x))
        record_metric("mjx_arm.fk vs Table 2 position (m)", np.abs(np.asarray(dq.translation(x)) - pos).max(), 1e-3)
        record_metric("mjx_arm.fk vs Table 2 Euler XYZ (rad)",
               np.abs(np.asarray(quat.to_euler_xyz(dq.rotation(x))) - euler).max(), 1e-3)
        np.testing.assert_allclose(np.asarray(dq.translation(x)), pos, atol=1e-3)
        np.testing.assert_allclose(np.asarray(quat.to_euler_xyz(dq.rotation(x))), euler, atol=1e-3)
        assert dq.dist(x, mjx_arm.dh_fk(PARAMS, jnp.asarray(q))) < 1e-5


def test_mjx_matches_native_rollout(model, single, fk, record_metric):
    _, mx = model
    reset, execute = single
    q0, tau = Q0[0], jnp.asarray(TAU[0])
    data = execute(mx, reset(mx, q0), tau, PRIM, PARAMS.timestep)
    _, d = native_rollout(PARAMS, q0, tau, PRIM)
    np.testing.assert_allclose(np.asarray(data.qpos), d.qpos, atol=1e-4)
    pos, rot = pose_error(mjx_arm.observe(data), native_pose(d))
    record_metric("arm MJX vs native ee position after a primitive (m)", pos, 1e-4)
    record_metric("arm MJX vs native ee rotation after a primitive (rad)", rot, 1e-4)
    assert pos < 1e-4 and rot < 1e-4
    assert float(jnp.max(jnp.abs(data.qpos - q0))) > 0.1  # the primitive did move the arm
    assert dq.dist(mjx_arm.observe(data), fk(mx, data.qpos)) < 1e-5  # the observed pose is that of the final qpos


def test_instances_fields_equal_compiled(model):
    mj_base, mx = model
    bm, axes = mjx_arm.instances(mx, PARAMS, VARIATION)
    batched = {jax.tree_util.keystr(path, simple=True) for path, _ in jax.tree_util.tree_leaves_with_path(axes)}
    assert batched == set(mjx_arm.INSTANCE_FIELDS)
    # fields MuJoCo derives that differ between arms but enter no dynamics of this constraint-free arm
    unused = {"actuator_acc0", "body_invweight0", "dof_invweight0", "dof_M0",
              "geom_aabb", "geom_pos", "geom_rbound", "geom_size"}
    mjx_fields = {f.name for f in dataclasses.fields(mjx.Model)}  # what MJX carries over from MjModel
    for i in range(B):
        m = mujoco.MjModel.from_xml_string(mjx_arm.mjcf(paper_arm(LENGTHS[i], MASSES[i])))
        for name in mjx_arm.INSTANCE_FIELDS:
            np.testing.assert_allclose(np.asarray(getattr(bm, name)[i]), getattr(m, name), rtol=1e-6, atol=1e-9)
        differing = {n for n in mjx_fields if isinstance(getattr(m, n, None), np.ndarray)
                     and getattr(m, n).shape == getattr(mj_base, n).shape
                     and not np.array_equal(getattr(m, n), getattr(mj_base, n))}
        assert differing - set(mjx_arm.INSTANCE_FIELDS) <= unused, differing - set(mjx_arm.INSTANCE_FIELDS) - unused


def test_instances_match_their_native_models(batch, record_metric):
    _, data, poses = batch
    for i in range(B):
        _, d = native_rollout(paper_arm(LENGTHS[i], MASSES[i]), Q0[i], TAU[i], PRIM)
        # joint angles of the light, fast arms drift up to ~7e-5 rad in float32 (1e-13 in float64)
        np.testing.assert_allclose(np.asarray(data.qpos[i]), d.qpos, atol=5e-4)
        pos, rot = pose_error(poses[i], native_pose(d))
        record_metric("arm instances vs own native ee position (m)", pos, 1e-4)
        record_metric("arm instances vs own native ee rotation (rad)", rot, 1e-4)
        assert pos < 1e-4 and rot < 1e-4, (i, pos, rot)


def test_at_rest_after_primitive(batch, record_metric):
    _, data, _ = batch
    speed = np.abs(np.asarray(data.qvel)).max(axis=-1)
    record_metric("arm max |qvel| after the brake (rad/s)", speed.max(), RESIDUAL_SPEED_BOUND)
    assert speed.max() < RESIDUAL_SPEED_BOUND, speed
    assert np.all(np.asarray(data.ctrl) == 0)  # the brake phase ends with zero torque


def test_torque_clipped(model, single):
    _, mx = model
    reset, execute = single
    q0 = Q0[6]
    over = execute(mx, reset(mx, q0), jnp.asarray([14.0, -25.0, 0.5]), PRIM, PARAMS.timestep)
    at = execute(mx, reset(mx, q0), jnp.asarray([10.0, -10.0, 0.5]), PRIM, PARAMS.timestep)
    np.testing.assert_array_equal(np.asarray(over.qpos), np.asarray(at.qpos))


def test_execute_does_not_retrace(model, single, traces):
    _, mx = model
    reset, execute = single
    data = reset(mx, Q0[1])
    before = jax.tree_util.tree_map(lambda x: (x.dtype, x.weak_type, x.shape), data)
    for tau in ([1.0, -2.0, 3.0], [0.5, 0.5, -0.5], [-3.0, 1.0, 0.0]):
        data = execute(mx, data, jnp.asarray(tau), PRIM, PARAMS.timestep)
    after = jax.tree_util.tree_map(lambda x: (x.dtype, x.weak_type, x.shape), data)
    assert before == after
    assert traces["execute"] == 1
    assert data.qpos.dtype == jnp.zeros(()).dtype  # the JAX default float (float32 unless x64)
