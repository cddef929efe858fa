"""Gradients of a differentiable study against central finite differences, per parameter kind.

``check(f, params)`` compares, for each key of ``params``, the directional derivative of every trial's
outcome that ``jax.grad`` gives with a central finite difference along the same random direction (each
entry scaled by its own magnitude, so that a kilogram and a radian are perturbed alike). Run it in float64
(``jax_enable_x64``): in float32 a finite difference through hundreds of MJX steps is mostly round-off.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["Agreement", "check", "direction"]


class Agreement(NamedTuple):
    """One parameter kind's comparison, per trial (B,)."""

    analytic: np.ndarray  # the directional derivative by jax.grad
    fd: np.ndarray  # by central finite differences
    rel: np.ndarray  # |analytic − fd| / |fd| (0 where both are 0; inf where only fd is)


def direction(params: dict, key: str, seed: int = 0) -> dict:
    """A random direction over ``params[key]`` alone, each entry scaled by its magnitude (1 where it is 0)."""
    x = np.asarray(params[key])
    rng = np.random.default_rng([seed, sum(map(ord, key))])
    return {key: jnp.asarray(rng.standard_normal(x.shape) * np.where(x != 0, np.abs(x), 1.0), x.dtype)}


def value_and_grad(f: Callable, compiler_options: dict | None = None) -> Callable:
    """``params -> ((B,) outcomes, gradient of their sum)``, jitted once for both (the trials are independent,
    so each trial's rows of the gradient are its own); ``compiler_options`` go to ``jax.jit``."""
    def total(p):
        y = f(p)  # once: the outcomes are the aux of their sum
        return jnp.sum(y), y

    return jax.jit(jax.value_and_grad(total, has_aux=True), compiler_options=compiler_options)


def check(f: Callable, params: dict, keys=None, eps: float = 1e-6, seed: int = 0,
          compiler_options: dict | None = None) -> dict[str, Agreement]:
    """{key: Agreement} for ``keys`` (all of ``params`` by default), finite differences of relative step ``eps``
    (``compiler_options``: XLA's, for the one program that computes both)."""
    vg = value_and_grad(f, compiler_options)
    (_, _), grad = vg(params)
    out = {}
    for key in keys or params:
        d = direction(params, key, seed)
        lead = tuple(range(1, d[key].ndim))
        analytic = np.asarray(jnp.sum(grad[key] * d[key], axis=lead))
        shifted = lambda s: {k: v + s * eps * d[k] if k in d else v for k, v in params.items()}
        fd = np.asarray((vg(shifted(1))[0][1] - vg(shifted(-1))[0][1]) / (2 * eps))
        gap = np.abs(analytic - fd)
        with np.errstate(divide="ignore", invalid="ignore"):
            rel = np.where(gap == 0, 0.0, gap / np.abs(fd))
        out[key] = Agreement(analytic, fd, rel)
    return out
