"""A noisy camera: Gaussian noise on every pose a controller sees (``observation:`` in a study config).

The harness judges success and errors on the true pose; only the controller sees these.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from kmfdq.algebra import dq, quat
from kmfdq.sim.settings import ObservationConfig

Array = jnp.ndarray

__all__ = ["seen"]


def seen(obs: ObservationConfig, pose: Array, key: Array) -> Array:
    """The pose (8,) as the camera reports it: its position moved by N(0, σ_p²) per axis and its
    orientation turned by a rotation vector N(0, σ_o²) per axis (in the world frame)."""
    if not obs.noisy:
        return pose
    kp, ko = jax.random.split(key)
    dtype = pose.dtype
    dp = jax.random.normal(kp, (3,), dtype) * (obs.noise_position_mm / 1000)
    w = jax.random.normal(ko, (3,), dtype) * jnp.deg2rad(jnp.asarray(obs.noise_orientation_deg, dtype))
    turn = quat.exp(jnp.concatenate([jnp.zeros((1,), dtype), w / 2]))
    return dq.from_rt(quat.mul(turn, dq.rotation(pose)), dq.translation(pose) + dp)
