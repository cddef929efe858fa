"""dqreg (eqs. 16–17, 23): recovery, optimality against scipy SLSQP, vmap, bounds (degenerate inputs,
gradients and k > 6: test_regression_edges.py).

Dtype-aware: run once as is (float32) and once with ``JAX_ENABLE_X64=1`` (float64). The problems are
generated in float64 numpy by ``tests/reference/slsqp.py``, which holds the independent
float64 reference objective (with analytic gradient) and the SLSQP driver; every residual below is
re-evaluated with that reference, so float32 and float64 answers are judged on the same scale.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from kmfdq.algebra.regression import DQRegResult, dqreg, initial_guess

from reference import slsqp as ref

DTYPE = jnp.zeros(()).dtype
X64 = DTYPE == jnp.float64
EPS = float(jnp.finfo(DTYPE).eps)
RECOVERY_TOL = 1e-9 if X64 else 1e-5
N = 1000  # one batch size for every vmapped call: one compile each
N_SLSQP = 510  # SLSQP comparison: 170 reachable, 170 near, 170 unreachable
N_SLSQP_BOUNDED = 120

# Jitted once, reused by every test.
SOLVE = jax.jit(jax.vmap(dqreg))
SINGLE = jax.jit(dqreg)


SLSQP_SHIPPED = Path(__file__).parent / "data" / "slsqp_reference.json"


def _problems_hash(*xs, salt: bytes = b"") -> str:
    h = hashlib.sha1(salt)
    for x in xs:
        if x is not None:
            h.update(np.ascontiguousarray(x, np.float64).tobytes())
    return h.hexdigest()


def _slsqp_best(request, q_d, Q, A=None, tau=None):
    """ref.slsqp_reference's best residual per problem: SLSQP would otherwise dominate the suite's run
    time. Shipped in tests/data/slsqp_reference.json for the suite's problems (keyed by their bytes; the
    file records the scipy that solved them), else computed and kept in pytest's cache (keyed by the
    problems and the scipy version). ``python tests/test_regression.py`` rewrites the shipped file."""
    import json

    import scipy

    shipped = json.loads(SLSQP_SHIPPED.read_text()) if SLSQP_SHIPPED.is_file() else {}
    key = f"kmfdq/regression/slsqp/{_problems_hash(q_d, Q, A, tau, salt=scipy.__version__.encode())}"
    cache = getattr(request.config, "cache", None) if request is not None else None
    hit = shipped.get(_problems_hash(q_d, Q, A, tau))
    if hit is None and cache is not None:
        hit = cache.get(key, None)
    if hit is not None:
        return np.array([np.nan if b is None else b for b in hit["best"]], np.float64), hit["median_ms"]
    best, runs = ref.slsqp_reference(q_d, Q, A, tau, formulations=("dist",))
    median_ms = float(np.median(runs[("dist", "guess")]["seconds"]) * 1e3)
    if cache is not None:
        cache.set(key, {"best": [float(b) if np.isfinite(b) else None for b in best], "median_ms": median_ms})
    return best, median_ms


def _slsqp_index(kind):
    """The problems of the free set that SLSQP is compared on: the first N_SLSQP / 3 of each kind."""
    return np.concatenate([np.flatnonzero(kind == kd)[: N_SLSQP // 3] for kd in ("reachable", "near", "unreachable")])


def _slsqp_problems():
    """The problems the SLSQP tests compare on (the free and the bounded sets), as (q_d, Q, A, tau)."""
    q_d, Q, kind, _ = ref.make_problems(2024, N)
    idx = _slsqp_index(kind)
    bq, bQ, _, _ = ref.make_problems(77, N)
    A, tau = _bounds(78, bq, bQ)
    b = np.arange(N_SLSQP_BOUNDED)
    return [(q_d[idx], Q[idx], None, None), (bq[b], bQ[b], A[b], tau[b])]


def _dist64(q_d, Q, w):
    """The float64 reference residual of each problem at w."""
    return np.array([ref.Objective(q_d[i], Q[i]).dist(np.asarray(w[i], np.float64)) for i in range(len(w))])


@pytest.fixture(scope="module")
def free():
    """N mixed problems (reachable / near / unreachable, random quaternion signs) and their batched solve."""
    q_d, Q, kind, w_star = ref.make_problems(2024, N)
    out = jax.block_until_ready(SOLVE(jnp.asarray(q_d, DTYPE), jnp.asarray(Q, DTYPE)))
    return dict(q_d=q_d, Q=Q, kind=kind, w_star=w_star, out=out,
                ours=_dist64(q_d, Q, np.asarray(out.w)))


def _bounds(seed, q_d, Q):
    """Random actuation matrices and torque limits that cut the unbounded solution in most problems."""
    rng = np.random.default_rng(seed)
    n = len(q_d)
    A = rng.uniform(-1, 1, size=(n, 3, Q.shape[1]))
    w0 = np.array([ref.tangent_guess(q_d[i], Q[i]) for i in range(n)])
    scale = np.abs(np.einsum("nij,nj->ni", A, w0)).max(-1, keepdims=True)
    tau = rng.uniform(0.1, 1.5, size=(n, 1)) * scale * np.ones((n, 3))
    tau[rng.uniform(size=n) < 0.1, 0] = np.inf  # some joints unbounded
    return A, tau


@pytest.fixture(scope="module")
def bounded():
    q_d, Q, kind, _ = ref.make_problems(77, N)
    A, tau = _bounds(78, q_d, Q)
    out = jax.block_until_ready(SOLVE(jnp.asarray(q_d, DTYPE), jnp.asarray(Q, DTYPE),
                                      jnp.asarray(A, DTYPE), jnp.asarray(tau, DTYPE)))
    return dict(q_d=q_d, Q=Q, kind=kind, A=A, tau=tau, out=out,
                ours=_dist64(q_d, Q, np.asarray(out.w)))


def test_result_type_and_unpacking(free):
    out = free["out"]
    assert isinstance(out, DQRegResult)
    w, residual = out[:2]
    assert w.shape == (N, 4) and residual.shape == (N,)
    assert w.dtype == DTYPE and residual.dtype == DTYPE
    assert out.iterations.dtype == jnp.int32 and out.converged.dtype == jnp.bool_


def test_recovery(free, record_metric):
    """q_d = lc(Ψ, w*) for small displacements (≤ 0.1 rad, ≤ 5 cm) and w* ~ U[−2, 2]^4: zero residual."""
    m = free["kind"] == "reachable"
    native = np.asarray(free["out"].residual)[m]
    worst = max(free["ours"][m].max(), native.max())
    record_metric(f"dqreg recovery residual ({DTYPE})", worst, RECOVERY_TOL)
    assert worst <= RECOVERY_TOL
    assert np.all(np.asarray(free["out"].converged))


def test_native_residual_matches_reference(free):
    """The residual dqreg returns is dist at its w (own dtype) — agrees with the float64 reference."""
    native = np.asarray(free["out"].residual, np.float64)
    np.testing.assert_allclose(native, free["ours"], rtol=1e-4 if not X64 else 1e-10,
                               atol=1e-6 if not X64 else 1e-14)


def test_against_slsqp(free, record_metric, request):
    """Residual ≤ SLSQP's + 1e-6 in ≥ 99% of 510 problems (SLSQP ftol 1e-10 on dist, float64 numpy
    objective with analytic gradient, started from the same guess and from w = 0, best of the two)."""
    idx = _slsqp_index(free["kind"])
    q_d, Q = free["q_d"][idx], free["Q"][idx]
    best, slsqp_ms = _slsqp_best(request, q_d, Q)
    diff = free["ours"][idx] - best
    frac = np.mean(diff <= 1e-6)
    record_metric(f"dqreg - SLSQP residual, max ({DTYPE})", diff.max(), note=f"{len(idx)} problems")
    record_metric(f"dqreg - SLSQP residual, p99 ({DTYPE})", np.quantile(diff, 0.99), 1e-6)
    record_metric(f"dqreg within SLSQP+1e-6 ({DTYPE})", frac, 0.99, worse="min")
    print(f"\n[{DTYPE}] dqreg − SLSQP residual over {len(idx)} problems: max {diff.max():.3g}, "
          f"p99 {np.quantile(diff, 0.99):.3g}, median {np.median(diff):.3g}, min {diff.min():.3g}; "
          f"within 1e-6: {frac:.2%}; SLSQP median {slsqp_ms:.2f} ms/solve")
    for kd in ("reachable", "near", "unreachable"):
        k = free["kind"][idx] == kd
        print(f"  {kd:12s} ours median {np.median(free['ours'][idx][k]):.3g}  diff max {diff[k].max():.3g}")
    assert frac >= 0.99
    if X64:  # float64: as good as SLSQP to well below its own tolerance
        assert diff.max() <= 1e-9


def test_iterations(free, bounded, record_metric):
    for name, d in (("free", free), ("bounded", bounded)):
        its = np.asarray(d["out"].iterations)
        record_metric(f"dqreg iterations max, {name} ({DTYPE})", its.max(), 50)
        record_metric(f"dqreg iterations mean, {name} ({DTYPE})", its.mean(), 10)
        assert np.all(np.asarray(d["out"].converged))
        assert its.max() <= 50 and its.mean() <= 10


def _hessian_norm(Q, dw):
    """|dw| in the record_metric of the tangent model's Hessian 2ΨᵀΨ, where dqreg's stopping test lives.

    dqreg stops when its preconditioned gradient is at the round-off level (≈ 8·eps·s), so two
    answers to one problem may differ by that much in this norm — a lot more in raw w along a weak
    direction of an ill-conditioned Ψ (in float32).
    """
    psi = np.concatenate([ref.qlog_vec(ref.canonical_rotation(Q)), 0.5 * ref.translation(Q)], -1)
    return float(np.sqrt(2 * np.sum((psi.T @ dw) ** 2)))


def test_vmap_matches_single_calls(free, bounded):
    """Entries of the batch of 1000 equal individually jitted solves (the batch must not couple
    problems): same residual, and w the same to within the round-off dqreg stops at."""
    res_tol = dict(rtol=1e-9, atol=1e-13) if X64 else dict(rtol=1e-5, atol=1e-7)
    for i in range(0, N, N // 24):
        for d, args in ((free, ()), (bounded, ("A", "tau"))):
            extra = [jnp.asarray(d[a][i], DTYPE) for a in args]
            one = SINGLE(jnp.asarray(d["q_d"][i], DTYPE), jnp.asarray(d["Q"][i], DTYPE), *extra)
            np.testing.assert_allclose(float(one.residual), float(d["out"].residual[i]), **res_tol)
            dw = np.asarray(one.w, np.float64) - np.asarray(d["out"].w[i], np.float64)
            s = 1 + np.linalg.norm(ref.translation(d["q_d"][i]))
            assert _hessian_norm(d["Q"][i], dw) <= 4 * 8 * EPS * s, (i, dw)
            assert abs(int(one.iterations) - int(d["out"].iterations[i])) <= (0 if X64 else 2)


def test_sign_invariance(free):
    """−q is the same pose: flipping every observation's and the target's sign changes nothing."""
    n = 24
    q_d, Q = free["q_d"][:n], free["Q"][:n]
    flips = SOLVE(jnp.asarray(np.tile(-q_d, (N // n + 1, 1))[:N], DTYPE),
                  jnp.asarray(np.tile(-Q, (N // n + 1, 1, 1))[:N], DTYPE))
    tol = 1e-12 if X64 else 1e-6
    assert np.max(np.abs(np.asarray(flips.residual[:n]) - np.asarray(free["out"].residual[:n]))) <= tol


def test_torque_bound_respected(bounded, record_metric):
    """|A·w|_j ≤ τ_j up to the round-off of A·w, for every problem (also the unconverged, none here)."""
    w = np.asarray(bounded["out"].w, np.float64)
    A, tau = bounded["A"], bounded["tau"]
    b = np.einsum("nij,nj->ni", A, w)
    roundoff = 50 * EPS * (np.where(np.isfinite(tau), tau, 0) + np.einsum("nij,nj->ni", np.abs(A), np.abs(w)))
    excess = np.where(np.isfinite(tau), (np.abs(b) - tau) / roundoff, -np.inf)
    rel = np.where(np.isfinite(tau), (np.abs(b) - tau) / np.where(np.isfinite(tau), tau, 1), -np.inf)
    record_metric(f"dqreg bound excess / round-off ({DTYPE})", excess.max(), 1.0)
    record_metric(f"dqreg bound relative excess ({DTYPE})", rel.max())
    assert excess.max() <= 1.0
    active = np.mean(np.any(rel > -1e-6, axis=-1))
    assert active > 0.5  # the test set really exercises the bound


def test_bounded_against_slsqp(bounded, record_metric, request):
    """With the bound: residual ≤ SLSQP's (same constraints, from w = 0 and the clipped guess) + 1e-6."""
    idx = np.arange(N_SLSQP_BOUNDED)
    q_d, Q, A, tau = (bounded[k][idx] for k in ("q_d", "Q", "A", "tau"))
    best, _ = _slsqp_best(request, q_d, Q, A, tau)
    best = np.where(np.isnan(best), np.inf, best)
    assert np.all(np.isfinite(best))  # SLSQP found a feasible answer (1e-8) for every problem
    diff = bounded["ours"][idx] - best
    frac = np.mean(diff <= 1e-6)
    record_metric(f"dqreg - SLSQP residual with bound, max ({DTYPE})", diff.max(), note=f"{len(idx)} problems")
    record_metric(f"dqreg within SLSQP+1e-6 with bound ({DTYPE})", frac, 0.99, worse="min")
    assert frac >= 0.99


