"""Per-primitive cost of a study on each arm preset, all in one process (so the ratios share one machine state).

    python benchmarks/bench_arms.py [--trials 32] [--budget 40] [--reps 2] [--out runs/bench_arms.json]

For every preset: the default controller on ``configs/arms/<preset>.yaml`` with ``--trials`` trials
and a ``--budget`` primitive budget. The first run compiles (its wall time is reported as compile +
run); then ``--reps`` timed runs, interleaved across presets so that load from other processes hits
all alike; the best is kept. Cost per primitive = best run time / primitives the trials executed
(exploration included), reported with its ratio to the paper arm's (n = 3).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

from kmfdq.cli import common as cli
from kmfdq._runtime import xla_flags

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=32)
    ap.add_argument("--budget", type=int, default=40)
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--presets", default="paper3,planar2,ur5e,panda")
    ap.add_argument("--out", default=None, help="JSON file for the results")
    ap.add_argument("--host-devices", type=int, default=None)
    args = ap.parse_args()
    args.out = cli.out_file(args.out)  # a bad --out stops before any work

    from kmfdq._runtime import compile_cache
    from kmfdq import config
    from kmfdq.harness import sweep

    compile_cache.enable()
    cfgs = {}
    for name in args.presets.split(","):
        cfg = config.load(ROOT / "configs" / "arms" / f"{name}.yaml")
        cfgs[name] = dataclasses.replace(cfg, trials=dataclasses.replace(cfg.trials, n=args.trials, budget=args.budget))
    rows = {name: dict(n_joints=cfg.arm.n, runs=[]) for name, cfg in cfgs.items()}
    for rep in range(args.reps + 1):
        for name, cfg in cfgs.items():
            t = time.perf_counter()
            r = sweep.run(cfg)
            wall = time.perf_counter() - t
            if rep == 0:
                rows[name]["first_s"] = wall
            else:
                rows[name]["runs"].append(wall)
            rows[name]["primitives"] = int(r["steps"].sum())
            rows[name]["success_rate"] = float(r["reached"].mean())
    base = None
    print(f"{'arm':>8} {'n':>2} {'first (compile+run) s':>22} {'best run s':>10} {'primitives':>10} "
          f"{'ms/primitive':>12} {'vs paper3':>9}")
    for name, row in rows.items():
        row["best_s"] = min(row["runs"])
        row["ms_per_primitive"] = 1e3 * row["best_s"] / row["primitives"]
        base = base or (row["ms_per_primitive"] if name == "paper3" else None)
        row["vs_paper3"] = row["ms_per_primitive"] / base if base else None
        print(f"{name:>8} {row['n_joints']:>2} {row['first_s']:>22.1f} {row['best_s']:>10.2f} {row['primitives']:>10d} "
              f"{row['ms_per_primitive']:>12.2f} {row['vs_paper3'] or float('nan'):>9.2f}")
    cli.write_json(args.out, dict(trials=args.trials, budget=args.budget, rows=rows))


if __name__ == "__main__":
    xla_flags.apply(sys.argv)
    cli.run(main)
