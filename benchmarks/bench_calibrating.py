"""The calibrating controller's cost per primitive against model_based's, in one process.

    python benchmarks/bench_calibrating.py --config configs/compare_spread.yaml --reps 2

Runs ``model_based`` and ``calibrating`` on the same trials of ``--config``, alternating, ``--reps`` times
each after one run of each that compiles; reports the stepping time per lane-primitive (the run's
``run_s`` over its ``lane_steps``: compile excluded) of each, the best of its runs, and their ratio.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import kmfdq
from kmfdq.cli import common as cli


def per_primitive(cfg, name: str) -> tuple[float, float, int]:
    """(seconds per lane-primitive, run_s, lane_steps) of one study of ``cfg`` with controller ``name``."""
    r = kmfdq.run(cfg, name, progress=False)
    run_s, lanes = r.metrics["provenance"]["time"]["run_s"], int(r.arrays["lane_steps"])
    return run_s / lanes, run_s, lanes


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/compare_spread.yaml")
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    names = ("model_based", "calibrating")
    for name in names:  # compiles
        per_primitive(a.config, name)
    runs = {name: [] for name in names}
    for _ in range(a.reps):
        for name in names:
            runs[name].append(per_primitive(a.config, name))
    best = {name: min(r[0] for r in runs[name]) for name in names}
    out = {"config": a.config, "reps": a.reps,
           "ms_per_lane_primitive": {k: 1e3 * v for k, v in best.items()},
           "lane_steps": {k: runs[k][0][2] for k in names},
           "ratio_calibrating_over_model_based": best["calibrating"] / best["model_based"]}
    print(json.dumps(out, indent=1))
    if a.out:
        cli.write_json(Path(a.out), out)
    return out


if __name__ == "__main__":
    main()
