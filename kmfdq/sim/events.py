"""Events: changes to a trial's arm at a primitive (``events:`` in a study config), as arrays.

A trial draws each event's primitive once (``draw_at``); inside the batched program its arm at
primitive s is ``change_at(events, at, s)`` applied to its drawn arm (``arm.instance``), so an event
is a ``jnp.where`` on per-trial arrays: no recompile, no host round trip. The controller is not told.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from kmfdq.algebra import quat
from kmfdq.sim.mjx_arm import Change
from kmfdq.sim.settings import Event

Array = jnp.ndarray

__all__ = ["NEVER", "draw_at", "change_at", "last_at"]

NEVER = 2**30
"""A primitive no trial reaches: ``change_at(..., NEVER)`` is the arm after every event."""


def draw_at(events: tuple[Event, ...], key: Array) -> Array:
    """Each event's primitive (E,) int32 for one trial: ``at``, or uniform in [lo, hi] from ``key``."""
    ats = [jax.random.randint(jax.random.fold_in(key, j), (), lo, hi + 1, jnp.int32)
           for j, (lo, hi) in enumerate(e.at_range for e in events)]
    return jnp.stack(ats) if ats else jnp.zeros((0,), jnp.int32)


def change_at(events: tuple[Event, ...], n: int, at: Array, step: Array, dtype=None) -> Change:
    """The trial's change in effect at primitive ``step`` given its events' primitives ``at`` (E,): for
    each kind, the last event in list order that has happened and names it."""
    c = Change.none(n, dtype)._asdict()
    for j, e in enumerate(events):
        on = step >= at[j]
        new = {}
        if e.link_scale is not None:
            new["link_scale"] = jnp.asarray(e.link_scale, dtype)
        if e.mass_scale is not None:
            new["mass_scale"] = jnp.asarray(e.mass_scale, dtype)
        if e.joint_offset_deg is not None:
            new["joint_offset"] = jnp.deg2rad(jnp.asarray(e.joint_offset_deg, dtype))
        if e.tool is not None or e.tool_euler_deg is not None:
            new["tool"] = jnp.asarray(e.tool or (0.0, 0.0, 0.0), dtype)
            new["tool_quat"] = quat.from_euler_xyz(jnp.deg2rad(jnp.asarray(e.tool_euler_deg or (0.0, 0.0, 0.0), dtype)))
        for k, v in new.items():
            c[k] = jnp.where(on, v, c[k])
    return Change(**c)


def last_at(at: Array) -> Array:
    """The primitive of each trial's last event (...), from its events' primitives (..., E); NEVER without one."""
    if at.shape[-1] == 0:
        return jnp.full(at.shape[:-1], NEVER, jnp.int32)
    return jnp.max(at, axis=-1)
