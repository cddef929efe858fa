"""Every arm preset (and arms with joint offsets in both DH conventions): FK against an independent DH
implementation, MJX against native MuJoCo for a primitive, batches of differing arms, joint limits
and friction."""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from kmfdq.sim.engine import mjx

from kmfdq.sim import mjx_arm, arm
from kmfdq.sim import primitives as P
from kmfdq.sim.arm import DH
from support import FAST_COMPILE, native_rollout

PRIM = P.Primitive()
_ROWS = [DH(0.3, 0.1, 90.0, 20.0), DH(0.4, 0.0, -90.0, -35.0), DH(0.2, 0.15, 45.0, 60.0), DH(0.1, 0.05, 0.0, 10.0)]
ARMS = {name: arm.Arm(preset=name) for name in arm.PRESETS} | {
    "offsets_standard": arm.Arm(dh=_ROWS, link_masses=[1.0, 0.8, 0.6, 0.4], torque_limit=5.0,
                                  tool=[0.05, 0.02, 0.1]),
    "offsets_modified": arm.Arm(dh=_ROWS, convention="modified", link_masses=[1.0, 0.8, 0.6, 0.4],
                                  torque_limit=5.0, tool=[0.05, 0.02, 0.1]),
}


def dh_reference(a: arm.Arm, q: np.ndarray) -> np.ndarray:
    """The end effector's 4×4 pose by the textbook DH matrices (float64), written out independently."""
    t = np.eye(4)
    for row, qi in zip(a.dh, q):
        th, al = qi + np.deg2rad(row.offset_deg), np.deg2rad(row.alpha_deg)
        ct, st, ca, sa = np.cos(th), np.sin(th), np.cos(al), np.sin(al)
        if a.convention == "standard":  # Corke: Rz(θ) Tz(d) Tx(a) Rx(α)
            link = np.array([[ct, -st * ca, st * sa, row.a * ct], [st, ct * ca, -ct * sa, row.a * st],
                             [0, sa, ca, row.d], [0, 0, 0, 1]])
        else:  # Craig: Rx(α) Tx(a) Rz(θ) Tz(d)
            link = np.array([[ct, -st, 0, row.a], [st * ca, ct * ca, -sa, -sa * row.d],
                             [st * sa, ct * sa, ca, ca * row.d], [0, 0, 0, 1]])
        t = t @ link
    tool = np.eye(4)
    tool[:3, 3] = a.tool
    return t @ tool


def rotation_angle(r1: np.ndarray, r2: np.ndarray) -> float:
    """The angle of r1ᵀ·r2 from its skew part (accurate for small angles)."""
    e = r1.T @ r2
    v = np.array([e[2, 1] - e[1, 2], e[0, 2] - e[2, 0], e[1, 0] - e[0, 1]]) / 2
    return float(np.arcsin(min(1.0, np.linalg.norm(v))))


def random_q(a: arm.Arm, count: int, seed: int = 0) -> np.ndarray:
    lo, hi = a.range_rad.T
    return np.random.default_rng(seed).uniform(lo, hi, (count, a.n))


@pytest.mark.parametrize("name", sorted(ARMS))
def test_fk_matches_independent_dh(name, record_metric):
    a = ARMS[name]
    mj_model, model = mjx_arm.build(a)
    qs = random_q(a, 16)
    kin = jax.jit(jax.vmap(lambda q: mjx.kinematics(model, mjx.make_data(model).replace(qpos=q))))
    data = kin(jnp.asarray(qs, model.body_pos.dtype))
    rot_dh, pos_dh = jax.jit(lambda q: mjx_arm.dh_fk_matrix(a, q))(jnp.asarray(qs, model.body_pos.dtype))
    native = mujoco.MjData(mj_model)
    worst = np.zeros(4)
    for i, q in enumerate(qs):
        ref = dh_reference(a, q)
        native.qpos[:] = q
        mujoco.mj_kinematics(mj_model, native)
        # the MJCF itself, in float64: exact up to round-off
        np.testing.assert_allclose(native.site_xpos[0], ref[:3, 3], atol=1e-9)
        assert rotation_angle(native.site_xmat[0].reshape(3, 3), ref[:3, :3]) < 1e-9
        got = [(np.asarray(data.site_xpos[i, 0]), np.asarray(data.site_xmat[i, 0]).reshape(3, 3)),
               (np.asarray(pos_dh[i]), np.asarray(rot_dh[i]))]
        for j, (p, r) in enumerate(got):
            worst[2 * j] = max(worst[2 * j], np.abs(p - ref[:3, 3]).max())
            worst[2 * j + 1] = max(worst[2 * j + 1], rotation_angle(r.astype(np.float64), ref[:3, :3]))
    record_metric("MJX FK vs reference DH, every arm (m)", worst[0], 1e-5)
    record_metric("MJX FK vs reference DH, every arm (rad)", worst[1], 1e-5)
    record_metric("mjx_arm.dh_fk vs reference DH, every arm (m)", worst[2], 1e-5)
    record_metric("mjx_arm.dh_fk vs reference DH, every arm (rad)", worst[3], 1e-5)
    assert np.all(worst <= 1e-5), worst


