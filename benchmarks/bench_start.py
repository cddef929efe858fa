"""Start-up cost of a study as a whole process, cold and warm (issue: studies, warm start).

    python benchmarks/bench_start.py --out runs/bench_start.json
    python benchmarks/bench_start.py --baseline-tree /tmp/old --out ...   # the same against another checkout
    python benchmarks/bench_start.py --pycache ...   # with Python's bytecode cache (off on a host with
                                                     # PYTHONDONTWRITEBYTECODE)

For each study (the 2-trial, 5-primitive one and the default 100-trial one) it runs
``experiments/robustness.py`` as a whole process: once on a fresh compilation cache (cold), then
``--warm`` times on that cache (warm), and reports each wall time with its parts: the process's age
when the study began (imports), the study's tracing, lowering and XLA (compiles or cache loads, from
``provenance``), its stepping, and the rest (metrics, figures, the run directory). With
``--baseline-tree`` the same commands run on that checkout's code too, in the same run, taking turns
with this tree's run by run, and the warm ratios are this tree's over the baseline's.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from kmfdq.cli import common as cli  # noqa: E402  (no JAX work in this process)

STUDIES = {"tiny": {"trials": {"n": 2, "budget": 5}}, "default": None}


def once(tree: Path, cfg: Path, out: Path, cache: Path, pycache: Path | None = None) -> dict:
    env = {**os.environ, "JAX_COMPILATION_CACHE_DIR": str(cache), "PYTHONPATH": str(tree)}
    if pycache is not None:  # Python's bytecode cache, written as Python does by default
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        env["PYTHONPYCACHEPREFIX"] = str(pycache)
    t = time.perf_counter()
    subprocess.run([sys.executable, str(tree / "experiments" / "robustness.py"), "--config", str(cfg),
                    "--out", str(out)],
                   check=True, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tree)
    wall = time.perf_counter() - t
    m = json.loads((out / "metrics.json").read_text())
    tm = m["provenance"]["time"]
    imports = tm["process_age_at_start_s"] or 0.0
    return dict(wall_s=wall, imports_s=imports, trace_s=tm["trace_s"], lower_s=tm["lower_s"], xla_s=tm["xla_s"],
                run_s=tm["run_s"], background_s=tm.get("background_s", 0.0), compiles=tm["compiles"],
                rest_s=wall - imports - tm["wall_s"],
                success_rate=m["success_rate"], steps_median=m["steps_median"])


def measure(trees: dict[str, Path], warm: int, tmp: Path, pycache: bool = False) -> dict:
    """{tree label: {study: cold run, warm runs, warm median}}. The trees take turns run by run (cold, then
    each warm run), so that load from other processes on the machine hits them alike."""
    res = {label: {} for label in trees}
    for name, data in STUDIES.items():
        runs = {label: [] for label in trees}
        cfgs = {label: tree / "configs" / "robustness.yaml" for label, tree in trees.items()}
        if data is not None:
            for label in trees:
                cfgs[label] = tmp / label / f"{name}.yaml"
                cfgs[label].write_text(json.dumps(data))
        for i in range(warm + 1):
            for label, tree in trees.items():
                runs[label].append(once(tree, cfgs[label], tmp / label / f"{name}-{i}", tmp / label / f"cache-{name}",
                                        tmp / label / f"pycache-{name}" if pycache else None))
        for label, r in runs.items():
            res[label][name] = dict(cold=r[0], warm=r[1:], warm_median_s=statistics.median(x["wall_s"] for x in r[1:]))
    return res


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--warm", type=int, default=3, help="warm runs per study")
    ap.add_argument("--baseline-tree", default=None, help="another checkout to measure beside this one")
    ap.add_argument("--pycache", action="store_true",
                    help="let the runs write Python's bytecode cache (a fresh one per study, so the cold run compiles "
                         "it), even where PYTHONDONTWRITEBYTECODE forbids it")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    out_path = cli.out_file(args.out)  # a bad --out stops before any work
    with tempfile.TemporaryDirectory() as tmp:
        trees = {"this": ROOT} | ({"baseline": Path(args.baseline_tree).resolve()} if args.baseline_tree else {})
        for label in trees:
            (Path(tmp) / label).mkdir()
        out = measure(trees, args.warm, Path(tmp), args.pycache)
    if "baseline" in out:
        out["warm_ratio"] = {k: out["this"][k]["warm_median_s"] / out["baseline"][k]["warm_median_s"] for k in STUDIES}
    print(json.dumps(out, indent=2))
    cli.write_json(out_path, out)
    return out


if __name__ == "__main__":
    cli.run(main)
