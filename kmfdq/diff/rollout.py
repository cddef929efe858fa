"""A study as a differentiable function: ``f, params = rollout(cfg, horizon)``.

``params`` holds the trials' differentiable numbers as arrays keyed by dotted config keys (their arms,
the controller's traced settings, their starts and targets in joint angles); ``f(params)`` runs every
trial for ``horizon`` primitives on the study's own per-trial functions (``harness.rollout.trial_programs``:
the same decide → primitive → observe → record step, the same stopping rules) and returns each trial's
final DQdist to its target. ``jax.grad`` and ``jax.jacrev`` of it work; the rollout is one jitted program
(``f(params)`` and ``f(params, trace=True)`` alike), and its trials are one vmapped batch with every lane
stepping (no lane packing). A study's trial ``i`` is the same draw here (``fold_in(seed, i)``).
docs/differentiable.md says where the gradients agree with finite differences and where the controller's
discrete decisions make the outcome piecewise constant.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from kmfdq import config
from kmfdq.algebra import dq
from kmfdq.config import SweepConfig
from kmfdq.config.keys import ProgramKey
from kmfdq.config.overrides import is_int
from kmfdq.controllers import registry
from kmfdq.controllers.contract import Controller, Family
from kmfdq.controllers.registry import Registered
from kmfdq.errors import ConfigError, check
from kmfdq.harness import family as family_, rollout as rollout_, trials as trials_
from kmfdq.sim import events as events_, mjx_arm

__all__ = ["rollout", "ARM_KEYS", "TRIAL_KEYS"]

ARM_KEYS = ("arm.link_scale", "arm.link_masses", "arm.damping", "primitive.brake_damping")
"""The trials' physical numbers in ``params``: link factors, masses and joint damping (B, n) each, and the
brake's damping floor (B,). They are the simulated arm's: a model-based controller still plans on its nominal arm."""

TRIAL_KEYS = ("trials.q_start", "trials.q_target")
"""Starts and targets as joint angles (B, n): a target is the pose FK gives them on the trial's arm (as
in a study), so a change of the arm moves the target with it."""


def rollout(cfg: Any, horizon: int, controller: str | Registered | Controller | None = None,
            ) -> tuple[Callable[..., jax.Array], dict[str, jax.Array]]:
    """``(f, params)``: the study ``cfg`` (a path, dict or SweepConfig) over ``horizon`` primitives as a pure
    function ``f(params) -> (B,)`` final DQdist (B = ``trials.n``), and the study's own values of ``params``.

    ``params`` keys: :data:`ARM_KEYS`, :data:`TRIAL_KEYS`, and each traced float setting of the controller
    (``controller.explore_size``, ...; integer ones stay the config's). ``f(params, trace=True)`` returns
    the (B, horizon + 1) DQdist before each primitive and after the last. A trial stops as in a study
    (held, out of budget, a non-finite pose): its distance then stays what it was. Gravity's look phases
    and a noisy camera are included when the config has them; kinematic events happen at their drawn
    primitives. Exploratory torques are drawn from the trials' keys, so ``f`` is deterministic.
    """
    cfg = config.coerce(cfg, SweepConfig)
    horizon = int(horizon)
    check(horizon >= 1, "horizon", "an integer ≥ 1")
    spec = registry.resolve(controller)
    if isinstance(spec, Registered):
        fam = family_.family(spec, cfg)
        values = family_.knobs(fam, cfg)
    else:
        fam, values = Family.fixed(spec), {}
    one = rollout_.trial_programs(ProgramKey.of(cfg, spec if isinstance(spec, Registered) else None), fam)
    dtype = jnp.zeros(()).dtype
    n = cfg.trials.n
    draws = trials_.sample(cfg, np.arange(n), dtype)
    phys = rollout_.Physics.of(cfg.arm, cfg.primitive, n, dtype)
    base = rollout_.setup_of(draws, cfg.trials.budget, cfg.task.sigma, phys,
                             np.asarray([[values[k] for k in fam.knobs]], np.float64).reshape(1, -1))
    floats = tuple(k for k in fam.knobs if not is_int(k))
    params = {"arm.link_scale": base.var.link_scale, "arm.link_masses": base.var.link_masses,
              "arm.damping": base.phys.damping, "primitive.brake_damping": base.phys.brake_damping,
              "trials.q_start": jnp.asarray(draws.q_start), "trials.q_target": jnp.asarray(draws.q_target),
              **{k: base.knobs[:, fam.knobs.index(k)] for k in floats}}
    keys = draws.key
    step = jax.vmap(one.step, in_axes=(one.model_axes, 0, 0, 0))

    def setup(p: dict) -> rollout_.Setup:
        knobs = base.knobs
        for k in floats:
            knobs = knobs.at[:, fam.knobs.index(k)].set(jnp.asarray(p[k], dtype))
        return base._replace(var=mjx_arm.Variation(p["arm.link_scale"], p["arm.link_masses"]),
                             phys=rollout_.Physics(p["arm.damping"], p["primitive.brake_damping"]), knobs=knobs)

    @jax.jit
    def distances(p: dict) -> jax.Array:
        """(B, horizon + 1): one program for the outcome and its trace."""
        s = setup(p)
        never = jnp.asarray(events_.NEVER, jnp.int32)
        targets = jax.vmap(lambda si, q: mjx_arm.fk(one.model_at(si, never), q))(s, p["trials.q_target"])
        carry = jax.vmap(one.start)(s, jnp.asarray(p["trials.q_start"], dtype), keys)
        models = one.models(s)

        def body(c, _):
            c, row = step(models, s, targets, c)
            return c, row.dist

        carry, before = jax.lax.scan(body, carry, None, length=horizon)
        final = dq.dist(carry.pose, targets)
        return jnp.concatenate([before.T, final[:, None]], axis=1)

    def f(p: dict, trace: bool = False) -> jax.Array:
        missing = set(params) - set(p)
        if missing:
            raise ConfigError(f"params: missing {sorted(missing)}; expected the keys rollout() returned")
        d = distances(p)
        return d if trace else d[:, -1]

    return f, params
