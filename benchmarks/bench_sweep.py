"""The robustness study's cost against its physics floor (issue: performance at scale).

    python benchmarks/bench_sweep.py --config configs/robustness.yaml --out runs/bench_sweep.json
    python benchmarks/bench_sweep.py --host-devices 1 ...   # one XLA CPU device (default: cores − 1, at least one)

Measures, in one process unless noted:
* compile time of the batched rollout, cold (fresh persistent cache, in a subprocess) and warm (a
  second subprocess on the same cache);
* run time of the study after compilation (best of ``--reps``), total physics steps (useful: steps of active trials;
  executed: every lane of every lane batch the study stepped, empty lanes and finished trials
  waiting for the chunk's end included), peak memory (max RSS);
* the physics floor: native ``mujoco.rollout`` with 2 threads stepping the same number of useful
  physics steps at the same timestep, with square-wave controls;
* the profile: the same rollout with decide() sending a constant torque (physics only), its
  cost per batch and primitive, and what the longest trial costs at that rate (a lower bound);
* the same controller trial by trial (a batch of 1 lane, looped over ``--loop-trials`` trials,
  each the best of ``--reps``; all 100 by default, so measured rather than extrapolated);
* the same study at ``--big`` trials (per-trial cost and peak memory).
"""

from __future__ import annotations

import sys

from kmfdq.cli import common as cli  # noqa: E402
from kmfdq._runtime import xla_flags

xla_flags.apply(sys.argv)  # before jax starts: XLA fixes the CPU device count then

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import subprocess  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from mujoco import rollout as mj_rollout  # noqa: E402

from kmfdq.sim import mjx_arm, primitives  # noqa: E402
from kmfdq._runtime import compile_cache
from kmfdq import config
from kmfdq.controllers import registry
from kmfdq.harness import results, sweep
from kmfdq.controllers.kmf_dq import Controller, Decision  # noqa: E402

COMPILE_SNIPPET = """
import json, math, sys, time
from kmfdq.sim import mjx_arm
from kmfdq._runtime import compile_cache
from kmfdq import config
from kmfdq.controllers import registry
from kmfdq.harness import family, rollout, sweep, trials
import jax, jax.numpy as jnp
compile_cache.enable({cache!r})
cfg = config.load({cfg!r})
t0 = time.perf_counter()
spec = registry.get("kmfdq")
fam = family.family(spec, cfg)
ro = sweep.programs(cfg, fam, spec)
ndev = len(jax.devices())
trials = rollout.shard(trials.sample(cfg, jnp.arange(ndev * math.ceil(cfg.trials.n / ndev))), ro.mesh)
arms = rollout.setup_of(trials, cfg.trials.budget, cfg.task.sigma, rollout.Physics.of(cfg.arm, cfg.primitive, 1),
                        [list(family.knobs(fam, cfg).values())])
targets = ro.fk(arms, trials.q_target)
carry = ro.start(arms, trials.q_start, trials.key)
t1 = time.perf_counter()
width = cfg.run.lanes
idx = rollout.shard(jnp.tile(jnp.arange(width, dtype=jnp.int32), ndev), ro.mesh)
lanes = ro.take((arms, targets, carry), idx)
jitted = lambda f: getattr(f, "jitted", f)  # a stored program's jitted function (kmfdq._runtime.stored)
jitted(ro.run_chunk).lower(*lanes).compile()
jitted(ro.put).lower(carry, idx, lanes[2]).compile()
t2 = time.perf_counter()
print(json.dumps(dict(setup_s=t1 - t0, chunk_compile_s=t2 - t1, total_s=t2 - t0)))
"""


def compile_times(cfg_path: str) -> dict:
    """Cold and warm-cache compile times, each in a fresh process on one fresh cache directory."""
    with tempfile.TemporaryDirectory() as cache:
        code = COMPILE_SNIPPET.format(cache=cache, cfg=str(cfg_path))
        out = {}
        for name in ("cold", "warm"):
            p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
            out[name] = json.loads(p.stdout.strip().splitlines()[-1])
        return out


def max_rss_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20


def timed_run(cfg, first: int = 0, controller=None, quiet: bool = False) -> tuple[float, dict]:
    t = time.perf_counter()
    r = sweep.run(cfg, first=first, controller=controller)
    dt = time.perf_counter() - t
    if not quiet:
        print(f"  {cfg.trials.n} trials from {first}: {dt:.1f} s", file=sys.stderr, flush=True)
    return dt, r


def physics_only(cfg) -> Controller:
    """The KMF-DQ controller's state and memory, but decide() sends a fixed torque and skips DQreg:
    the same rollout without the controller's own cost (the profile's physics share)."""
    ctrl = registry.get("kmfdq").build(cfg)
    no = jnp.zeros((), bool)

    def decide(state, pose, target):
        return jnp.full((3,), 0.5, pose.dtype), state._replace(exploring=no), Decision(done=no, exploring=no)

    return ctrl._replace(decide=decide)


