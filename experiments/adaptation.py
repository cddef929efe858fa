"""Adaptation to a kinematic change mid-run and to a noisy camera, per controller (a thin CLI over
``kmfdq.studies.study.adaptation``).

    python experiments/adaptation.py --config configs/adaptation.yaml --out runs/adaptation

Every scenario of the config (events at a primitive, a camera's noise) × every controller is a study on
identical trials. Writes ``<out>/<scenario>/<controller>/`` run directories, ``adaptation.json``,
``adaptation.md`` and ``adaptation.png``.
"""

from __future__ import annotations

import sys

from kmfdq.cli import common as cli
from kmfdq._runtime import xla_flags


def main(argv: list[str] | None = None) -> dict:
    args = cli.study_parser(__doc__, "configs/adaptation.yaml", "adaptation").parse_args(argv)

    import time

    from kmfdq._runtime import compile_cache
    from kmfdq import config
    from kmfdq.output import report, rundir
    from kmfdq.studies import study

    cfg = study.load(args.config, config.AdaptationConfig)  # validated before any JAX work
    compile_cache.enable()
    t0 = time.perf_counter()
    out = args.out or rundir.default("adaptation")
    runs = study.adaptation(cfg, out=out, overwrite=args.overwrite)
    metrics = {s: {c: r.metrics for c, r in rs.items()} for s, rs in runs.items()}
    print(report.adaptation_table(metrics))
    print(f"wall time {time.perf_counter() - t0:.1f} s for {sum(len(r) for r in runs.values())} studies "
          f"(compile included); output: {out}")
    return metrics


if __name__ == "__main__":
    xla_flags.apply(sys.argv)
    cli.run(main)
