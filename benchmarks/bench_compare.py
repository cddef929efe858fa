"""The comparison's cost against one KMF-DQ study, both whole processes with a warm compile cache.

    python benchmarks/bench_compare.py --out runs/bench_compare.json

Runs ``experiments/robustness.py`` (KMF-DQ on ``--study``) and ``experiments/compare.py`` (every
controller on ``--compare``) once each to warm the persistent cache, then ``--reps`` more times each,
alternating, and reports the best wall time of each and their ratio (compile, start-up and figures
included: what a user waits for).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from kmfdq.cli import common as cli

ROOT = Path(__file__).resolve().parents[1]


def wall(cmd: list[str]) -> float:
    t = time.perf_counter()
    subprocess.run([sys.executable, *cmd], cwd=ROOT, check=True, capture_output=True, text=True)
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--study", default="configs/robustness.yaml")
    ap.add_argument("--compare", default="configs/compare.yaml")
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--out", default=None, help="JSON file for the results")
    args = ap.parse_args()
    args.out = cli.out_file(args.out)  # a bad --out stops before any work
    with tempfile.TemporaryDirectory() as tmp:
        runs = {"study": [], "compare": []}
        for rep in range(args.reps + 1):  # rep 0 warms the cache
            for name, script, cfg in (("study", "robustness.py", args.study), ("compare", "compare.py", args.compare)):
                t = wall([f"experiments/{script}", "--config", cfg, "--out", f"{tmp}/{name}{rep}"])
                print(f"  {name} rep {rep}: {t:.1f} s", file=sys.stderr, flush=True)
                if rep:
                    runs[name].append(t)
        controllers = list(json.loads(Path(f"{tmp}/compare{args.reps}/compare.json").read_text()))
    res = dict(study_s=min(runs["study"]), compare_s=min(runs["compare"]), controllers=controllers,
               runs=runs, ratio_compare_over_study=min(runs["compare"]) / min(runs["study"]))
    print(json.dumps(res, indent=2))
    cli.write_json(args.out, res)


if __name__ == "__main__":
    cli.run(main)
