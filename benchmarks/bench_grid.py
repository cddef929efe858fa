"""A grid over traced settings as one command against its cells as separate commands (issue: studies).

    python benchmarks/bench_grid.py --config configs/grids/numeric.yaml --out runs/bench_grid.json

Both sides run as whole processes on one persistent compilation cache, warmed first by one untimed
run of the first cell, so the comparison is warm start against warm start, compile included:
* the grid: ``experiments/robustness.py --config GRID`` (its cells that differ only in traced
  settings run as one rollout of one compiled program);
* the cells one by one: ``experiments/robustness.py --config CELL`` for each cell's own config.
It reports both wall times and their ratio, the grid's rollouts and compiled chunk programs, and
whether each cell's arrays equal its separate run's: bit for bit where packing gave its trials the same
lane positions, up to float32 round-off elsewhere (docs/reproducibility.md).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from kmfdq.cli import common as cli  # noqa: E402  (no JAX work in this process)
from kmfdq import config
from kmfdq.studies import grids
from kmfdq.output import rundir

SKIP = {"lane_steps"}  # the grid's rollout counts the lane-steps of all its cells together


def command(cfg_path: Path, out: Path, env: dict) -> float:
    """Wall seconds of one robustness.py command, as a whole process."""
    t = time.perf_counter()
    subprocess.run([sys.executable, str(ROOT / "experiments" / "robustness.py"), "--config", str(cfg_path),
                    "--out", str(out)], check=True, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default=str(ROOT / "configs/grids/numeric.yaml"), help="a grid config")
    ap.add_argument("--out", default=None, help="write the figures as JSON here")
    args = ap.parse_args(argv)
    out_path = cli.out_file(args.out)  # a bad --out stops before any work
    cells = grids.cells(config.read(args.config))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        env = {**os.environ, "JAX_COMPILATION_CACHE_DIR": str(tmp / "cache")}
        paths = []
        for i, cell in enumerate(cells):
            paths.append(tmp / f"cell{i}.yaml")
            paths[-1].write_text(rundir.config_yaml(cell.config))
        warm_s = command(paths[0], tmp / "warm", env)  # fills the cache with every program the study uses
        grid_s = command(Path(args.config), tmp / "grid", env)
        cell_s = [command(p, tmp / f"c{i}", env) for i, p in enumerate(paths)]
        rows = json.loads((tmp / "grid" / "grid.json").read_text())
        rollouts = {tuple(r["metrics"]["provenance"]["rollout"]) for r in rows.values()}
        equal = []
        for i, cell in enumerate(cells):
            a = np.load(tmp / "grid" / "cells" / cell.id / "arrays.npz")
            b = np.load(tmp / f"c{i}" / "arrays.npz")
            equal.append(all(np.array_equal(a[k], b[k], equal_nan=True) for k in a.files if k not in SKIP))
        grid_time = next(iter(rows.values()))["metrics"]["provenance"]["time"]
        each = [json.loads((tmp / f"c{i}" / "metrics.json").read_text())["provenance"]["time"]
                for i in range(len(cells))]
    out = dict(
        config=args.config, cells=len(cells), trials_per_cell=[c.config.trials.n for c in cells],
        warm_up_s=warm_s, grid_s=grid_s, separate_s=sum(cell_s), separate_each_s=cell_s,
        ratio=grid_s / sum(cell_s), rollouts=len(rollouts),
        grid_rollout_compiles=grid_time["compiles"], grid_rollout_cache_hits=grid_time["cache_hits"],
        grid_rollout_compile_s=grid_time["compile_s"], grid_rollout_run_s=grid_time["run_s"],
        separate_compiles=sum(t["compiles"] for t in each), separate_compile_s=sum(t["compile_s"] for t in each),
        separate_run_s=sum(t["run_s"] for t in each),
        cells_equal_to_separate_runs=sum(equal),
        success_rates={cid: r["metrics"]["success_rate"] for cid, r in rows.items()},
    )
    print(json.dumps(out, indent=2))
    cli.write_json(out_path, out)
    return out


if __name__ == "__main__":
    main()
