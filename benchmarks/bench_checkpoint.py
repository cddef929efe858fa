"""What checkpointing costs: the default study written to a run directory with no checkpoint
(``run.checkpoint_s`` beyond the run), with one at every chunk (``0``, the worst case) and at the
default interval.

    python benchmarks/bench_checkpoint.py [--config configs/robustness.yaml] [--reps 3]
        [--out runs/bench_checkpoint.json]

One process; the first run of each case warms the compile cache, then ``--reps`` timed runs
interleaved across the cases, best kept. The ratio is each case's time over the no-checkpoint run's (all write the
same run directory).
"""

from __future__ import annotations

import dataclasses
import sys
import tempfile
import time
from pathlib import Path

from kmfdq.cli import common as cli
from kmfdq._runtime import xla_flags


def main() -> None:
    args = cli.bench_parser(__doc__, "configs/robustness.yaml", reps=3).parse_args()
    args.out = cli.out_file(args.out)

    from kmfdq._runtime import compile_cache
    from kmfdq.studies import study

    compile_cache.enable()
    base = study.load(args.config)
    every = lambda s: dataclasses.replace(base, run=dataclasses.replace(base.run, checkpoint_s=s))
    cases = {"no checkpoint": every(1e9), "checkpoint every chunk": every(0.0),
             f"checkpoint every {base.run.checkpoint_s:g} s (default)": base}
    best = {k: float("inf") for k in cases}
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(args.reps + 1):  # rep 0 warms up
            for i, (name, cfg) in enumerate(cases.items()):
                t = time.perf_counter()
                r = study.run(cfg, out=Path(tmp) / f"{rep}-{i}", progress=False)
                dt = time.perf_counter() - t
                if rep:
                    best[name] = min(best[name], dt)
                print(f"rep {rep} {name}: {dt:.2f} s (success {r.metrics['success_rate']:.0%})", flush=True)
    ref = best["no checkpoint"]
    rows = {k: {"best_s": v, "ratio": v / ref} for k, v in best.items()}
    for k, v in rows.items():
        print(f"{k:40s} {v['best_s']:.2f} s  {v['ratio']:.3f}×")
    cli.write_json(args.out, {"config": args.config, "reps": args.reps, "rows": rows})


if __name__ == "__main__":
    xla_flags.apply(sys.argv)
    cli.run(main)
