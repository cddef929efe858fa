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

    python benchmarks/bench_regression.py [--n 1000] [--out bench.json]

Both dtypes run in one process (float32, then float64 under ``jax.enable_x64``), free and with the
torque bound |A·w| ≤ τ (random A, τ active in most problems; SLSQP gets the same constraints).

The numpy reference (objective, gradient, SLSQP driver, problem generator) is the tests' own,
``tests/reference/slsqp.py``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository: the tests' numpy reference
from kmfdq.cli import common as cli  # noqa: E402

from tests.reference.slsqp import (Objective, feasible_guess, make_problems, np_lc, slsqp, slsqp_reference,  # noqa: E402,F401
                                   tangent_guess)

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
