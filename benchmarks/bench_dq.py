"""Throughput of kmfdq.algebra.dq's mul, sclerp and dist on a batch of dual quaternions vs pytransform3d.

Ours: one jitted call on the whole (n, 8) batch, float32 and float64 (float64 through
``jax.enable_x64`` in-process). pytransform3d: its batched numpy functions, float64 —
``trajectories.batch_concatenate_dual_quaternions``, ``trajectories.dual_quaternions_sclerp`` and,
as pytransform3d has no batched dual-quaternion distance, DQdist composed from its batched pieces
(``pqs_from_dual_quaternions``, ``batch_concatenate_quaternions``, ``batch_q_conj``) plus numpy:
sqrt(2 − 2|w(r₁*r₂)| + |t₂ − t₁|²/4). Every timing is the best of ``--reps`` runs after a warm-up
call, with ``block_until_ready`` on our outputs. Ratios are ours / pytransform3d (float64), so the
float64 column is the like-for-like comparison.

    python benchmarks/bench_dq.py --n 1000000 --out runs/bench_dq.json
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np


import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import pytransform3d.batch_rotations as pbr  # noqa: E402
import pytransform3d.trajectories as ptr  # noqa: E402

from kmfdq.cli import common as cli  # noqa: E402
from kmfdq.algebra import dq


def random_poses(rng: np.random.Generator, n: int) -> np.ndarray:
    r = rng.normal(size=(n, 4))
    r /= np.linalg.norm(r, axis=-1, keepdims=True)
    t = rng.uniform(-1, 1, size=(n, 3))
    tq = np.concatenate([np.zeros((n, 1)), t], -1)
    return np.concatenate([r, 0.5 * pbr.batch_concatenate_quaternions(tq, r)], -1)


def pt_dist(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """DQdist composed from pytransform3d's batched functions (it has no batched DQ distance)."""
    pq1, pq2 = ptr.pqs_from_dual_quaternions(p), ptr.pqs_from_dual_quaternions(q)
    w = pbr.batch_concatenate_quaternions(pbr.batch_q_conj(pq1[:, 3:]), pq2[:, 3:])[:, 0]
    d2 = 2 - 2 * np.abs(w) + np.sum((pq2[:, :3] - pq1[:, :3]) ** 2, -1) / 4
    return np.sqrt(np.maximum(d2, 0))


def best_of(fn, reps: int) -> float:
    fn()  # warm-up (compile for ours)
    best = np.inf
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1_000_000, help="batch size (number of DQs)")
    ap.add_argument("--reps", type=int, default=10, help="timed repetitions for ours (best is kept)")
    ap.add_argument("--pt-reps", type=int, default=3, help="timed repetitions for pytransform3d")
    ap.add_argument("--out", type=str, default=None, help="write the results as JSON here")
    args = ap.parse_args(argv)
    args.out = cli.out_file(args.out)  # a bad --out stops before any work

    n = args.n
    rng = np.random.default_rng(0)
    p64, q64 = random_poses(rng, n), random_poses(rng, n)
    t64 = rng.uniform(0, 1, n)

    ops = {
        "mul": (jax.jit(dq.mul), lambda p, q, t: (p, q), lambda: ptr.batch_concatenate_dual_quaternions(p64, q64)),
        "sclerp": (jax.jit(dq.sclerp), lambda p, q, t: (p, q, t), lambda: ptr.dual_quaternions_sclerp(p64, q64, t64)),
        "dist": (jax.jit(dq.dist), lambda p, q, t: (p, q), lambda: pt_dist(p64, q64)),
    }

    results = {"n": n, "reps": args.reps, "pt_reps": args.pt_reps, "jax": jax.__version__,
               "backend": jax.default_backend(), "cpus": os.cpu_count(),
               "machine": platform.processor() or platform.machine(),
               "loadavg_start": os.getloadavg(), "ops": {}}
    for name, (fn, pick, pt_fn) in ops.items():
        row = {}
        for dtype in ("float32", "float64"):
            with jax.enable_x64(dtype == "float64"):
                a = tuple(jnp.asarray(v, dtype) for v in pick(p64, q64, t64))
                jax.block_until_ready(a)
                sec = best_of(lambda: jax.block_until_ready(fn(*a)), args.reps)
                if dtype == "float64":
                    ours64 = np.asarray(fn(*a))
            row[f"ours_{dtype}_s"] = sec
            row[f"ours_{dtype}_Mops"] = n / sec / 1e6
        sec = best_of(pt_fn, args.pt_reps)
        row["pytransform3d_float64_s"] = sec
        row["pytransform3d_float64_Mops"] = n / sec / 1e6
        ref = pt_fn()
        err = np.abs(ours64 - ref)
        if name != "dist":  # poses: modulo ±
            err = np.minimum(err.max(-1), np.abs(ours64 + ref).max(-1))
        row["max_abs_diff_float64"] = float(err.max())
        row["ratio_float32"] = row["ours_float32_Mops"] / row["pytransform3d_float64_Mops"]
        row["ratio_float64"] = row["ours_float64_Mops"] / row["pytransform3d_float64_Mops"]
        results["ops"][name] = row

    results["loadavg_end"] = os.getloadavg()
    print(f"n = {n:,} DQs, best of {args.reps} (ours) / {args.pt_reps} (pytransform3d), jax {jax.__version__} "
          f"on {results['backend']} ({results['cpus']} CPUs, "
          f"load avg {results['loadavg_start'][0]:.1f} -> {results['loadavg_end'][0]:.1f})")
    print(f"{'op':8s} {'ours f32 M/s':>13s} {'ours f64 M/s':>13s} {'pt3d f64 M/s':>13s} "
          f"{'f32/pt3d':>9s} {'f64/pt3d':>9s} {'max|Δ| f64':>11s}")
    for name, r in results["ops"].items():
        print(f"{name:8s} {r['ours_float32_Mops']:13.2f} {r['ours_float64_Mops']:13.2f} "
              f"{r['pytransform3d_float64_Mops']:13.2f} "
              f"{r['ratio_float32']:8.1f}x {r['ratio_float64']:8.1f}x {r['max_abs_diff_float64']:11.1e}")
    cli.write_json(args.out, results)
    return results


if __name__ == "__main__":
    cli.run(main)
