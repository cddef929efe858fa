"""Benchmark ``kmfdq.algebra.regression.dqreg`` against scipy SLSQP (eqs. 16–17, 23).

1,000 random regression problems like the controller's (k = 4 observed displacements with rotations
≤ 0.1 rad and translations ≤ 5 cm; targets reachable, nearly reachable or not in the span at all) are
solved in one batched, jitted ``vmap(dqreg)`` call (timed after compilation, best of a few) and one
by one with scipy SLSQP (ftol 1e-10) on a float64 numpy objective with its analytic gradient.

SLSQP gets its best formulation: it minimises dist (whose ftol is then an absolute tolerance on the
distance itself) and, as a second run, dist² scaled by its value at the start (a relative tolerance,
and smooth at a zero residual); each from the tangent-space initial guess and from w = 0. The
reference residual of a problem is the best of these runs, all re-evaluated with the same float64
objective as dqreg's answers. Timing is per solve of the first formulation from the guess.

    /work/venv/bin/python experiments/bench_regression.py [--n 1000] [--out bench.json]

Both dtypes run in one process (float32, then float64 under ``jax.enable_x64``), free and with the
torque bound |A·w| ≤ τ (random A, τ active in most problems; SLSQP gets the same constraints).

The module also holds the numpy reference (objective, gradient, SLSQP driver, problem generator)
that ``tests/test_regression.py`` uses.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from kmfdq.cli import common as cli

# ---------------------------------------------------------------------------------------------
# A float64 numpy reference, written independently of kmfdq (same conventions: quaternions
# [w, x, y, z], DQ [real, dual], pose r + ε/2·t·r, lc = ∏ r_i^{w_i} (w ≥ 0 hemisphere) with
# Σ w_i t_i, dist² = (1 − |b_w|)² + |b_v|² + |Δt|²/4 for b = r_d* r', Δt = t' − t_d (eqs. 9–15).
# ---------------------------------------------------------------------------------------------


def qmul(p, q):
    pw, px, py, pz = np.moveaxis(p, -1, 0)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    return np.stack([
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    ], axis=-1)


def qconj(q):
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def qexp_vec(u):
    """exp of the pure quaternion (0, u)."""
    th = np.linalg.norm(u, axis=-1, keepdims=True)
    sinc = np.where(th > 1e-8, np.sin(th) / np.where(th > 1e-8, th, 1.0), 1.0 - th**2 / 6)
    return np.concatenate([np.cos(th), u * sinc], axis=-1)


def qlog_vec(q):
    """Vector part of ln q for a unit quaternion with w ≥ 0."""
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    phi = np.arctan2(s, q[..., :1])
    return v * np.where(s > 1e-12, phi / np.where(s > 1e-12, s, 1.0), 1.0)


def from_rt(r, t):
    tq = np.concatenate([np.zeros_like(t[..., :1]), t], axis=-1)
    return np.concatenate([r, 0.5 * qmul(tq, r)], axis=-1)


def translation(x):
    return 2 * qmul(x[..., 4:], qconj(x[..., :4]))[..., 1:]


def canonical_rotation(x):
    r = x[..., :4]
    return np.where(r[..., :1] < 0, -r, r)


def random_rotation(rng, n, max_angle):
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = rng.uniform(0, max_angle, size=(n, 1))
    return np.concatenate([np.cos(angle / 2), np.sin(angle / 2) * axis], axis=-1)


def random_translation(rng, n, max_norm):
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return d * max_norm * rng.uniform(0, 1, size=(n, 1)) ** (1 / 3)


def np_lc(Q, w):
    """DQLC(Q, w) for one problem: Q (k, 8), w (k,)."""
    logs = qlog_vec(canonical_rotation(Q))
    r = np.array([1.0, 0, 0, 0])
    for i in range(Q.shape[0]):
        r = qmul(r, qexp_vec(w[i] * logs[i]))
    return from_rt(r, w @ translation(Q))


class Objective:
    """dist²(q_d, lc(Q, w)) and its analytic gradient in float64 for one problem."""

    def __init__(self, q_d, Q):
        self.Q = np.asarray(Q, np.float64)
        q_d = np.asarray(q_d, np.float64)
        self.logs = qlog_vec(canonical_rotation(self.Q))  # (k, 3)
        self.trans = translation(self.Q)  # (k, 3)
        self.rd_conj = qconj(q_d[:4])
        self.t_d = translation(q_d)
        self.k = self.Q.shape[0]

    def value_and_grad(self, w):
        w = np.asarray(w, np.float64)
        k = self.k
        E = qexp_vec(w[:, None] * self.logs)  # (k, 4)
        pure = np.concatenate([np.zeros((k, 1)), self.logs], axis=-1)
        prefix = [np.array([1.0, 0, 0, 0])]
        for i in range(k):
            prefix.append(qmul(prefix[-1], E[i]))
        suffix = [np.array([1.0, 0, 0, 0])]
        for i in reversed(range(k)):
            suffix.append(qmul(E[i], suffix[-1]))
        suffix = suffix[::-1]  # suffix[i] = E_i ... E_{k-1}
        r = prefix[k]
        b = qmul(self.rd_conj, r)
        bw, bv = b[0], b[1:]
        v2 = bv @ bv
        den = 1 + abs(bw)
        s = v2 / den
        dt = w @ self.trans - self.t_d
        F = s * s + v2 + 0.25 * (dt @ dt)
        dF_dbv = 2 * s * (2 * bv / den) + 2 * bv
        dF_dbw = -2 * s * v2 / den**2 * np.sign(bw)
        dF_db = np.concatenate([[dF_dbw], dF_dbv])
        grad = np.empty(k)
        for i in range(k):
            dr = qmul(qmul(prefix[i], qmul(E[i], pure[i])), suffix[i + 1])
            grad[i] = dF_db @ qmul(self.rd_conj, dr) + 0.5 * (dt @ self.trans[i])
        return F, grad

    def dist(self, w):
        return float(np.sqrt(max(self.value_and_grad(w)[0], 0.0)))


def tangent_guess(q_d, Q, ridge=1e-7):
    """The same initial guess as dqreg (ridge least squares in (ω/2, t/2)), in numpy."""
    def tan(x):
        return np.concatenate([qlog_vec(canonical_rotation(x)), 0.5 * translation(x)], axis=-1)
    psi = tan(np.asarray(Q, np.float64)).T
    y = tan(np.asarray(q_d, np.float64))
    g = psi.T @ psi
    return np.linalg.solve(g + ridge * np.trace(g) / g.shape[0] * np.eye(g.shape[0]) + 1e-300 * np.eye(g.shape[0]), psi.T @ y)


def slsqp(q_d, Q, w0, A=None, tau=None, *, formulation="dist", ftol=1e-10, maxiter=500):
    """One SLSQP solve; returns (w, dist, nit, seconds)."""
    from scipy.optimize import minimize

    obj = Objective(q_d, Q)
    if formulation == "dist":
        def fun(w):
            F, g = obj.value_and_grad(w)
            d = np.sqrt(max(F, 0.0))
            return d, (g / (2 * d) if d > 0 else np.zeros_like(g))
    elif formulation == "dist_sq":
        F0 = obj.value_and_grad(w0)[0]
        scale = 1.0 / F0 if F0 > 0 else 1.0

        def fun(w):
            F, g = obj.value_and_grad(w)
            return F * scale, g * scale
    else:
        raise ValueError(formulation)
    cons = ()
    if tau is not None:
        A = np.asarray(A, np.float64)
        tau = np.broadcast_to(np.asarray(tau, np.float64), (A.shape[0],))
        A, tau = A[np.isfinite(tau)], tau[np.isfinite(tau)]
        cons = ({"type": "ineq", "fun": lambda w: np.concatenate([tau - A @ w, tau + A @ w]),
                 "jac": lambda w: np.concatenate([-A, A])},)
    t0 = time.perf_counter()
    res = minimize(fun, np.asarray(w0, np.float64), jac=True, method="SLSQP", constraints=cons,
                   options={"ftol": ftol, "maxiter": maxiter})
    dt = time.perf_counter() - t0
    return res.x, obj.dist(res.x), int(res.nit), dt


def make_problems(seed, n, k=4, kinds=("reachable", "near", "unreachable"), max_rot=0.1,
                  max_trans=0.05):
    """n problems (q_d (n, 8), Q (n, k, 8), kind (n,) str) in float64, the kinds in equal shares.

    reachable: q_d = lc(Ψ, w*) with w* ~ U[−2, 2]^k; near: the same moved by a random displacement
    of ≤ 1 mrad / 1 mm; unreachable: an unrelated random displacement (≤ 0.2 rad, ≤ 10 cm), almost
    never in the 4-dimensional span of the 6-dimensional tangent space.
    """
    rng = np.random.default_rng(seed)
    Q = from_rt(random_rotation(rng, n * k, max_rot), random_translation(rng, n * k, max_trans))
    Q = Q.reshape(n, k, 8)
    # Random signs: dqreg must not depend on the quaternion double cover.
    Q = Q * rng.choice([-1.0, 1.0], size=(n, k, 1))
    kind = np.array([kinds[i % len(kinds)] for i in range(n)])
    w_star = rng.uniform(-2, 2, size=(n, k))
    q_d = np.empty((n, 8))
    noise = from_rt(random_rotation(rng, n, 1e-3), random_translation(rng, n, 1e-3))
    other = from_rt(random_rotation(rng, n, 2 * max_rot), random_translation(rng, n, 2 * max_trans))
    for i in range(n):
        if kind[i] == "unreachable":
            q_d[i] = other[i]
        else:
            q_d[i] = np_lc(Q[i], w_star[i])
            if kind[i] == "near":
                x = q_d[i]
                r = qmul(noise[i, :4], x[:4])
                q_d[i] = from_rt(r, translation(x) + translation(noise[i]))
    return q_d, Q, kind, w_star


def feasible_guess(q_d, Q, A, tau):
    """The tangent guess scaled back into |A·w| ≤ τ (as dqreg starts)."""
    w0 = tangent_guess(q_d, Q)
    b = np.abs(A @ w0)
    return w0 * min(1.0, np.min(np.where(b > tau, tau / np.where(b > tau, b, 1), 1)))


def slsqp_reference(q_d, Q, A=None, tau=None, formulations=("dist", "dist_sq"), starts=("guess", "zero")):
    """Best SLSQP residual per problem over formulations × starts; also the runs themselves.

    With a bound, a run whose answer violates it by more than 1e-8 (relative) does not count.
    """
    n, k = Q.shape[:2]
    runs = {}
    for form in formulations:
        for start in starts:
            ws, ds, its, ts = [], [], [], []
            for i in range(n):
                if start == "zero":
                    w0 = np.zeros(k)
                elif tau is None:
                    w0 = tangent_guess(q_d[i], Q[i])
                else:
                    w0 = feasible_guess(q_d[i], Q[i], A[i], tau[i])
                w, d, it, t = slsqp(q_d[i], Q[i], w0, None if A is None else A[i],
                                    None if tau is None else tau[i], formulation=form)
                if tau is not None and np.any(np.abs(A[i] @ w) > tau[i] * (1 + 1e-8)):
                    d = np.inf
                ws.append(w), ds.append(d), its.append(it), ts.append(t)
            runs[(form, start)] = dict(w=np.array(ws), dist=np.array(ds), nit=np.array(its),
                                       seconds=np.array(ts))
    best = np.min(np.stack([r["dist"] for r in runs.values()]), axis=0)
    return best, runs


# ---------------------------------------------------------------------------------------------


def _stats(x):
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    return dict(mean=float(x.mean()), median=float(np.median(x)), p99=float(np.quantile(x, 0.99)),
                max=float(x.max()), min=float(x.min()))


def random_bounds(seed, q_d, Q):
    """Actuation matrices A ~ U[−1, 1] and limits τ = U[0.1, 1.5]·max|A·w_guess| (active in most)."""
    rng = np.random.default_rng(seed)
    n = len(q_d)
    A = rng.uniform(-1, 1, size=(n, 3, Q.shape[1]))
    w0 = np.array([tangent_guess(q_d[i], Q[i]) for i in range(n)])
    scale = np.abs(np.einsum("nij,nj->ni", A, w0)).max(-1, keepdims=True)
    return A, rng.uniform(0.1, 1.5, size=(n, 1)) * scale * np.ones((n, 3))


def _time(fn, args, repeats):
    import jax
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return out, first, min(times), times


def _screw_guess_residual(q_d, Q):
    """Initial residual of the same ridge least squares in dq.log's screw coordinates (ω/2, u/2)."""
    import jax.numpy as jnp
    from kmfdq.algebra import dq

    def tan(x):
        lg = dq.log(dq.canonical(jnp.asarray(x)))
        return np.concatenate([np.asarray(lg[..., 1:4]), np.asarray(lg[..., 5:8])], axis=-1)

    out = []
    for i in range(len(q_d)):
        psi = tan(Q[i]).T
        y = tan(q_d[i])
        g = psi.T @ psi
        w = np.linalg.solve(g + 1e-7 * np.trace(g) / g.shape[0] * np.eye(g.shape[0]), psi.T @ y)
        out.append(Objective(q_d[i], Q[i]).dist(w))
    return np.array(out)


