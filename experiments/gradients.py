"""Gradients of a study's outcome against central finite differences, in float64 (docs/differentiable.md).

    python experiments/gradients.py --config configs/robustness.yaml --controller kmfdq --trials 4 \
        --horizons 1 3 10 --out docs/figures/gradients_kmfdq.json

For each horizon and each parameter kind of ``kmfdq.diff.rollout``, the directional derivative of each
trial's final DQdist by ``jax.grad`` and by central differences (relative step ``--eps``) along one random
direction; it prints the median and largest relative gap over the trials, and how many trials have a
gradient of exactly 0 (an outcome that is piecewise constant in that parameter there).
"""

from __future__ import annotations

import argparse
import json
import time

import jax

jax.config.update("jax_enable_x64", True)  # before any array: the check is float64's

import numpy as np  # noqa: E402

from kmfdq import config  # noqa: E402
from kmfdq.diff import check, rollout  # noqa: E402


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/robustness.yaml")
    ap.add_argument("--controller", default="kmfdq")
    ap.add_argument("--trials", type=int, default=4)
    ap.add_argument("--horizons", type=int, nargs="+", default=[1, 3, 10])
    ap.add_argument("--eps", type=float, default=1e-6)
    ap.add_argument("--out", default=None, help="a JSON file for the table (not overwritten)")
    a = ap.parse_args(argv)
    data = config.read(a.config)
    data.setdefault("trials", {})["n"] = a.trials
    data.pop("controllers", None)
    cfg = config.from_dict(config.SweepConfig, data)
    table = {"config": a.config, "controller": a.controller, "trials": a.trials, "eps": a.eps, "rows": []}
    print(f"{'horizon':>7} {'parameter':28} {'median rel':>10} {'max rel':>10} {'zero':>5}  |grad| median")
    for h in a.horizons:
        t0 = time.perf_counter()
        f, params = rollout(cfg, h, a.controller)
        got = check.check(f, params, eps=a.eps)
        for key, g in got.items():
            zero = int(np.sum((g.analytic == 0) & (g.fd == 0)))
            live = ~((g.analytic == 0) & (g.fd == 0))
            med = float(np.median(g.rel[live])) if live.any() else 0.0
            top = float(np.max(g.rel[live])) if live.any() else 0.0
            size = float(np.median(np.abs(g.analytic)))
            print(f"{h:>7} {key:28} {med:10.2e} {top:10.2e} {zero:>5}  {size:.3e}")
            table["rows"].append({"horizon": h, "parameter": key, "median_rel": med, "max_rel": top,
                                  "zero_trials": zero, "median_abs_derivative": size,
                                  "analytic": g.analytic.tolist(), "fd": g.fd.tolist()})
        print(f"        (horizon {h}: {time.perf_counter() - t0:.0f} s with compiles)", flush=True)
    if a.out:
        with open(a.out, "x") as fh:
            json.dump(table, fh, indent=1)
    return table


if __name__ == "__main__":
    main()
