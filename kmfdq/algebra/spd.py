"""Small symmetric positive-definite systems, solved in plain array ops (no LAPACK call).

The controllers solve a few tiny SPD systems every primitive (k × k normal equations, k ≤ ~20). On a
CPU, ``jnp.linalg.solve``/``eigh`` lower to batched LAPACK kernels that split their batch over XLA's
intra-op pool and wait for it; with as many XLA devices as pool threads, two devices can wait at once
for work no thread is left to run (docs/performance.md, "CPU device count"). These routines instead
unroll over the static size (Cholesky, substitutions) or iterate matrix products (inverse square root,
extreme eigenvalues): work that XLA fuses, that never waits on the pool, and that ``jit``, ``vmap`` and
``grad`` see as ordinary ops.

One problem per call (``jax.vmap`` for batches); n is static and small (the graph grows as n²).
Relative error ≲ cond·eps: the callers regularise their matrices first.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

__all__ = ["cholesky", "cho_solve", "inv_sqrt", "extreme_eigenvalues"]


def cholesky(a: Array) -> Array:
    """Lower-triangular L with L·Lᵀ = a, for a (n, n) symmetric positive definite (n static).

    A pivot that round-off makes ≤ 0 is floored at the dtype's ``tiny``, so L stays finite.
    """
    n = a.shape[-1]
    tiny = jnp.finfo(a.dtype).tiny
    cols = []
    for j in range(n):
        s = a[:, j]
        for c in cols:  # s − L[:, :j]·L[j, :j]
            s = s - c * c[j]
        d = jnp.sqrt(jnp.maximum(s[j], tiny))
        cols.append(jnp.where(jnp.arange(n) >= j, s / d, 0))
    return jnp.stack(cols, axis=-1)


def _forward(L: Array, b: Array) -> Array:
    """y with L·y = b (L lower triangular), b (n,) or (n, m)."""
    n = L.shape[-1]
    ys = []
    for i in range(n):
        acc = b[i]
        for j, y in enumerate(ys):
            acc = acc - L[i, j] * y
        ys.append(acc / L[i, i])
    return jnp.stack(ys)


def _backward(L: Array, y: Array) -> Array:
    """x with Lᵀ·x = y (L lower triangular), y (n,) or (n, m)."""
    n = L.shape[-1]
    xs = [None] * n
    for i in reversed(range(n)):
        acc = y[i]
        for j in range(i + 1, n):
            acc = acc - L[j, i] * xs[j]
        xs[i] = acc / L[i, i]
    return jnp.stack(xs)


def cho_solve(a: Array, b: Array) -> Array:
    """a⁻¹·b for a (n, n) symmetric positive definite and b (n,) or (n, m): ``jnp.linalg.solve``'s
    answer for such a, by Cholesky and two triangular substitutions."""
    L = cholesky(a)
    return _backward(L, _forward(L, b))


def _power_start(n: int, dtype) -> Array:
    """A power iteration's start: not orthogonal to a typical eigenvector (all ones would be, for some)."""
    return jnp.ones((n,), dtype) + jnp.arange(n, dtype=dtype) / n


def extreme_eigenvalues(a: Array, iters: int = 64) -> tuple[Array, Array]:
    """(smallest, largest) eigenvalue of a (n, n) symmetric positive semi-definite, by power iteration
    on a and on (a + δI)⁻¹ (δ at round-off of a's trace), each ended by a Rayleigh quotient.

    A diagnostic, not a decomposition: each converges as (λ₂/λ₁)^(2·iters) for the gap it iterates on."""
    n = a.shape[-1]
    eps, tiny = jnp.finfo(a.dtype).eps, jnp.finfo(a.dtype).tiny
    x0 = _power_start(n, a.dtype)
    shifted = a + (eps * jnp.trace(a) + tiny / eps) * jnp.eye(n, dtype=a.dtype)
    L = cholesky(shifted)

    def power(apply):
        def body(_, x):
            y = apply(x)
            return y / jnp.maximum(jnp.linalg.norm(y), tiny)
        return jax.lax.fori_loop(0, iters, body, x0 / jnp.linalg.norm(x0))

    hi_vec = power(lambda x: a @ x)
    lo_vec = power(lambda x: _backward(L, _forward(L, x)))
    return lo_vec @ (a @ lo_vec), hi_vec @ (a @ hi_vec)


def inv_sqrt(a: Array, floor: Array) -> Array:
    """(a + δI)^(-1/2) for a (n, n) symmetric positive semi-definite, δ = floor·λmax(a): the symmetric
    whitening, a function of a, so it maps a's range and null space each onto itself (a triangular
    whitening L⁻ᵀ mixes them). λmax by a few power steps; then the coupled Newton–Schulz iteration on
    (a + δI)/c, c = tr a + nδ (eigenvalues in (0, 1]), which squares each eigenvalue's error once near 1
    and grows the smallest by ~2.25 before: a fixed count of matrix products, enough for eigenvalues
    down to floor/n in the dtype's precision."""
    n = a.shape[-1]
    eye = jnp.eye(n, dtype=a.dtype)
    tiny = jnp.finfo(a.dtype).tiny / jnp.finfo(a.dtype).eps
    x = _power_start(n, a.dtype)
    for _ in range(8):  # within [λ₂, λ₁] at worst: a floor, not a decomposition
        x = a @ x
        x = x / jnp.maximum(jnp.linalg.norm(x), tiny)
    delta = floor * jnp.maximum(x @ (a @ x), tiny)
    c = jnp.trace(a) + n * delta
    y0 = (a + delta * eye) / c
    iters = int(np.ceil(np.log(n * n / floor) / np.log(2.25))) + 6  # growth to ~0.5, then quadratic steps

    def body(_, yz):
        y, z = yz
        t = 1.5 * eye - 0.5 * (z @ y)
        return y @ t, t @ z

    _, z = jax.lax.fori_loop(0, iters, body, (y0, eye))
    return 0.5 * (z + z.T) / jnp.sqrt(c)