def run_dtype(x64, q_d, Q, kind, A, tau, ref_free, ref_bounded, n_bounded_ref, repeats):
    """Time and check dqreg in one dtype (float64 when x64), free and bounded."""
    import functools

    import jax
    import jax.numpy as jnp

    from kmfdq.algebra.regression import dqreg

    with jax.enable_x64(x64):
        dtype = jnp.zeros(()).dtype
        n = len(q_d)
        solve = jax.jit(jax.vmap(dqreg))
        args = (jnp.asarray(q_d, dtype), jnp.asarray(Q, dtype))
        bargs = args + (jnp.asarray(A, dtype), jnp.asarray(tau, dtype))
        res, first, best, times = _time(solve, args, repeats)
        bres, bfirst, bbest, btimes = _time(solve, bargs, repeats)
        its, bits = np.asarray(res.iterations), np.asarray(bres.iterations)
        # The vmapped while_loop runs until the slowest problem stops: time the batch again with
        # the iteration cap at the median and at the 90th percentile.
        capped = {}
        for q in (50, 90):
            cap = max(1, int(np.ceil(np.quantile(its, q / 100))))
            fn = jax.jit(jax.vmap(functools.partial(dqreg, max_iter=cap)))
            _, _, cbest, _ = _time(fn, args, repeats)
            capped[f"p{q}"] = dict(cap=cap, batch_seconds=cbest)
        w, bw = np.asarray(res.w, np.float64), np.asarray(bres.w, np.float64)
        ours = np.array([Objective(q_d[i], Q[i]).dist(w[i]) for i in range(n)])
        bours = np.array([Objective(q_d[i], Q[i]).dist(bw[i]) for i in range(n)])
        b = np.einsum("nij,nj->ni", A, bw)
        rel_excess = (np.abs(b) - tau) / tau
    diff = ours - ref_free
    bdiff = bours[:n_bounded_ref] - ref_bounded
    rep = dict(
        dtype=str(dtype),
        free=dict(batch_seconds=best, batch_seconds_all=times, first_call_seconds=first,
                  per_problem_us=best / n * 1e6,
                  iterations=dict(mean=float(its.mean()), median=float(np.median(its)),
                                  max=int(its.max()), hist=np.bincount(its).tolist()),
                  converged=float(np.mean(np.asarray(res.converged))),
                  capped=capped,
                  residual_minus_slsqp=_stats(diff), frac_within_1e6=float(np.mean(diff <= 1e-6)),
                  frac_better_or_equal=float(np.mean(diff <= 0)),
                  by_kind={kd: dict(residual=_stats(ours[kind == kd]),
                                    minus_slsqp=_stats(diff[kind == kd]),
                                    iterations_mean=float(its[kind == kd].mean()),
                                    iterations_max=int(its[kind == kd].max()))
                           for kd in np.unique(kind)}),
        bounded=dict(batch_seconds=bbest, batch_seconds_all=btimes, first_call_seconds=bfirst,
                     iterations=dict(mean=float(bits.mean()), median=float(np.median(bits)),
                                     max=int(bits.max()), hist=np.bincount(bits).tolist()),
                     converged=float(np.mean(np.asarray(bres.converged))),
                     active_fraction=float(np.mean(np.any(rel_excess > -1e-6, axis=-1))),
                     max_relative_excess=float(rel_excess.max()),
                     residual_minus_slsqp=_stats(bdiff), n_compared=int(n_bounded_ref),
                     frac_within_1e6=float(np.mean(bdiff <= 1e-6))),
        w=w,
    )
    return rep


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--n-bounded-ref", type=int, default=200, help="bounded problems also solved by SLSQP")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--out", type=str, default=None)
    args = ap.parse_args(argv)
    args.out = cli.out_file(args.out)  # a bad --out stops before any work

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    import jax

    from kmfdq._runtime import compile_cache

    compile_cache.enable()
    q_d, Q, kind, _ = make_problems(args.seed, args.n)
    A, tau = random_bounds(args.seed + 1, q_d, Q)
    load = os.getloadavg()

    # SLSQP, one problem at a time (float64 numpy objective, analytic gradient, ftol 1e-10).
    best, runs = slsqp_reference(q_d, Q)
    nb = min(args.n_bounded_ref, args.n)
    bbest, bruns = slsqp_reference(q_d[:nb], Q[:nb], A[:nb], tau[:nb], formulations=("dist",))
    main_run = runs[("dist", "guess")]
    per_solve = float(np.median(main_run["seconds"]))
    mean_solve = float(np.mean(main_run["seconds"]))

    reps = {}
    for x64 in (False, True):
        reps["float64" if x64 else "float32"] = run_dtype(x64, q_d, Q, kind, A, tau, best, bbest, nb,
                                                          args.repeats)
    w32, w64 = reps["float32"].pop("w"), reps["float64"].pop("w")
    guess = np.array([Objective(q_d[i], Q[i]).dist(tangent_guess(q_d[i], Q[i])) for i in range(args.n)])
    screw = _screw_guess_residual(q_d, Q)

    report = dict(
        n=args.n, seed=args.seed, backend=jax.default_backend(), cpu_count=os.cpu_count(),
        load_average_at_start=load,
        slsqp=dict(median_seconds_per_solve=per_solve, mean_seconds_per_solve=mean_solve,
                   total_seconds=float(np.sum(main_run["seconds"])),
                   runs={f"{f}/{s}": dict(nit_mean=float(r["nit"].mean()),
                                           median_ms=float(np.median(r["seconds"]) * 1e3),
                                           minus_best=_stats(r["dist"] - best))
                         for (f, s), r in runs.items()},
                   bounded_median_ms=float(np.median(bruns[("dist", "guess")]["seconds"]) * 1e3)),
        ratio={d: dict(median=per_solve * args.n / r["free"]["batch_seconds"],
                       mean=mean_solve * args.n / r["free"]["batch_seconds"],
                       bounded_median=float(np.median(bruns[("dist", "guess")]["seconds"])) * args.n
                       / r["bounded"]["batch_seconds"])
               for d, r in reps.items()},
        float32_vs_float64_w=_stats(np.max(np.abs(w32 - w64), axis=-1)),
        initial_guess=dict(tangent_omega_t=_stats(guess), screw_log=_stats(screw),
                           tangent_better_fraction=float(np.mean(guess <= screw))),
        **reps,
    )
    print(json.dumps(report, indent=1))
    print(f"\nload average at start {load[0]:.1f}; SLSQP {per_solve * 1e3:.2f} ms/solve (median, dist from the guess)")
    for d, r in reps.items():
        f, b = r["free"], r["bounded"]
        print(f"{d}: batch of {args.n} in {f['batch_seconds'] * 1e3:.1f} ms ({f['per_problem_us']:.1f} us/problem), "
              f"ratio {report['ratio'][d]['median']:.0f}x; iterations mean {f['iterations']['mean']:.2f} "
              f"max {f['iterations']['max']}; capped at the median ({f['capped']['p50']['cap']}) "
              f"{f['capped']['p50']['batch_seconds'] * 1e3:.1f} ms, at p90 ({f['capped']['p90']['cap']}) "
              f"{f['capped']['p90']['batch_seconds'] * 1e3:.1f} ms")
        print(f"   residual - SLSQP best: max {f['residual_minus_slsqp']['max']:.3g}, "
              f"within 1e-6 {f['frac_within_1e6']:.2%}; bounded: batch {b['batch_seconds'] * 1e3:.1f} ms, "
              f"iterations mean {b['iterations']['mean']:.2f} max {b['iterations']['max']}, "
              f"max relative excess {b['max_relative_excess']:.2g}, "
              f"minus SLSQP max {b['residual_minus_slsqp']['max']:.3g}")
    print(f"|w32 - w64|: median {report['float32_vs_float64_w']['median']:.2g}, "
          f"max {report['float32_vs_float64_w']['max']:.2g}")
    print(f"initial residual, (omega/2, t/2) guess: median {report['initial_guess']['tangent_omega_t']['median']:.3g}; "
          f"screw-log guess: median {report['initial_guess']['screw_log']['median']:.3g} "
          f"(tangent better in {report['initial_guess']['tangent_better_fraction']:.0%})")
    cli.write_json(args.out, report)
    return report


if __name__ == "__main__":
    cli.run(main)