def physics_floor(cfg, n_physics: int, threads: int = 2) -> dict:
    """Native MuJoCo stepping n_physics steps (B = trials, square-wave controls) with mujoco.rollout."""
    prim = cfg.primitive
    mj_model, _ = mjx_arm.build(cfg.arm)
    factor, _ = primitives.schedule(prim, cfg.arm.timestep)
    b = cfg.trials.n
    nstep = max(1, n_physics // b)
    rng = np.random.default_rng(0)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    data = mujoco.MjData(mj_model)
    state0 = np.zeros((b, mujoco.mj_stateSize(mj_model, spec)))
    for i in range(b):
        mujoco.mj_resetData(mj_model, data)
        data.qpos[:] = rng.uniform(-np.pi, np.pi, cfg.arm.n)
        mujoco.mj_getState(mj_model, data, state0[i], spec)
    wave = np.resize(factor, nstep)
    control = wave[None, :, None] * rng.uniform(-3, 3, (b, 1, 3))
    datas = [mujoco.MjData(mj_model) for _ in range(threads)]
    best = float("inf")
    with mj_rollout.Rollout(nthread=threads) as pool:
        for _ in range(3):
            t = time.perf_counter()
            pool.rollout(mj_model, datas, state0, control)
            best = min(best, time.perf_counter() - t)
    return dict(seconds=best, physics_steps=b * nstep, threads=threads)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default=str(ROOT / "configs" / "robustness.yaml"))
    ap.add_argument("--out", default=None, help="JSON file for the results")
    ap.add_argument("--loop-trials", type=int, default=100,
                    help="trials run one by one (all of them: measured, not extrapolated)")
    ap.add_argument("--big", type=int, default=1000, help="trials of the scaled-up study (0: skip)")
    ap.add_argument("--reps", type=int, default=2, help="timed runs of the study and of each looped trial (best kept)")
    ap.add_argument("--host-devices", type=int, default=None,
                    help="XLA CPU devices (default: one fewer than the cores, at least one)")
    ap.add_argument("--skip-compile", action="store_true", help="skip the cold/warm compile subprocesses")
    args = ap.parse_args()
    args.out = cli.out_file(args.out)  # a bad --out stops before any work

    cfg = config.load(args.config)
    compile_cache.enable()
    res: dict = dict(devices=[str(d) for d in jax.devices()], config=args.config, trials=cfg.trials.n)
    if not args.skip_compile:
        res["compile"] = compile_times(args.config)

    spp = sum(primitives.n_steps(cfg.primitive, cfg.arm.timestep))
    first_s, _ = timed_run(cfg)  # compiles (or loads from the cache) and runs
    runs = [timed_run(cfg) for _ in range(args.reps)]
    run_s, r = min(runs, key=lambda x: x[0])
    useful = int(r["steps"].sum()) * spp
    executed = int(r["lane_steps"]) * spp
    res["batched"] = dict(first_call_s=first_s, run_s=run_s, physics_steps_useful=useful,
                          physics_steps_executed=executed, max_rss_gib=max_rss_gib(),
                          success_rate=results.metrics(cfg.trials.budget, r)["success_rate"])
    # Profile: the same number of chunks with the controller's decide() replaced by a constant.
    phys = physics_only(cfg)
    h = sweep.horizon(cfg, phys)
    fixed = dataclasses.replace(cfg, trials=dataclasses.replace(cfg.trials, budget=h))
    timed_run(fixed, controller=phys)
    phys_s, rp = timed_run(fixed, controller=phys)
    phys_executed = int(rp["lane_steps"]) * spp
    width = cfg.run.lanes
    # wall time of one batch stepping one primitive on each device (every batch is full here)
    batch_primitive_s = phys_s / (int(rp["lane_steps"]) / width / len(jax.devices()))
    res["profile"] = dict(physics_only_s=phys_s, physics_only_steps_executed=phys_executed,
                          physics_share_of_run=phys_s * (executed / phys_executed) / run_s,
                          lanes=width, physics_s_per_batch_primitive=batch_primitive_s,
                          # the run cannot be shorter than its longest trial stepped at this lane width
                          longest_trial_primitives=int(r["steps"].max()),
                          longest_trial_physics_s=int(r["steps"].max()) * batch_primitive_s)
    floor = physics_floor(cfg, useful)
    res["floor"] = floor
    rate = floor["physics_steps"] / floor["seconds"]
    res["ratio_run_over_floor_useful"] = run_s / (useful / rate)
    res["ratio_run_over_floor_executed"] = run_s / (executed / rate)

    one = dataclasses.replace(cfg, trials=dataclasses.replace(cfg.trials, n=1),
                              run=dataclasses.replace(cfg.run, lanes=1))
    timed_run(one)  # compile the batch-of-1 program
    loop = [min(timed_run(one, first=i, quiet=True)[0] for _ in range(args.reps)) for i in range(args.loop_trials)]
    print(f"  {args.loop_trials} trials one by one: {sum(loop):.1f} s", file=sys.stderr, flush=True)
    res["trial_by_trial"] = dict(trials=args.loop_trials, total_s=float(np.sum(loop)), mean_s=float(np.mean(loop)),
                                 extrapolated_s=float(np.mean(loop)) * cfg.trials.n)
    res["speedup_batched_over_loop"] = res["trial_by_trial"]["extrapolated_s"] / run_s

    if args.big:
        big = dataclasses.replace(cfg, trials=dataclasses.replace(cfg.trials, n=args.big))
        big_first, _ = timed_run(big)
        big_s, rb = timed_run(big)
        res["big"] = dict(trials=args.big, first_call_s=big_first, run_s=big_s,
                          per_trial_ms=1000 * big_s / args.big, per_trial_ms_at_n=1000 * run_s / cfg.trials.n,
                          max_rss_gib=max_rss_gib(),
                          success_rate=results.metrics(big.trials.budget, rb)["success_rate"])

    print(json.dumps(res, indent=2))
    cli.write_json(args.out, res)


if __name__ == "__main__":
    cli.run(main)
