"""What events cost per primitive: the adaptation config's study without events against the same study
with each change scenario's events (the arm's model then made per trial at every primitive).

    python benchmarks/bench_events.py [--config configs/adaptation.yaml] [--reps 3] [--out runs/bench_events.json]

One process; the first run of each case compiles, then ``--reps`` timed runs interleaved across the
cases, best kept. Trials take different paths with and without a change, so the cost is per
lane-step (every primitive stepped by every lane of a batch): the run's wall time over its lane-steps,
and the ratio of each case's to the no-event study's.
"""

from __future__ import annotations

import sys
import time

from kmfdq.cli import common as cli
from kmfdq._runtime import xla_flags


def main() -> None:
    args = cli.bench_parser(__doc__, "configs/adaptation.yaml", reps=3).parse_args()
    args.out = cli.out_file(args.out)

    from kmfdq._runtime import compile_cache
    from kmfdq import config
    from kmfdq.studies import study

    compile_cache.enable()
    cfg = study.load(args.config, config.AdaptationConfig)
    cases = {"no events": cfg.study()}
    cases.update({sc.name: cfg.study(sc) for sc in cfg.scenarios if sc.events})
    best = {k: float("inf") for k in cases}
    steps = {}
    for rep in range(args.reps + 1):  # rep 0 compiles
        for name, c in cases.items():
            t = time.perf_counter()
            r = study.run(c, progress=False)
            dt = time.perf_counter() - t
            steps[name] = int(r.arrays["lane_steps"])
            if rep:
                best[name] = min(best[name], dt / steps[name])
            print(f"rep {rep} {name}: {dt:.2f} s, {steps[name]} lane-steps (success {r.metrics['success_rate']:.0%})",
                  flush=True)
    ref = best["no events"]
    rows = {k: {"us_per_lane_step": 1e6 * v, "lane_steps": steps[k], "ratio": v / ref} for k, v in best.items()}
    for k, v in rows.items():
        print(f"{k:16s} {v['us_per_lane_step']:8.1f} µs per lane-step  {v['ratio']:.3f}×")
    cli.write_json(args.out, {"config": args.config, "reps": args.reps, "rows": rows})


if __name__ == "__main__":
    xla_flags.apply(sys.argv)
    cli.run(main)
