"""XLA's CPU fusion emitters on and off: one MJX primitive per arm preset, in child processes.

    python experiments/bench_codegen.py [--presets paper3,planar2,ur5e,panda] [--rounds 2] [--out runs/bench_codegen.json]

XLA reads its flags once, when JAX starts, so each setting runs in its own child process
(``--xla_cpu_use_fusion_emitters=true`` / ``=false`` in XLA_FLAGS; ``import kmfdq`` defaults to false,
``kmfdq/host_devices.py``). A child times ``primitives.execute`` (one primitive, wave and brake, one
arm, jitted) after compiling it: best of 3 calls. The rounds alternate the two settings so that load
from other processes hits both alike; the best per setting is kept, and the ratio is on / off.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

from kmfdq import cli

ROOT = Path(__file__).resolve().parents[1]
CHILD = """
import json, sys, time
import jax, jax.numpy as jnp, numpy as np
from kmfdq import arm, robot, primitives as P
out = {}
for name in sys.argv[1].split(","):
    a = robot.Arm(preset=name)
    _, m = arm.build(a)
    dt = m.body_pos.dtype
    ex = jax.jit(lambda q, t, m=m, a=a: P.execute(m, arm.reset(m, q), t, P.Primitive(), a.timestep).qpos)
    q = jnp.asarray(np.random.default_rng(0).uniform(-1, 1, a.n), dt)
    tau = jnp.asarray(0.3 * np.asarray(a.torque_limit), dt)
    t = time.perf_counter(); jax.block_until_ready(ex(q, tau)); compile_s = time.perf_counter() - t
    best = float("inf")
    for _ in range(3):
        t = time.perf_counter(); jax.block_until_ready(ex(q, tau)); best = min(best, time.perf_counter() - t)
    out[name] = {"compile_s": compile_s, "primitive_ms": 1e3 * best}
print(json.dumps(out))
"""


def child(presets: str, emitters: bool) -> dict:
    env = {**os.environ, "XLA_FLAGS": f"--xla_cpu_use_fusion_emitters={'true' if emitters else 'false'}",
           "PYTHONPATH": str(ROOT)}
    p = subprocess.run([sys.executable, "-c", CHILD, presets], env=env, cwd=ROOT, capture_output=True, text=True,
                       check=True)
    return json.loads(p.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--presets", default="paper3,planar2,ur5e,panda")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--out", default=None, help="JSON file for the results")
    args = ap.parse_args()
    args.out = cli.out_file(args.out)
    best = {True: {}, False: {}}
    for r in range(args.rounds):
        for emitters in (True, False):
            for name, v in child(args.presets, emitters).items():
                b = best[emitters].setdefault(name, dict(v))
                b["primitive_ms"] = min(b["primitive_ms"], v["primitive_ms"])
                b["compile_s"] = min(b["compile_s"], v["compile_s"])
            print(f"round {r + 1}, emitters {'on' if emitters else 'off'}: done", flush=True)
    rows = {}
    print(f"{'preset':8s} {'on: primitive / compile':>24s} {'off: primitive / compile':>25s} {'on/off':>7s}")
    for name in args.presets.split(","):
        on, off = best[True][name], best[False][name]
        rows[name] = {"on": on, "off": off, "ratio_on_over_off": on["primitive_ms"] / off["primitive_ms"]}
        print(f"{name:8s} {on['primitive_ms']:12.1f} ms / {on['compile_s']:5.1f} s {off['primitive_ms']:12.1f} ms / "
              f"{off['compile_s']:5.1f} s {rows[name]['ratio_on_over_off']:6.1f}×")
    cli.write_json(args.out, {"rounds": args.rounds, "rows": rows})


if __name__ == "__main__":
    cli.run(main)