def test_presets_are_the_published_arms():
    """Spot checks of the zero pose against the manufacturers' figures."""
    zero = {name: dh_reference(ARMS[name], np.zeros(ARMS[name].n))[:3, 3] for name in arm.PRESETS}
    np.testing.assert_allclose(zero["paper3"], [1.5, 0, 0], atol=1e-12)
    np.testing.assert_allclose(zero["planar2"], [1.0, 0, 0], atol=1e-12)
    # UR5e at zero: x = a2 + a3, y = −(d4 + d6), z = d1 − d5
    np.testing.assert_allclose(zero["ur5e"], [-0.8172, -0.2329, 0.0628], atol=1e-12)
    # Panda at zero (flange): x = a4 − a5 + a7 = 0.088, z = d1 + d3 + d5 − d_flange
    np.testing.assert_allclose(zero["panda"], [0.088, 0, 0.926], atol=1e-12)
    assert ARMS["ur5e"].torque_limit == (150, 150, 150, 28, 28, 28)
    assert ARMS["panda"].torque_limit == (87, 87, 87, 87, 12, 12, 12)
    # iiwa 14 at zero, upright: z = d1 + d3 + d5 + d7 (flange) = 0.36 + 0.42 + 0.4 + 0.126
    np.testing.assert_allclose(zero["iiwa14"], [0, 0, 1.306], atol=1e-12)
    assert ARMS["iiwa14"].torque_limit == (320, 320, 176, 176, 110, 40, 40)


def _one_primitive(a: arm.Arm, seed: int):
    """A start within the ranges and a primitive at 30–60 % of each joint's limit, both signs."""
    rng = np.random.default_rng(seed)
    q0 = random_q(a, 1, seed)[0]
    if a.joint_limits:  # keep clear of the limits at the start: the motion, not the start, meets them
        lo, hi = a.range_rad.T
        q0 = lo + (hi - lo) * rng.uniform(0.3, 0.7, a.n)
    tau = rng.uniform(0.3, 0.6, a.n) * rng.choice([-1.0, 1.0], a.n) * np.asarray(a.torque_limit)
    return q0, tau


# Limits and friction on one arm (each adds its own constraint rows; the Panda's limits would repeat
# the same code path at twice the compile time).
LIMITED = {
    "ur5e_limits_friction": dataclasses.replace(ARMS["ur5e"], joint_limits=True, friction=1.0,
                                                joint_range_deg=((-30.0, 30.0),) * 6),
}


@pytest.fixture(scope="module")
def execute():
    return jax.jit(lambda m, q, t, dt: P.execute(m, mjx_arm.reset(m, q), t, PRIM, dt), static_argnames="dt",
                   compiler_options=FAST_COMPILE)


