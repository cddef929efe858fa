"""The task's hold rule, shared by every controller: hold after ``task.confirm`` looks in a row within
``task.sigma`` of the target (``TaskConfig``)."""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from kmfdq.algebra import dq

Array = jnp.ndarray


class Hold(NamedTuple):
    """The hold rule's answer for one look (:func:`hold`)."""

    done: Array  # () bool: hold from now on
    within: Array  # () int32: looks in a row within σ, this one included
    look: Array  # () bool: within σ, not yet confirmed: send zero torque and look again


def hold(done: Array, within: Array, pose: Array, target: Array, sigma: float, confirm: int) -> Hold:
    """The controllers' hold rule: hold after ``confirm`` looks in a row within σ of the target (1: the
    paper's rule, hold at the first). A noisy camera sees poses within σ that are not: a second look
    from the same place, with fresh noise, rejects most of them."""
    near = dq.dist(pose, target) < sigma
    within = jnp.where(near, within + 1, 0)
    held = done | (within >= confirm)
    return Hold(held, within, near & ~held)


def looked(done: Array, within: Array) -> Array:
    """Whether the primitive last decided was a look (:func:`hold`'s ``look``), from the state it left:
    seen within σ, not held."""
    return (within > 0) & ~done
