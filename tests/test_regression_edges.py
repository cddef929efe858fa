"""dqreg (eqs. 16–17, 23) at the edges: degenerate inputs, gradients by implicit differentiation, and
more displacements than tangent dimensions (k > 6). A file of its own so that the two test workers
share the regression's compiles (``tests/test_regression.py`` has the recovery, SLSQP and bound tests).

Dtype-aware, as test_regression.py: run as is (float32) and with ``JAX_ENABLE_X64=1`` (float64).
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from kmfdq.algebra.regression import dqreg

from reference import slsqp as ref

DTYPE = jnp.zeros(()).dtype
X64 = DTYPE == jnp.float64
RECOVERY_TOL = 1e-9 if X64 else 1e-5
SINGLE = jax.jit(dqreg)


def _grads(q_d, Q, A, tau):
    """dqreg's result and the gradient of residual + Σ i·w_i w.r.t. (q_d, Q, tau): one backward pass
    covers both outputs (a non-finite gradient of either makes the sum non-finite)."""
    weights = jnp.arange(1, Q.shape[0] + 1, dtype=Q.dtype)

    def f(q_d, Q, tau):
        r = dqreg(q_d, Q, A, tau)
        return r.residual + jnp.sum(r.w * weights), r

    grads, out = jax.grad(f, argnums=(0, 1, 2), has_aux=True)(q_d, Q, tau)
    return out, grads


GRADS = jax.jit(jax.vmap(_grads))


def _degenerate_cases():
    q_d, Q, _, _ = ref.make_problems(5, 3)
    Q0, q0 = Q[0], q_d[2]
    ident = np.array([1.0, 0, 0, 0, 0, 0, 0, 0])
    w = np.array([1.0, -1.0, 0.5, 2.0])
    return {
        "repeated observations": (q0, np.stack([Q0[0], Q0[0], Q0[1], Q0[1]])),
        "all observations equal": (q0, np.stack([Q0[0]] * 4)),
        "one identity observation": (q0, np.concatenate([Q0[:1], ident[None], Q0[2:]])),
        "all identity observations": (q0, np.stack([ident] * 4)),
        "q_d identity": (ident, Q0),
        "all-zero weights (q_d = lc(Q, 0))": (ref.np_lc(Q0, np.zeros(4)), Q0),
        "q_d identity, identity observations": (ident, np.stack([ident] * 4)),
        "reachable, exact": (ref.np_lc(Q0, w), Q0),
        "regular": (q0, Q0),
        "near": (q_d[1], Q[1]),
        "unreachable": (q_d[2], Q[2]),
    }


@pytest.fixture(scope="module")
def degenerate():
    """Every degenerate case twice: unbounded (τ = ∞) and with a bound (τ = 0.3) — one compile.

    (τ = ∞ runs the bounded solver with no constraint; the implicit derivative is the same code as
    without A and τ, whose gradients the float64 finite-difference test checks through SINGLE.)
    """
    cases = _degenerate_cases()
    names = [(name, b) for b in (False, True) for name in cases]
    q_d = jnp.asarray(np.stack([cases[n][0] for n, _ in names]), DTYPE)
    Q = jnp.asarray(np.stack([cases[n][1] for n, _ in names]), DTYPE)
    A = jnp.asarray(np.random.default_rng(0).uniform(-1, 1, (len(names), 3, 4)), DTYPE)
    tau = jnp.asarray([[0.3 if b else np.inf] * 3 for _, b in names], DTYPE)
    out, grads = GRADS(q_d, Q, A, tau)
    return dict(names=names, q_d=q_d, Q=Q, A=A, tau=tau, out=out, grads=grads)


def test_degenerate_inputs_finite(degenerate):
    """Repeated / identity observations, zero weights, q_d = identity: finite w, residual and gradients."""
    d = degenerate
    out, names = d["out"], d["names"]
    for i, (name, b) in enumerate(names):
        vals = [out.w[i], out.residual[i], *(g[i] for g in d["grads"])]
        assert all(bool(jnp.all(jnp.isfinite(v))) for v in vals), (name, b)
        assert bool(out.converged[i]), (name, b)
    for b in (False, True):
        for name in ("q_d identity", "all-zero weights (q_d = lc(Q, 0))", "q_d identity, identity observations"):
            i = names.index((name, b))
            assert float(out.residual[i]) <= 1e-6 and float(jnp.max(jnp.abs(out.w[i]))) <= 1e-6, (name, b)
        np.testing.assert_array_equal(np.asarray(out.w[names.index(("all identity observations", b))]), 0)
    assert float(out.residual[names.index(("reachable, exact", False))]) <= RECOVERY_TOL


@pytest.mark.skipif(not X64, reason="finite differences need float64")
def test_gradients_match_finite_differences(degenerate):
    """Implicit differentiation of w and the residual (unbounded, and with an active bound) agrees
    with central differences in Q and tau; the differences use the plain and the bounded solver."""
    d = degenerate
    rng = np.random.default_rng(3)
    for name in ("regular", "near", "unreachable"):
        for b in (False, True):
            i = d["names"].index((name, b))
            q_d, Q = d["q_d"][i], d["Q"][i]
            bound = (d["A"][i], d["tau"][i]) if b else ()

            def f(Qx, *tau):
                r = SINGLE(q_d, Qx, *(bound[:1] + tau))
                return float(r.residual) + float(jnp.sum(r.w * jnp.arange(1.0, 5.0)))

            dQ = rng.normal(size=Q.shape)
            h = 1e-6
            taus = [(bound[1] + h,), (bound[1] - h,)] if b else [(), ()]
            fd = (f(Q + h * dQ, *taus[0]) - f(Q - h * dQ, *taus[1])) / (2 * h)
            ad = float(jnp.sum(d["grads"][1][i] * dQ))
            if b:
                ad += float(jnp.sum(d["grads"][2][i]))
            np.testing.assert_allclose(ad, fd, rtol=1e-5, atol=1e-7, err_msg=f"{name} bounded={b}")


def test_more_displacements_than_tangent_dimensions():
    """k > 6 (a 6- or 7-joint arm's k = n + 1): the tangent Gram matrix is singular by construction.

    The saved case is the UR5e study's first NaN (float32, k = 7; with a round-off-level ridge the
    initial guess was inf/NaN); with it, 16 random k = 7 problems, one batch: finite and feasible.
    """
    case = np.load(Path(__file__).parent / "data" / "dqreg_k7_ur5e.npz")
    q_d, Q, _, _ = ref.make_problems(7, 16, k=7)
    A = np.random.default_rng(7).uniform(-10, 10, (16, 6, 7))
    tau = np.full((16, 6), 5.0)
    batch = [np.concatenate([case[c][None], x]) for c, x in (("desired", q_d), ("psi", Q), ("A", A), ("limit", tau))]
    q_d, Q, A, tau = (jnp.asarray(x, DTYPE) for x in batch)
    out = jax.jit(jax.vmap(dqreg))(q_d, Q, A, tau)
    assert bool(jnp.all(jnp.isfinite(out.w))) and bool(jnp.all(jnp.isfinite(out.residual)))
    assert float(out.residual[0]) <= 1e-5  # the saved case is reachable
    assert bool(jnp.all(jnp.abs(jnp.einsum("bjk,bk->bj", A, out.w)) <= tau * (1 + 1e-4)))
