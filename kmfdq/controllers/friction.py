"""Joint friction compensation for KMF-DQ, learned from poses and the torques sent alone (``friction: learned``).

The paper leaves friction compensation open. A square wave (eq. 18) of magnitude τ on a joint with Coulomb
friction f moves nothing while |τ| ≤ f, and above it moves about as a frictionless wave of |τ| − b would,
b a per-joint dead band of one to a few f (the decelerating half is helped by friction, the accelerating one
held back): displacement stops being linear in τ, which DQLC/DQreg (eqs. 19–23) assume. So, as the holding
torque offsets gravity, the controller decides an *effective* torque u and sends ``compensate(u)``
= u + b̂∘sign(u); memory stores u (:func:`effective` of what was sent), which the displacement is again
about linear in. b̂ is learned per joint, with no joint angle, velocity or friction value seen:

* a floor (:func:`still`): a primitive that moved the end effector (DQdist) by less than ``STILL`` had
  every joint within its dead band, so b_j ≥ |τ_sent,j| for every j;
* a search (:func:`search`): after every primitive, one joint's b̂_j is moved up or down by a step, or
  none is, whichever leaves the nearest observations' tangent displacements best fitted by a linear map of
  their effective torques (:func:`misfit`). Short of b, small waves are predicted to move more than they do;
  past it, waves that moved are read as zero torque.

Plain functions of arrays; nothing here knows the simulator.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from kmfdq.algebra.regression import lstsq

Array = jnp.ndarray

STILL = 0.01
"""DQdist below which a primitive counts as having moved nothing (a tenth of the default explore_size)."""


def compensate(u: Array, band: Array, limit: Array) -> Array:
    """The torque to send (n,) for the effective torque u (n,): u + b̂∘sign(u), within ±limit; 0 stays 0."""
    return jnp.clip(u + band * jnp.sign(u), -limit, limit)


def effective(sent: Array, band: Array) -> Array:
    """The effective torque (..., n) of a sent one: sign(τ)·max(|τ| − b̂, 0), what :func:`compensate` inverts."""
    return jnp.sign(sent) * jnp.maximum(jnp.abs(sent) - band, 0)


def still(floor: Array, sent: Array, moved: Array, exploring: Array) -> Array:
    """The dead band's floor (n,) after an exploratory primitive ``sent`` (n,) that moved DQdist ``moved``:
    if it moved nothing, every joint's dead band is at least what that joint was sent."""
    return jnp.where(exploring & (moved < STILL), jnp.maximum(floor, jnp.abs(sent)), floor)


def misfit(sent: Array, y: Array, band: Array, ridge: float = 1e-6) -> Array:
    """How far the tangent displacements y (R, 6) are from linear in the effective torques of ``sent`` (R, n)
    under the dead band ``band`` (n,): |y − u·Jᵀ|²/|y|² for the least-squares J (6, n) on u = effective(sent)."""
    u = effective(sent, band)
    jt = lstsq(u, y, ridge)  # (n, 6)
    return jnp.sum(jnp.square(y - u @ jt)) / jnp.maximum(jnp.sum(jnp.square(y)), jnp.finfo(y.dtype).tiny)


def search(band: Array, floor: Array, sent: Array, y: Array, limit: Array, step: float | Array) -> Array:
    """One step of a coordinate search on :func:`misfit`: of the dead bands with one joint's b̂_j moved by
    ±step·(b̂_j + 2 % of its limit) or a quarter of that, and b̂ itself, the one the observations fit best; within
    [floor, limit/2] (half the limit still leaves room to move)."""
    n = band.shape[-1]
    move = step * (band + 0.02 * limit)
    eye = jnp.eye(n, dtype=band.dtype)
    cands = jnp.concatenate([band[None]] + [band + eye * (c * move) for c in (1, -1, 0.25, -0.25)])  # (4n + 1, n)
    cands = jnp.clip(cands, floor, limit / 2)
    costs = jax.vmap(lambda b: misfit(sent, y, b))(cands)
    costs = jnp.where(jnp.isfinite(costs), costs, jnp.inf)
    return cands[jnp.argmin(costs)]
