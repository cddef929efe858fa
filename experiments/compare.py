"""Controllers compared on identical trials (a thin CLI over ``kmfdq.compare``).

    python experiments/compare.py --config configs/compare.yaml --out runs/compare

Writes ``<out>/<controller>/`` run directories, ``compare.json``, ``compare.md`` and ``compare.png``.
"""

from __future__ import annotations

import sys

from kmfdq.cli import common as cli
from kmfdq._runtime import xla_flags


def main(argv: list[str] | None = None) -> dict:
    args = cli.study_parser(__doc__, "configs/compare.yaml", "compare").parse_args(argv)

    import time

    from kmfdq._runtime import compile_cache
    from kmfdq import config
    from kmfdq.output import report, rundir
    from kmfdq.studies import study

    cfg = study.load(args.config, config.CompareConfig)  # validated before any JAX work
    compile_cache.enable()
    t0 = time.perf_counter()
    out = args.out or rundir.default("compare")
    runs = study.compare(cfg, out=out, overwrite=args.overwrite)
    metrics = {k: r.metrics for k, r in runs.items()}
    print(report.compare_table(metrics))
    print(f"wall time {time.perf_counter() - t0:.1f} s for {len(runs)} controllers (compile included); "
          f"output: {out}")
    return metrics


if __name__ == "__main__":
    xla_flags.apply(sys.argv)
    cli.run(main)
