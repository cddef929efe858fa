"""Which arm parameters move closed-loop accuracy most, for KMF-DQ and model_based (docs/differentiable.md).

    python experiments/sensitivity.py --trials 16 --horizon 10 --out docs/figures/sensitivity.png

For each arm (the paper arm: configs/robustness.yaml; the UR5e: configs/arms/ur5e.yaml) and controller, the
median over the trials of |∂d/∂ln p|, d the DQdist to the target after ``--horizon`` primitives and p each
link's length factor, mass and joint damping and the brake (``kmfdq.diff.sensitivity``). Prints the table,
draws the figure, and writes the numbers next to it as JSON.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from kmfdq import config
from kmfdq.diff.sensitivity import sensitivity
from kmfdq.output import plots

ARMS = {"paper3": "configs/robustness.yaml", "ur5e": "configs/arms/ur5e.yaml"}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=16)
    ap.add_argument("--horizon", type=int, default=10)
    ap.add_argument("--controllers", nargs="+", default=["kmfdq", "model_based"])
    ap.add_argument("--arms", nargs="+", default=list(ARMS), choices=list(ARMS))
    ap.add_argument("--out", default="sensitivity.png", help="the figure (not overwritten); its numbers: .json")
    a = ap.parse_args(argv)
    out = Path(a.out)
    if out.exists() or out.with_suffix(".json").exists():
        raise SystemExit(f"{out}: exists; give another --out")
    results = {}
    for arm in a.arms:
        data = config.read(ARMS[arm])
        data.setdefault("trials", {})["n"] = a.trials
        cfg = config.from_dict(config.SweepConfig, data)
        results[arm] = {}
        for name in a.controllers:
            s = sensitivity(cfg, a.horizon, name)
            results[arm][name] = s
            print(f"{arm} {name}: final DQdist median {s['final']['median_abs'][0]:.4f}")
            for key, v in s.items():
                if key != "final":
                    print(f"  {key:26s} " + " ".join(f"{x / 100:9.2e}" for x in v["median_abs"])
                          + f"   finite {np.min(v['finite']):.0%}", flush=True)
    plots.sensitivity(results, out)
    plain = {arm: {c: {k: {f: np.asarray(x).tolist() for f, x in v.items()} for k, v in s.items()}
                   for c, s in per.items()} for arm, per in results.items()}
    out.with_suffix(".json").write_text(json.dumps({"trials": a.trials, "horizon": a.horizon, "results": plain},
                                                   indent=1))
    return results


if __name__ == "__main__":
    main()
