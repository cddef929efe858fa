"""kmfdq.algebra.spd: small SPD systems in plain ops, so that no study program calls LAPACK (why:
docs/performance.md, "CPU device count"). That the programs call none is checked where each controller's
programs are built anyway (``support.lapack_calls`` in test_compare, test_model_based, test_calibrating and
test_gravity), which lowers them from the trace already made.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from kmfdq.algebra import spd

from support import ambient_dtype, check_derivatives

RNG = np.random.default_rng(0)


def spd_matrix(n, cond=1e3, rng=RNG):
    """A random symmetric positive-definite (n, n) matrix with the given condition number."""
    q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    return (q * np.geomspace(1, 1 / cond, n)) @ q.T


@pytest.mark.parametrize("n", [1, 2, 6, 14])
def test_cho_solve_and_whitening_match_numpy(n):
    dtype = ambient_dtype()
    a = spd_matrix(n)
    b = RNG.normal(size=(n, 3))
    rtol = 1e3 * 50 * float(jnp.finfo(dtype).eps)  # cond · a few eps
    x = np.asarray(jax.jit(spd.cho_solve)(jnp.asarray(a, dtype), jnp.asarray(b, dtype)))
    want = np.linalg.solve(a, b)
    assert np.abs(x - want).max() <= rtol * np.abs(want).max()
    L = np.asarray(spd.cholesky(jnp.asarray(a, dtype)))
    np.testing.assert_allclose(L, np.linalg.cholesky(a), atol=rtol * np.abs(L).max())
    assert np.all(np.triu(L, 1) == 0)
    P = np.asarray(spd.inv_cholesky_t(jnp.asarray(a, dtype)))
    assert np.all(np.tril(P, -1) == 0)  # upper triangular
    np.testing.assert_allclose(P.T @ a @ P, np.eye(n), atol=rtol)


def test_vmap_and_gradients_finite():
    dtype = ambient_dtype()
    a = np.stack([spd_matrix(4) for _ in range(5)] + [np.eye(4) * 1e-30])  # the last: pivots near tiny
    b = RNG.normal(size=(6, 4))
    batched = jax.vmap(spd.cho_solve)(jnp.asarray(a, dtype), jnp.asarray(b, dtype))
    for i in range(5):
        np.testing.assert_allclose(batched[i], spd.cho_solve(jnp.asarray(a[i], dtype), jnp.asarray(b[i], dtype)),
                                   rtol=1e-5)
    check_derivatives("spd.cho_solve", spd.cho_solve, (a[:5], b[:5]))
    check_derivatives("spd.inv_cholesky_t", spd.inv_cholesky_t, (a[:5],))


@pytest.mark.parametrize("shape", [(6, 3), (6, 6), (6, 7)])
def test_extreme_eigenvalues_give_the_condition_number(shape):
    j = RNG.normal(size=shape)
    j[:, 0] *= 1e-2
    s = np.linalg.svd(j, compute_uv=False)
    g = j @ j.T if shape[0] < shape[1] else j.T @ j
    lo, hi = spd.extreme_eigenvalues(jnp.asarray(g, ambient_dtype()))
    np.testing.assert_allclose(np.sqrt(float(hi) / float(lo)), s[0] / s[-1], rtol=1e-3)
