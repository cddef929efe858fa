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
def test_cho_solve_and_cholesky_match_numpy(n):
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


def test_vmap_and_gradients_finite():
    dtype = ambient_dtype()
    a = np.stack([spd_matrix(4) for _ in range(5)] + [np.eye(4) * 1e-30])  # the last: pivots near tiny
    b = RNG.normal(size=(6, 4))
    batched = jax.vmap(spd.cho_solve)(jnp.asarray(a, dtype), jnp.asarray(b, dtype))
    for i in range(5):
        np.testing.assert_allclose(batched[i], spd.cho_solve(jnp.asarray(a[i], dtype), jnp.asarray(b[i], dtype)),
                                   rtol=1e-5)
    check_derivatives("spd.cho_solve", spd.cho_solve, (a[:5], b[:5]))
    check_derivatives("spd.inv_sqrt", lambda m: spd.inv_sqrt(m, 1e-5), (a[:5],))


@pytest.mark.parametrize("k", [4, 7, 14])
def test_inv_sqrt_is_the_symmetric_whitening_that_keeps_the_null_space(k):
    # DQreg's preconditioner: H = 2ΨΨᵀ of k displacements in the 6-D tangent space is singular for k > 6.
    dtype = ambient_dtype()
    psi = RNG.normal(size=(k, 6))
    psi[:, 0] *= 1e-3  # one weak direction
    h = 2 * psi @ psi.T
    floor = 1e-5 if dtype == jnp.float32 else 1e-9
    sig, v = np.linalg.eigh(h)
    p = np.asarray(spd.inv_sqrt(jnp.asarray(h, dtype), floor))
    assert np.all(p == p.T)
    tol = 1e-3 if dtype == jnp.float32 else 1e-8
    # On H's strong directions P is (H + δI)^(-1/2), δ = floor·λmax far below them: PHP = σ/(σ + δ) there
    keep = sig > 1e3 * floor * sig.max()
    strong = v[:, keep]
    np.testing.assert_allclose(strong.T @ p @ h @ p @ strong, np.diag(sig[keep] / (sig[keep] + floor * sig.max())),
                               atol=tol)
    # and P maps the null space onto itself (a triangular L⁻ᵀ would not), scaled by about 1/√δ
    null = v[:, sig < 1e-9 * sig.max()]
    if null.size:
        rest = v[:, sig >= 1e-9 * sig.max()]
        mixed = np.abs(rest.T @ p @ null).max() / np.abs(p).max()  # L⁻ᵀ: of order 1
        assert mixed <= (1e-2 if dtype == jnp.float32 else 1e-8), mixed
        scale = np.linalg.eigvalsh(null.T @ p @ null) * np.sqrt(floor * sig.max())
        assert np.all((scale > 0.8) & (scale < 1.25)), scale


@pytest.mark.parametrize("shape", [(6, 3), (6, 6), (6, 7)])
def test_extreme_eigenvalues_give_the_condition_number(shape):
    j = RNG.normal(size=shape)
    j[:, 0] *= 1e-2
    s = np.linalg.svd(j, compute_uv=False)
    g = j @ j.T if shape[0] < shape[1] else j.T @ j
    lo, hi = spd.extreme_eigenvalues(jnp.asarray(g, ambient_dtype()))
    np.testing.assert_allclose(np.sqrt(float(hi) / float(lo)), s[0] / s[-1], rtol=1e-3)