def test_bound_inactive_equals_free(free):
    """A bound the free solution already satisfies changes nothing (to the round-off dqreg stops at)."""
    w = np.asarray(free["out"].w, np.float64)
    A = np.random.default_rng(9).uniform(-1, 1, (N, 3, 4))
    tau = 2 * np.abs(np.einsum("nij,nj->ni", A, w)) + 1e-3
    out = SOLVE(jnp.asarray(free["q_d"], DTYPE), jnp.asarray(free["Q"], DTYPE), jnp.asarray(A, DTYPE),
                jnp.asarray(tau, DTYPE))
    for i in range(N):
        s = 1 + np.linalg.norm(ref.translation(free["q_d"][i]))
        dw = np.asarray(out.w[i], np.float64) - w[i]
        assert _hessian_norm(free["Q"][i], dw) <= 4 * 8 * EPS * s, i


def test_initial_guess_is_the_tangent_least_squares():
    """The guess solves the tangent-space least squares; for tiny displacements it is nearly exact."""
    q_d, Q, _, w_star = ref.make_problems(3, 4, max_rot=1e-3, max_trans=1e-3)
    for i in (0, 3):  # reachable
        w0 = np.asarray(jax.jit(initial_guess)(jnp.asarray(q_d[i], DTYPE), jnp.asarray(Q[i], DTYPE)))
        np.testing.assert_allclose(w0, ref.tangent_guess(q_d[i], Q[i]), rtol=1e-3 if not X64 else 1e-9,
                                   atol=1e-4 if not X64 else 1e-10)
        assert np.max(np.abs(w0 - w_star[i])) <= 1e-2


if __name__ == "__main__":  # rewrite tests/data/slsqp_reference.json (SLSQP on every problem: minutes)
    import json

    import scipy

    out = {}
    for q_d, Q, A, tau in _slsqp_problems():
        best, runs = ref.slsqp_reference(q_d, Q, A, tau, formulations=("dist",))
        out[_problems_hash(q_d, Q, A, tau)] = {
            "scipy": scipy.__version__, "median_ms": float(np.median(runs[("dist", "guess")]["seconds"]) * 1e3),
            "best": [float(b) if np.isfinite(b) else None for b in best]}
    SLSQP_SHIPPED.write_text(json.dumps(out, indent=1) + "\n")
