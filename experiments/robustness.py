"""The robustness sweep of Section 5 as one batched rollout (a thin CLI over ``kmfdq.run``).

    python experiments/robustness.py --config configs/robustness.yaml --out runs/robustness

The trials are split over every device; on a CPU host, one XLA device fewer than the
cores by default (``--host-devices N`` to choose; see ``kmfdq/xla_flags.py`` for why). ``--controller NAME`` runs a
baseline instead of KMF-DQ on the same trials. A run checkpoints into its run directory; after a
kill or Ctrl-C, the same command with ``--resume`` continues it. ``--set KEY=VALUE`` changes one
setting; ``--set KEY=V1,V2,...`` (or a ``grid:`` section in the config, ``kmfdq/grids.py``) runs a grid,
one study per cell, into ``<out>/cells/`` with ``grids.json``, ``grids.md`` and ``grids.png``; cells that
differ only in traced settings run as one rollout of one compiled program.
``--coordinator HOST:PORT --num-processes N --process-id I`` (one command per process) splits the
trials over N processes (``jax.distributed``; ``kmfdq/processes.py``): process 0 writes the run directory.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from kmfdq.cli import common as cli
from kmfdq._runtime import xla_flags
from kmfdq.config import CONTROLLERS


def main(argv: list[str] | None = None) -> dict:
    ap = cli.study_parser(__doc__, "configs/robustness.yaml", "robustness", "run directory")
    ap.add_argument("--resume", action="store_true", help="continue the checkpoint of an interrupted run in --out")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=V[,V...]",
                    help="set a dotted config key (controller.k=6); several values sweep it as a grid axis")
    ap.add_argument("--controller", default="kmfdq", choices=CONTROLLERS, help="controller to run (default kmfdq)")
    ap.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                    help="jax.distributed: process 0's address; with --num-processes and --process-id")
    ap.add_argument("--num-processes", type=int, default=None, help="jax.distributed: processes in the group")
    ap.add_argument("--process-id", type=int, default=None, help="jax.distributed: this process's index (0 writes)")
    args = ap.parse_args(argv)
    group = (args.coordinator, args.num_processes, args.process_id)
    if any(v is not None for v in group) and None in group:
        ap.error("--coordinator, --num-processes and --process-id go together")

    from kmfdq._runtime import compile_cache
    from kmfdq import config
    from kmfdq.studies import grids
    from kmfdq.harness import processes, prefetch
    from kmfdq.output import rundir
    from kmfdq.errors import check

    data = config.read(args.config)
    overrides, axes = grids.parse_sets(args.set)
    if grids.is_grid(data) or axes:  # every cell validated before any JAX work
        if args.resume:
            raise config.ConfigError(grids.NO_RESUME)
        check(args.coordinator is None, "--coordinator", "one study (a grid runs its cells in one process)")
        compile_cache.enable()
        from kmfdq.studies import study

        out = Path(args.out or rundir.default("grid"))
        runs = study.grid(data, args.set, args.controller, out=out, overwrite=args.overwrite)
        print((out / "grids.md").read_text(), end="")  # the table study.grid wrote
        print(f"{len(runs)} cells; output: {out}")
        return json.loads((out / "grids.json").read_text())
    cfg = config.from_dict(config.SweepConfig, grids.with_overrides(data, overrides))  # validated before any JAX work
    if args.coordinator is not None:
        check(args.num_processes >= 1 and 0 <= args.process_id < args.num_processes, "--process-id",
              f"an index in [0, {args.num_processes}) of ≥ 1 processes")
        processes.initialize(args.coordinator, args.num_processes, args.process_id)
    compile_cache.enable()
    prefetch.prefetch(cfg, args.controller)  # the compiled programs load while the simulator is imported
    from kmfdq.output import report
    from kmfdq.studies import study
    from kmfdq.harness import sweep

    out = args.out or rundir.default("robustness")
    try:
        r = study.run(cfg, args.controller, out=out, overwrite=args.overwrite, resume=args.resume)
    except sweep.Interrupted as e:
        sets = "".join(f" --set {s}" for s in args.set)
        print(f"stopped at primitive {e.t}; to continue: python {sys.argv[0]} --config {args.config}{sets} "
              f"--controller {args.controller} --out {out} --resume", file=sys.stderr)
        raise SystemExit(130) from None
    if processes.index() != 0:
        print(f"process {processes.index()}: {len(r.arrays['reached'])} trials sent to process 0")
        return r.metrics
    print(report.table(r.metrics))
    print(f"wall time {r.metrics['wall_s']:.1f} s (compile included) on {r.metrics['devices']} device(s) "
          f"in {r.metrics['processes']} process(es); run directory: {r.path}")
    return r.metrics


if __name__ == "__main__":
    xla_flags.apply(sys.argv)
    cli.run(main)