@pytest.mark.parametrize("name", sorted(arm.PRESETS) + sorted(LIMITED))
def test_mjx_matches_native_primitive(name, execute, record_metric):
    a = ARMS.get(name) or LIMITED[name]
    _, model = mjx_arm.build(a)
    q0, tau = _one_primitive(a, seed=len(name))
    args = (model, jnp.asarray(q0, model.body_pos.dtype), jnp.asarray(tau, model.body_pos.dtype), a.timestep)
    data = execute(*args)
    m, d = native_rollout(a, q0, tau, PRIM)
    moved = np.abs(d.qpos - q0).max()
    assert moved > 0.05, moved  # the primitive did move the arm
    # M_jj, which the brake reads, from MJX's sparse layout as from native MuJoCo (both at the last step)
    np.testing.assert_allclose(mjx_arm.mass_diagonal(model, data), mjx_arm.native_mass_diagonal(m, d), rtol=1e-3)
    dq_ = np.abs(np.asarray(data.qpos) - d.qpos).max()
    pos = np.abs(np.asarray(data.site_xpos[0]) - d.site_xpos[0]).max()
    rot = rotation_angle(np.asarray(data.site_xmat[0], np.float64).reshape(3, 3), d.site_xmat[0].reshape(3, 3))
    record_metric("MJX vs native after a primitive, every preset: joints (rad)", dq_, 1e-3)
    record_metric("MJX vs native after a primitive, every preset: ee position (m)", pos, 1e-4)
    record_metric("MJX vs native after a primitive, every preset: ee rotation (rad)", rot, 1e-3)
    assert dq_ < 1e-3 and pos < 1e-4 and rot < 1e-3, (dq_, pos, rot)
    if a.joint_limits:  # soft limits: a small overshoot, nothing like an unlimited joint's travel
        lo, hi = a.range_rad.T
        assert np.all(d.qpos >= lo - 0.05) and np.all(d.qpos <= hi + 0.05), (d.qpos, lo, hi)
        free = native_rollout(dataclasses.replace(a, joint_limits=False, friction=0.0), q0, tau, PRIM)[1]
        assert np.any((free.qpos < lo - 0.05) | (free.qpos > hi + 0.05))  # without limits it would leave them
        # MJX's CG solver (mjx_arm.build): no LAPACK kernel in the step, where Newton's potrf/trsm would wait
        # on XLA's intra-op pool (the two-device deadlock, kmfdq/_runtime/xla_flags.py)
        assert "lapack_" not in execute.lower(*args).as_text()


def test_friction_holds_a_torque_below_it():
    a = dataclasses.replace(ARMS["planar2"], friction=2.0)
    _, d = native_rollout(a, np.zeros(2), np.array([1.0, -1.5]), PRIM)  # |τ| < frictionloss on both joints
    _, free = native_rollout(ARMS["planar2"], np.zeros(2), np.array([1.0, -1.5]), PRIM)
    assert np.abs(d.qpos).max() < 0.05 * np.abs(free.qpos).max()


def test_batch_of_differing_arms_matches_each_native_model(execute, record_metric):
    """Four variations (per-row length factors and masses) of a modified-DH arm with offsets and a
    tool, in one vmapped program: every field a row or mass changes (a 4-joint arm compiles in a
    fraction of a UR5e's time and exercises the same formulas)."""
    a = ARMS["offsets_modified"]
    rng = np.random.default_rng(3)
    scale = rng.uniform(0.7, 1.3, (4, a.n))
    masses = np.asarray(a.link_masses) * rng.uniform(0.6, 1.4, (4, a.n))
    _, model = mjx_arm.build(a)
    dtype = model.body_pos.dtype
    bm, axes = mjx_arm.instances(model, a, mjx_arm.Variation(jnp.asarray(scale, dtype), jnp.asarray(masses, dtype)))
    q0, tau = zip(*(_one_primitive(a, seed) for seed in range(4)))
    run = jax.jit(jax.vmap(lambda m, q, t: P.execute(m, mjx_arm.reset(m, q), t, PRIM, a.timestep),
                           in_axes=(axes, 0, 0)), compiler_options=FAST_COMPILE)
    data = run(bm, jnp.asarray(np.stack(q0), dtype), jnp.asarray(np.stack(tau), dtype))
    for i in range(4):
        actual = dataclasses.replace(arm.scaled(a, scale[i]), link_masses=tuple(masses[i]))
        m, d = native_rollout(actual, q0[i], tau[i], PRIM)
        for name in mjx_arm.INSTANCE_FIELDS:
            np.testing.assert_allclose(np.asarray(getattr(bm, name)[i]), getattr(m, name), rtol=1e-5, atol=1e-6)
        pos = np.abs(np.asarray(data.site_xpos[i, 0]) - d.site_xpos[0]).max()
        record_metric("batch of 4 differing arms vs own native ee position (m)", pos, 1e-4)
        assert pos < 1e-4, (i, pos)
        np.testing.assert_allclose(np.asarray(data.qpos[i]), d.qpos, atol=1e-3)
