"""A grid from Python: σ and the surprise ratio swept over a quick study (4 trials of 30 primitives, a short
exploration, a small memory). Cells that differ only in traced settings run together, as one rollout of one
compiled program."""
import kmfdq

config = {"trials": {"n": 4, "budget": 30}, "controller": {"initial_explore": 4, "reexplore_max": 4, "memory": 48},
          "run": {"chunk": 8, "lanes": 8},
          "grid": {"axes": {"task.sigma": [0.01, 0.02], "controller.surprise_ratio": [1.0, 2.0]}}}
cells = kmfdq.grid(config, progress=False)                           # or out="runs/grid": run directories
for cell, r in cells.items():
    shared = len(r.metrics["provenance"]["rollout"])
    print(f"{cell}: {r.metrics['success_rate']:.0%} reached, rollout of {shared} cells")
