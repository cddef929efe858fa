"""Joint friction compensation (``controller.friction: learned``): the dead band is learned from poses and
the torques sent on synthetic arms with a known dead band (no simulator)."""

import jax
import jax.numpy as jnp
import numpy as np

from kmfdq.algebra import dq, quat
from kmfdq.config import ControllerConfig, TaskConfig
from kmfdq.controllers import friction as fr
from kmfdq.controllers import kmf_dq

BAND = np.array([1.5, 0.6, 1.0])  # the true dead band, N·m
LIMIT = np.full(3, 10.0)


def test_compensate_inverts_effective_and_keeps_zero():
    u = jnp.array([0.0, -2.0, 3.0])
    band = jnp.asarray(BAND, jnp.float32)
    sent = fr.compensate(u, band, jnp.asarray(LIMIT, jnp.float32))
    np.testing.assert_allclose(sent, [0.0, -2.6, 4.0], rtol=1e-6)
    np.testing.assert_allclose(fr.effective(sent, band), u, rtol=1e-6)


def test_still_raises_the_floor_only_for_an_exploration_that_moved_nothing():
    floor = jnp.zeros(3)
    sent = jnp.array([0.5, -0.8, 0.1])
    np.testing.assert_allclose(fr.still(floor, sent, jnp.asarray(0.0), jnp.asarray(True)), [0.5, 0.8, 0.1])
    np.testing.assert_allclose(fr.still(floor, sent, jnp.asarray(0.2), jnp.asarray(True)), 0)
    np.testing.assert_allclose(fr.still(floor, sent, jnp.asarray(0.0), jnp.asarray(False)), 0)


def test_search_finds_a_known_dead_band_on_a_linear_arm():
    """y = J·effective(sent, b): from b̂ = 0, the search settles within 10 % of b."""
    rng = np.random.default_rng(0)
    jac = jnp.asarray(rng.normal(size=(6, 3)) * 0.05, jnp.float32)
    sent = jnp.asarray(rng.uniform(-4, 4, size=(12, 3)), jnp.float32)
    y = fr.effective(sent, jnp.asarray(BAND, jnp.float32)) @ jac.T
    search = jax.jit(fr.search)
    band = jnp.zeros(3)
    for _ in range(60):
        band = search(band, jnp.zeros(3), sent, y, jnp.asarray(LIMIT, jnp.float32), 0.25)
    assert np.all(np.isfinite(band))
    np.testing.assert_allclose(band, BAND, rtol=0.1)


# A planar 3-link arm whose joints turn by 0.05 rad per N·m of a wave beyond a dead band (BAND).
LINKS = np.array([0.4, 0.3, 0.2])


def pose_of(q):
    turn = np.cumsum(q)
    at = [float((LINKS * np.cos(turn)).sum()), float((LINKS * np.sin(turn)).sum()), 0.0]
    return dq.from_rt(quat.from_axis_angle(jnp.array([0.0, 0.0, 1.0]), float(turn[-1])), jnp.array(at))


def test_kmfdq_learns_the_dead_band_and_reaches_without_nan():
    ctrl = kmf_dq.kmfdq(ControllerConfig(friction="learned"), n_joints=3, tau_max=10.0, task=TaskConfig(sigma=0.01))
    decide, record = jax.jit(ctrl.decide), jax.jit(ctrl.record)
    q = np.array([0.3, 0.5, -0.4])
    target = pose_of(np.array([0.9, -0.1, 0.3]))
    p = pose_of(q)
    state = ctrl.init(jax.random.key(0), p)
    for _ in range(120):
        tau, state, decision = decide(state, p, target)
        assert np.all(np.isfinite(tau))
        if decision.done:
            break
        q = q + 0.05 * np.asarray(fr.effective(tau, jnp.asarray(BAND, tau.dtype)))
        seen = pose_of(q)
        state = record(state, p, tau, seen)
        p = seen
    assert bool(decision.done)
    assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves(state.friction))
    band = np.asarray(state.friction.band)  # near the target few waves tell one joint from another: coarse
    assert np.all(band > 0.5 * BAND) and np.all(band < 2 * BAND), band
