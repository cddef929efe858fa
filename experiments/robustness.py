"""The robustness sweep of Section 5 as one batched rollout.

    python experiments/robustness.py --config configs/robustness.yaml --out runs/robustness

Run as a script on a CPU host, it gives XLA one device per core, so the trial axis (sharded over
all devices) uses every core; a GPU host is unaffected.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def use_all_cores() -> None:
    """One XLA CPU device per core (only shapes the CPU platform); must run before jax starts."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={os.cpu_count() or 1}".strip()


def main(argv: list[str] | None = None) -> dict:
    from kmfdq import compile_cache, config, plots, rundir, sweep

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="configs/robustness.yaml", help="YAML sweep config")
    ap.add_argument("--out", default=None, help="run directory (default: runs/robustness-<timestamp>)")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing run directory")
    args = ap.parse_args(argv)

    cfg = config.load(args.config, config.SweepConfig)  # validated before any JAX work
    out = rundir.create(args.out, "robustness", args.overwrite)
    compile_cache.enable()
    t0 = time.perf_counter()
    result = sweep.run(cfg, progress=sweep.print_progress)
    wall = time.perf_counter() - t0
    m = sweep.metrics(cfg, result)
    m["wall_s"] = wall
    m["devices"] = sweep.device_count()
    rundir.save(out, cfg, m, result)
    plots.success_curve(cfg, result, out / "success.png")
    print(sweep.table(m))
    print(f"wall time {wall:.1f} s (compile included) on {m['devices']} device(s); run directory: {out}")
    return m


if __name__ == "__main__":
    use_all_cores()
    main()
