"""XLA CPU code-generation flags: one MJX primitive per arm preset, in child processes.

    python scripts/codegen.py [--presets paper3,planar2,ur5e,panda] [--variants emitters,cheap-llvm]
        [--rounds 2] [--out runs/bench_codegen.json]

XLA reads its flags once, when JAX starts, so each variant runs in its own child process with its
XLA_FLAGS (``VARIANTS`` below; ``kmfdq`` is what the kmfdq command and ``kmfdq.run`` set,
``kmfdq/_runtime/xla_flags.py``).
A child times ``primitives.execute`` (one primitive, wave and brake, one arm, jitted): its compile,
then the best of 3 calls. The rounds alternate the variants so that load from other processes hits
them alike; the best per variant is kept, and each ratio is the variant's over ``kmfdq``'s.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

from kmfdq.cli import common as cli

ROOT = Path(__file__).resolve().parents[1]
OFF = "--xla_cpu_use_fusion_emitters=false"
VARIANTS = {
    "kmfdq": OFF,  # the default (kmfdq/_runtime/xla_flags.py)
    "emitters": "--xla_cpu_use_fusion_emitters=true",  # XLA's own default
    "cheap-llvm": f"{OFF} --xla_llvm_disable_expensive_passes=true",
    "O1": f"{OFF} --xla_backend_optimization_level=1",
}
CHILD = """
import json, sys, time
import jax, jax.numpy as jnp, numpy as np
from kmfdq.sim import mjx_arm, arm, primitives as P
out = {}
for name in sys.argv[1].split(","):
    a = arm.Arm(preset=name)
    _, m = mjx_arm.build(a)
    dt = m.body_pos.dtype
    ex = jax.jit(lambda q, t, m=m, a=a: P.execute(m, mjx_arm.reset(m, q), t, P.Primitive(), a.timestep).qpos)
    q = jnp.asarray(np.random.default_rng(0).uniform(-1, 1, a.n), dt)
    tau = jnp.asarray(0.3 * np.asarray(a.torque_limit), dt)
    t = time.perf_counter(); qpos = jax.block_until_ready(ex(q, tau)); compile_s = time.perf_counter() - t
    best = float("inf")
    for _ in range(3):
        t = time.perf_counter(); jax.block_until_ready(ex(q, tau)); best = min(best, time.perf_counter() - t)
    out[name] = {"compile_s": compile_s, "primitive_ms": 1e3 * best, "qpos": np.asarray(qpos).tolist()}
print(json.dumps(out))
"""


def child(presets: str, flags: str) -> dict:
    env = {**os.environ, "XLA_FLAGS": flags, "PYTHONPATH": str(ROOT)}
    p = subprocess.run([sys.executable, "-c", CHILD, presets], env=env, cwd=ROOT, capture_output=True, text=True,
                       check=True)
    return json.loads(p.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--presets", default="paper3,planar2,ur5e,panda")
    ap.add_argument("--variants", default="emitters,cheap-llvm,O1", help=f"compared with kmfdq: {', '.join(VARIANTS)}")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--out", default=None, help="JSON file for the results")
    args = ap.parse_args()
    args.out = cli.out_file(args.out)
    names = ["kmfdq"] + [v for v in args.variants.split(",") if v != "kmfdq"]
    unknown = [v for v in names if v not in VARIANTS]
    if unknown:
        ap.error(f"--variants: unknown {', '.join(unknown)}; expected some of {', '.join(VARIANTS)}")
    best: dict[str, dict] = {v: {} for v in names}
    for r in range(args.rounds):
        for v in names:
            for preset, res in child(args.presets, VARIANTS[v]).items():
                b = best[v].setdefault(preset, dict(res))
                b["primitive_ms"] = min(b["primitive_ms"], res["primitive_ms"])
                b["compile_s"] = min(b["compile_s"], res["compile_s"])
            print(f"round {r + 1}, {v}: done", flush=True)
    rows = {}
    print(f"{'preset':8s} {'variant':10s} {'primitive':>10s} {'compile':>8s} {'× kmfdq':>8s} {'compile ×':>9s}  "
          "same qpos")
    for preset in args.presets.split(","):
        base = best["kmfdq"][preset]
        rows[preset] = {}
        for v in names:
            b = best[v][preset]
            row = {**b, "ratio": b["primitive_ms"] / base["primitive_ms"],
                   "compile_ratio": b["compile_s"] / base["compile_s"],
                   "same_qpos_as_kmfdq": b["qpos"] == base["qpos"]}
            rows[preset][v] = row
            print(f"{preset:8s} {v:10s} {b['primitive_ms']:8.1f} ms {b['compile_s']:6.1f} s {row['ratio']:7.2f}× "
                  f"{row['compile_ratio']:8.2f}×  {row['same_qpos_as_kmfdq']}")
    cli.write_json(args.out, {"rounds": args.rounds, "flags": {v: VARIANTS[v] for v in names}, "rows": rows})


if __name__ == "__main__":
    cli.run(main)
