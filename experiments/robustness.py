"""The robustness sweep of Section 5 as one batched rollout.

    python experiments/robustness.py --config configs/robustness.yaml --out runs/robustness

The trials are split over every device; on a CPU host, one XLA device per core by default
(``--host-devices N`` to choose; see host_devices.py).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import host_devices  # noqa: E402


def main(argv: list[str] | None = None) -> dict:
    from kmfdq import compile_cache, config, plots, rundir, sweep

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="configs/robustness.yaml", help="YAML sweep config")
    ap.add_argument("--out", default=None, help="run directory (default: runs/robustness-<timestamp>)")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing run directory")
    ap.add_argument("--host-devices", type=int, default=None,
                    help="XLA CPU devices to split the trials over (default: one per core; read at start-up)")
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
    host_devices.apply(sys.argv)
    main()
