"""The default study at GPU scale: 1,000 and 10,000 trials on one GPU, and MJX's warp implementation.

    python benchmarks/bench_gpu.py --out benchmarks/results/bench_gpu.json
    python benchmarks/bench_gpu.py --trials 1000 --lanes 1024 --quick      # one size, no warp

Where ``jax.devices("gpu")`` is empty (a CPU-only jaxlib, or no GPU) it prints one line saying so and
exits 0. On a GPU, for each trial count, in one process:

* the study through ``kmfdq.run`` (``configs/robustness.yaml``, ``run.lanes`` raised to ``--lanes``: on
  a GPU a lane batch of thousands spreads the per-step overhead, where the CPU default is 16): the first
  call's wall time and its compile share (tracing, lowering, XLA), then the wall time of a second call
  on the compiled programs;
* throughput after compile: primitives × trials per second (the trials' own primitives), env-steps
  per second (those primitives' physics steps) and the lane-steps the batches executed per second;
* peak device memory (``memory_stats()["peak_bytes_in_use"]``, the process's peak so far, where the
  backend reports it).

Then bare MJX physics for the same number of worlds, ``mjx.step`` vmapped, with each implementation
``mjx.put_model(..., impl=...)`` offers: ``jax`` and, where mujoco-mjx has it and its packages
(``warp``, ``mujoco_warp``) import, ``warp``. What is missing or fails is said in the output.
"""

from __future__ import annotations

import sys

from kmfdq.cli import common as cli
from kmfdq._runtime import xla_flags

xla_flags.apply(sys.argv)  # before jax starts (the CPU flags; a GPU backend ignores them)

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import inspect  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

NO_GPU = "bench_gpu: no GPU visible to JAX (jax.devices('gpu') is empty or this jaxlib has no CUDA): nothing measured"


def gpus() -> list:
    """The GPU devices JAX sees; none (not an error) where jaxlib has no CUDA backend."""
    import jax

    try:
        return jax.devices("gpu")
    except RuntimeError:  # "Unknown backend gpu" / no CUDA plugin
        return []


def peak_bytes(device) -> int | None:
    """The device's peak memory in use so far, where its backend reports one."""
    try:
        stats = device.memory_stats() or {}
    except Exception:  # noqa: BLE001 - a backend without memory statistics
        return None
    return stats.get("peak_bytes_in_use")


def study_at(cfg, n: int, lanes: int, device) -> dict:
    """The study at n trials through kmfdq.run: compile, wall after compile, throughput, peak memory."""
    import kmfdq
    from kmfdq.sim import primitives

    big = dataclasses.replace(cfg, trials=dataclasses.replace(cfg.trials, n=n),
                              run=dataclasses.replace(cfg.run, lanes=min(lanes, n)))
    first = kmfdq.run(big, progress=False)
    t0 = time.perf_counter()
    r = kmfdq.run(big, progress=False)
    wall = time.perf_counter() - t0
    spp = sum(primitives.n_steps(big.primitive, big.arm.timestep))
    prims = int(r.arrays["steps"].sum())
    lane_steps = int(r.arrays["lane_steps"])
    t = first.metrics["provenance"]["time"]
    out = dict(trials=n, lanes=big.run.lanes, first_call_s=first.metrics["wall_s"], compile_s=t.get("compile_s"),
               compiles=t.get("compiles"), cache_hits=t.get("cache_hits"), wall_after_compile_s=wall,
               primitive_trials_per_s=prims / wall, env_steps_per_s=prims * spp / wall,
               lane_env_steps_per_s=lane_steps * spp / wall, peak_device_bytes=peak_bytes(device),
               success_rate=r.metrics["success_rate"], steps_median=r.metrics.get("steps_median"))
    print(f"  {n} trials, lanes {big.run.lanes}: first call {out['first_call_s']:.1f} s "
          f"(compile {out['compile_s'] or 0:.1f} s), after compile {wall:.2f} s, "
          f"{out['env_steps_per_s']:.3g} env-steps/s", file=sys.stderr, flush=True)
    return out


