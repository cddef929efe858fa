"""A grid from Python: the default study with σ and the surprise ratio swept. Cells that differ only in
traced settings run together, as one rollout of one compiled program."""
import kmfdq

config = {"trials": {"n": 4},
          "grid": {"axes": {"task.sigma": [0.01, 0.02], "controller.surprise_ratio": [1.0, 2.0]}}}
cells = kmfdq.grid(config, progress=False)                           # or out="runs/grid": run directories
for cell, r in cells.items():
    shared = len(r.metrics["provenance"]["rollout"])
    print(f"{cell}: {r.metrics['success_rate']:.0%} reached, rollout of {shared} cells")
