"""The baselines' update rules on fake arms whose displacement is exactly linear in the torque."""

import jax
import jax.numpy as jnp
import numpy as np

from kmfdq.controllers import broyden, kmf_dq
from kmfdq.algebra import dq, quat
from kmfdq.config import BroydenConfig, ControllerConfig
from kmfdq.algebra.regression import tangent

CFG = ControllerConfig(k=4, memory=16, initial_explore=4, reexplore_count=2, reexplore_max=3, step_cap=0.1)
J_TRUE = jnp.asarray(np.random.default_rng(0).normal(scale=0.02, size=(6, 3)))  # tangent per N·m


def linear_arm(pose, tau):
    """The pose after primitive tau: displaced by d = from_tangent(J_TRUE·tau) in eq. 9's sense,
    so that dq.rel(pose, after) = d exactly."""
    d = kmf_dq.from_tangent(J_TRUE.astype(pose.dtype) @ tau)
    return dq.from_rt(quat.mul(dq.rotation(pose), dq.rotation(d)), dq.translation(pose) + dq.translation(d))


def start_pose():
    return kmf_dq.from_tangent(jnp.asarray([0.1, -0.2, 0.3, 0.25, 0.1, 0.05]))


def test_from_tangent_inverts_tangent():
    y = jnp.asarray(np.random.default_rng(1).normal(scale=0.3, size=(50, 6)))
    np.testing.assert_allclose(tangent(kmf_dq.from_tangent(y)), y, atol=2e-6)


def test_secant_update_explains_the_last_step_and_nothing_else():
    rng = np.random.default_rng(2)
    jac, b, dy = (jnp.asarray(rng.normal(size=s)) for s in ((6, 3), (3,), (6,)))
    new = broyden.secant_update(jac, b, dy)
    np.testing.assert_allclose(new @ b, dy, atol=1e-5)  # the secant condition
    v = jnp.cross(b, jnp.asarray(rng.normal(size=3)))  # ⟂ b: unchanged
    np.testing.assert_allclose(new @ v, jac @ v, atol=1e-5)
    np.testing.assert_array_equal(broyden.secant_update(jac, jnp.zeros(3), dy), jac)  # b = 0: no update


def test_damped_step_is_the_pseudo_inverse_when_undamped():
    rng = np.random.default_rng(3)
    jac, y = jnp.asarray(rng.normal(size=(6, 3))), jnp.asarray(rng.normal(size=6))
    np.testing.assert_allclose(broyden.damped_step(jac, y, 0.0), jnp.linalg.pinv(jac) @ y, rtol=1e-4, atol=1e-5)
    assert float(jnp.linalg.norm(broyden.damped_step(jac, y, 1.0))) < float(jnp.linalg.norm(jnp.linalg.pinv(jac) @ y))
    assert np.all(np.isfinite(broyden.damped_step(jnp.zeros((6, 3)), y, 1e-3)))  # no estimate yet: finite


def test_broyden_fits_the_exploration_then_steps_to_the_subgoal():
    c = broyden.broyden(CFG, BroydenConfig(damping=1e-6), n_joints=3, tau_max=10.0)
    decide, record = jax.jit(c.decide), jax.jit(c.record)
    p = start_pose()
    target = linear_arm(p, jnp.asarray([3.0, -2.0, 4.0]))
    s = c.init(jax.random.key(0), p)
    for _ in range(CFG.initial_explore):
        tau, s, d = decide(s, p, target)
        assert bool(d.exploring) and np.all(np.abs(np.asarray(tau)) <= CFG.explore_scale * 10.0)
        p_next = linear_arm(p, tau)
        s = record(s, p, tau, p_next)
        p = p_next
    np.testing.assert_allclose(s.jac, J_TRUE, atol=2e-4)  # least squares of an exact linear map
    tau, s, d = decide(s, p, target)
    assert not bool(d.exploring) and not bool(d.done)
    y = tangent(dq.rel(p, kmf_dq.subgoal(p, target, CFG.step_cap, CFG.final_cap)))
    np.testing.assert_allclose(J_TRUE @ tau, J_TRUE @ jnp.linalg.lstsq(J_TRUE, y)[0], atol=1e-4)  # least squares
    jac_before = s.jac
    s = record(s, p, tau, linear_arm(p, tau))
    np.testing.assert_allclose(s.jac, jac_before, atol=1e-5)  # prediction was right: the update is ~0
    # Stepping on: reaches the target of the linear arm and holds.
    p = linear_arm(p, tau)
    for _ in range(30):
        tau, s, d = decide(s, p, target)
        if bool(d.done):
            break
        s = record(s, p, tau, linear_arm(p, tau))
        p = linear_arm(p, tau)
    assert bool(d.done) and np.all(np.asarray(tau) == 0)
    assert set(c.summary(s)) == {"jacobian_cond"} and c.explore_max == CFG.initial_explore


def test_linear_local_model_recovers_a_linear_arm():
    rng = np.random.default_rng(4)
    a = jnp.asarray(rng.uniform(-1, 1, size=(3, 4)))  # primitives of 4 neighbours (n, k)
    psi = kmf_dq.from_tangent((J_TRUE @ a).T)  # their displacements
    b_star = jnp.asarray([2.0, -1.0, 0.5])
    desired = kmf_dq.from_tangent(J_TRUE @ b_star)
    fit = kmf_dq.linear_regression(desired, psi, a, 10.0)
    np.testing.assert_allclose(fit.tau, b_star, rtol=1e-3, atol=1e-3)
    assert float(fit.residual) < 1e-4 and float(dq.dist(fit.anticipated, desired)) < 1e-4
    clipped = kmf_dq.linear_regression(desired, psi, a, 1.0)  # torque bound: clipped
    assert float(jnp.max(jnp.abs(clipped.tau))) <= 1.0 and float(clipped.residual) > 1e-3


def test_kmf_linear_shares_kmfdq_exploration_and_memory():
    ctrl_dq = kmf_dq.kmfdq(CFG, 3, 10.0)
    ctrl_lin = kmf_dq.kmf_linear(CFG, 3, 10.0)
    dec_dq, dec_lin, rec_lin = jax.jit(ctrl_dq.decide), jax.jit(ctrl_lin.decide), jax.jit(ctrl_lin.record)
    rec_dq = jax.jit(ctrl_dq.record)
    p, target = start_pose(), kmf_dq.from_tangent(jnp.asarray([0.3, 0.1, -0.2, 0.1, 0.3, 0.0]))
    s1, s2 = ctrl_dq.init(jax.random.key(5), p), ctrl_lin.init(jax.random.key(5), p)
    for _ in range(CFG.initial_explore):  # identical exploration: same key, same draws, same sizing
        t1, s1, _ = dec_dq(s1, p, target)
        t2, s2, _ = dec_lin(s2, p, target)
        np.testing.assert_array_equal(t1, t2)
        s1 = rec_dq(s1, p, t1, linear_arm(p, t1))
        s2 = rec_lin(s2, p, t2, linear_arm(p, t2))
    tau, s2, d = dec_lin(s2, p, target)
    assert not bool(d.exploring) and np.all(np.isfinite(np.asarray(tau)))
    assert int(s2.memory.count) == CFG.initial_explore  # the exploration is in its memory, as in KMF-DQ
    assert set(ctrl_lin.summary(s2)) == {"residual", "reexplored"}
