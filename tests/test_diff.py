"""kmfdq.diff: a study as a differentiable function, the same trials and steps as the study's, and
gradients that agree with finite differences (float32 here; the float64 agreement at horizons 1, 3
and 10 is docs/differentiable.md's, from experiments/gradients.py)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

import kmfdq
from kmfdq.controllers.contract import Controller, Decision
from kmfdq.diff import check, rollout
from kmfdq.errors import ConfigError

H = 2  # primitives
CFG = {"arm": {"preset": "planar2", "link_length_spread": 0.2, "link_mass_spread": 0.2},
       "trials": {"n": 2, "budget": H}}


def _waves() -> Controller:
    """A controller that sends a torque set by the pose it sees: the outcome depends on the arm through the
    simulation and, closed loop, through the poses."""
    def decide(state, pose, target):
        tau = 0.3 * jnp.stack([pose[0] - target[0] + 1.0, pose[6] - target[6] - 0.5]).astype(pose.dtype)
        return tau, state, Decision(jnp.zeros((), bool), jnp.zeros((), bool))

    return Controller(lambda key, pose: jnp.zeros(()), decide, lambda s, a, t, b: s, lambda s: {})


WAVES = _waves()
FAST_COMPILE = {"xla_backend_optimization_level": 0}  # a few small calls: XLA's compile time is what counts


@pytest.fixture(scope="module")
def diff():
    return rollout(CFG, H, WAVES)


def test_params_are_the_studys_trials_and_the_outcome_its_final_distance(diff):
    f, params = diff
    study = kmfdq.run(CFG, WAVES, progress=False)
    a = study.arrays
    np.testing.assert_array_equal(params["trials.q_start"], a["q_start"])
    np.testing.assert_array_equal(params["arm.link_scale"], a["link_scale"])
    assert params["arm.link_scale"].shape == (2, 2) and params["primitive.brake_damping"].shape == (2,)
    assert not np.allclose(params["arm.link_scale"], 1)  # the trials' drawn arms
    final, trace = f(params), f(params, trace=True)
    assert trace.shape == (2, H + 1)
    np.testing.assert_allclose(trace[:, -1], final)
    np.testing.assert_allclose(final, a["final_dist"], rtol=2e-5, atol=1e-6)
    np.testing.assert_allclose(trace[:, 0], a["dist_trace"][:, 0], rtol=2e-5, atol=1e-6)


def test_gradients_agree_with_finite_differences(diff):
    f, params = diff
    keys = ("arm.link_scale", "arm.link_masses", "arm.damping", "trials.q_start", "trials.q_target")
    got = check.check(f, params, keys, eps=1e-2, compiler_options=FAST_COMPILE)
    for key, a in got.items():
        assert np.all(np.isfinite(a.analytic)), key
        assert np.all(np.abs(a.analytic) > 1e-4), (key, a.analytic)  # every kind moves the outcome
        assert np.all(a.rel < 3e-2), (key, a.analytic, a.fd)


def test_params_missing_a_key_are_refused(diff):
    f, params = diff
    with pytest.raises(ConfigError, match="arm.damping"):
        f({k: v for k, v in params.items() if k != "arm.damping"})
    with pytest.raises(ConfigError, match="horizon"):
        rollout(CFG, 0, WAVES)


@pytest.mark.parametrize("preset", ["paper3", "ur5e", "panda", "iiwa14"])
def test_the_arms_fields_have_finite_gradients_in_every_length(preset):
    # a link along −x (the UR5e's forearm) or of length 0 (the Panda's coincident joints) once gave NaN
    import jax

    from kmfdq.sim import arm

    a = arm.Arm(preset=preset)
    total = lambda s: sum(jnp.sum(v) for v in arm.link_fields(a, s, jnp.asarray(a.link_masses), xp=jnp).values())
    assert np.all(np.isfinite(jax.grad(total)(jnp.ones(a.n))))