def bare_physics(cfg, n: int, steps: int, impl: str, device) -> dict:
    """n worlds of the study's arm stepped ``steps`` times by ``mjx.step`` (vmapped) with ``impl``."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    from mujoco import mjx

    from kmfdq.sim import mjx_arm

    mj_model, _ = mjx_arm.build(cfg.arm)
    m = mjx.put_model(mj_model, device=device, impl=impl)
    d = mjx.make_data(mj_model, device=device, impl=impl)
    q = jnp.asarray(np.random.default_rng(0).uniform(-1, 1, (n, mj_model.nq)), d.qpos.dtype)
    batch = jax.vmap(lambda qi: d.replace(qpos=qi))(q)
    ctrl = jnp.full((n, mj_model.nu), 0.1, d.ctrl.dtype)
    batch = batch.replace(ctrl=ctrl)

    @jax.jit
    def run(b):
        return jax.lax.fori_loop(0, steps, lambda _, x: jax.vmap(mjx.step, in_axes=(None, 0))(m, x), b)

    t0 = time.perf_counter()
    jax.block_until_ready(run(batch))
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(run(batch))
    wall = time.perf_counter() - t0
    return dict(impl=impl, worlds=n, steps=steps, first_call_s=first, wall_after_compile_s=wall,
                env_steps_per_s=n * steps / wall, peak_device_bytes=peak_bytes(device))


def impls() -> tuple[list[str], str | None]:
    """The implementations put_model offers here (jax always), and why warp is left out (None: it is not)."""
    from mujoco import mjx

    if "impl" not in inspect.signature(mjx.put_model).parameters:
        return ["jax"], "this mujoco-mjx's put_model takes no impl (no warp implementation)"
    try:
        from mujoco.mjx._src.types import Impl
        offered = {i.value for i in Impl}
    except ImportError:
        offered = {"jax", "warp"}
    if "warp" not in offered:
        return ["jax"], f"this mujoco-mjx offers impl {sorted(offered)}, no warp"
    try:
        import mujoco_warp  # noqa: F401
        import warp  # noqa: F401
    except ImportError as e:
        return ["jax"], f"mujoco-mjx offers impl='warp' but its packages do not import ({e})"
    return ["jax", "warp"], None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default=str(ROOT / "configs" / "robustness.yaml"))
    ap.add_argument("--trials", default="1000,10000", help="trial counts, comma-separated")
    ap.add_argument("--lanes", type=int, default=2048, help="run.lanes on the GPU (capped at the trial count)")
    ap.add_argument("--physics-steps", type=int, default=1000, help="steps of the bare-physics measurement")
    ap.add_argument("--quick", action="store_true", help="the first trial count only, no bare-physics runs")
    ap.add_argument("--out", default=None, help="JSON file for the results")
    args = ap.parse_args()
    out = cli.out_file(args.out)  # a bad --out stops before any work
    devices = gpus()
    if not devices:
        print(NO_GPU)
        return 0

    import jax
    import mujoco

    from kmfdq import config
    from kmfdq._runtime import compile_cache

    counts = [int(x) for x in args.trials.split(",") if x.strip()]
    counts = counts[:1] if args.quick else counts
    cfg = config.load(args.config)
    compile_cache.enable()
    dev = devices[0]
    res: dict = dict(devices=[str(d) for d in jax.devices()], device_kind=dev.device_kind, config=args.config,
                     jax=jax.__version__, mujoco=mujoco.__version__, studies=[], physics=[])
    for n in counts:
        res["studies"].append(study_at(cfg, n, args.lanes, dev))
    if not args.quick:
        offered, why = impls()
        res["warp"] = why or "measured"
        if why:
            print(f"  warp: {why}", file=sys.stderr, flush=True)
        for impl in offered:
            for n in counts:
                try:
                    res["physics"].append(bare_physics(cfg, n, args.physics_steps, impl, dev))
                except Exception as e:  # noqa: BLE001 - say what failed and go on with the rest
                    res["physics"].append(dict(impl=impl, worlds=n, error=f"{type(e).__name__}: {e}"[:500]))
                print(f"  bare physics {impl}, {n} worlds: {res['physics'][-1]}", file=sys.stderr, flush=True)
    import json

    print(json.dumps(res, indent=2))
    cli.write_json(out, res)
    return 0


if __name__ == "__main__":
    cli.run(main)
