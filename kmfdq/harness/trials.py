"""What the harness draws for each trial: starts, targets (as joint angles), arms, controller keys.

Joint angles live here and in the simulator only; a controller receives the poses they give.
Trial ``i`` draws everything from ``fold_in(key(seed), i)``, so what it draws does not depend on
the batch it runs in.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from kmfdq.sim import events
from kmfdq.config import SweepConfig

Array = jnp.ndarray


class Trials(NamedTuple):
    """Per-trial draws (leading axis: trials)."""

    q_start: Array  # (B, n)
    q_target: Array  # (B, n)
    link_scale: Array  # (B, n) factor on each link's DH lengths
    link_masses: Array  # (B, n)
    key: Array  # (B,) controller keys
    event_at: Array  # (B, E) int32 the primitive each event happens at
    obs_key: Array  # (B,) keys of the camera's noise


def sample(cfg: SweepConfig, indices: Array, dtype=None) -> Trials:
    """Starts, targets, arm variations, controller keys, event primitives and camera keys of trials ``indices``.

    Starts and targets lie within the trials' bounds (by default the arm's joint ranges); a target
    offset from the start is clipped to the joint ranges when the arm enforces them. Op by op, not
    jitted: jitted, XLA rounds the spread arithmetic differently (measured: the draws of
    ``configs/compare_spread.yaml`` changed), and every earlier study's trials would move.
    """
    dtype = dtype or jnp.zeros(()).dtype
    t, a = cfg.trials, cfg.arm
    n = a.n
    b = t.bounds(a)
    seed_key = jax.random.key(cfg.seed)
    deg = lambda v: jnp.deg2rad(jnp.asarray(v, dtype))

    def one(i):
        trial_key = jax.random.fold_in(seed_key, i)
        ks = jax.random.split(trial_key, 5)
        # events and the camera draw from keys of their own, so that adding them changes no other draw
        ke, ko = jax.random.split(jax.random.fold_in(trial_key, 1))
        q0 = jax.random.uniform(ks[0], (n,), dtype, deg(b["start_low_deg"]), deg(b["start_high_deg"]))
        if t.target_offset_deg is None:
            q1 = jax.random.uniform(ks[1], (n,), dtype, deg(b["target_low_deg"]), deg(b["target_high_deg"]))
        else:
            off = jax.random.uniform(ks[1], (n,), dtype, -1, 1) * deg(t.target_offset_deg)
            q1 = q0 + off
            if a.joint_limits:
                lo, hi = zip(*a.joint_range_deg)
                q1 = jnp.clip(q1, deg(lo), deg(hi))
        spread = lambda k, s: 1 + s * jax.random.uniform(k, (n,), dtype, -1, 1)
        scale = spread(ks[2], a.link_length_spread)
        masses = jnp.asarray(a.link_masses, dtype) * spread(ks[3], a.link_mass_spread)
        return Trials(q0, q1, scale, masses, ks[4], events.draw_at(cfg.events, ke), ko)

    return jax.vmap(one)(indices)
