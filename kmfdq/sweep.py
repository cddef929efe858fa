"""Config → one batched rollout of many trials → metrics and arrays (Section 5).

This is the experiment harness: the only layer that knows both the simulator and the controller.
It uses joint angles to place starts and to make reachable targets by forward kinematics; the
controller only ever receives end-effector poses. Trial ``i`` draws everything from
``fold_in(key(seed), i)``, so what it draws does not depend on the batch it ran in (its trajectory
does only up to float32 round-off between programs compiled for different batch shapes).

All trials step together: ``vmap`` over trials inside a jitted ``lax.scan`` over a chunk of
steps; the host loop between chunks reports progress and stops once every trial has finished.
The trial axis is sharded over every visible device (``jax.sharding``).
"""

from __future__ import annotations

import functools
import math
import sys
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from kmfdq import arm, dq, primitives, quat
from kmfdq.config import ArmConfig, PrimitiveConfig, SweepConfig
from kmfdq.controller import Controller, kmfdq

Array = jnp.ndarray

# Failure reasons, as stored per trial in the arrays (index into REASONS).
REASONS = ("success", "budget", "nan")


class Trials(NamedTuple):
    """What the harness draws for each trial (leading axis: trials). Joint angles live here only."""

    q_start: Array  # (B, n)
    q_target: Array  # (B, n)
    link_lengths: Array  # (B, n)
    link_masses: Array  # (B, n)
    key: Array  # (B,) controller keys


class Stats(NamedTuple):
    """Per-trial bookkeeping of the rollout (harness side, not seen by the controller)."""

    steps: Array  # primitives executed (exploration included)
    control_steps: Array  # primitives decided by regression
    done_step: Array  # primitives spent when the target was reached, −1 if not yet
    done_control_step: Array
    nan: Array  # bool: the simulation or the controller produced a non-finite pose


class Carry(NamedTuple):
    data: object  # mjx.Data
    cstate: object  # controller State
    pose: Array
    stats: Stats


def arm_params(cfg: ArmConfig) -> arm.ArmParams:
    """The simulator's arm parameters for a config section."""
    return arm.ArmParams(link_lengths=cfg.link_lengths, link_masses=cfg.link_masses, damping=cfg.damping,
                         torque_limit=cfg.torque_limit, gravity=cfg.gravity, timestep=cfg.timestep)


def primitive(cfg: PrimitiveConfig) -> primitives.Primitive:
    return primitives.Primitive(duration=cfg.duration, brake=cfg.brake, brake_damping=cfg.brake_damping)


def horizon(cfg: SweepConfig) -> int:
    """The most primitives a trial can send: its control budget plus every exploration."""
    c = cfg.controller
    return cfg.trials.budget + c.initial_explore + c.reexplore_max


def sample_trials(cfg: SweepConfig, indices: Array, dtype=None) -> Trials:
    """Starts, targets (as joint angles), arm variations and controller keys of trials ``indices``."""
    dtype = dtype or jnp.zeros(()).dtype
    t, a = cfg.trials, cfg.arm
    seed_key = jax.random.key(cfg.seed)
    deg = lambda v: jnp.deg2rad(jnp.asarray(v, dtype))

    def one(i):
        ks = jax.random.split(jax.random.fold_in(seed_key, i), 5)
        q0 = jax.random.uniform(ks[0], (3,), dtype, deg(t.start_low_deg), deg(t.start_high_deg))
        if t.target_offset_deg is None:
            q1 = jax.random.uniform(ks[1], (3,), dtype, deg(t.target_low_deg), deg(t.target_high_deg))
        else:
            off = jax.random.uniform(ks[1], (3,), dtype, -1, 1) * deg(t.target_offset_deg)
            q1 = q0 + off
        spread = lambda k, s: 1 + s * jax.random.uniform(k, (3,), dtype, -1, 1)
        lengths = jnp.asarray(a.link_lengths, dtype) * spread(ks[2], a.link_length_spread)
        masses = jnp.asarray(a.link_masses, dtype) * spread(ks[3], a.link_mass_spread)
        return Trials(q0, q1, lengths, masses, ks[4])

    return jax.vmap(one)(indices)


def _trial_mesh() -> Mesh:
    return Mesh(np.array(jax.devices()), ("trials",))


def shard(tree, mesh: Mesh):
    """Places every array's leading (trial) axis across the mesh's devices."""
    spec = NamedSharding(mesh, PartitionSpec("trials"))
    return jax.tree.map(lambda x: jax.device_put(x, spec), tree)


class Rollout(NamedTuple):
    """The jitted pieces of a batched study (all functions of arrays; batch axis first)."""

    models: Callable  # (link_lengths, link_masses) -> per-trial MJX models
    start: Callable  # (models, q_start, keys) -> Carry at rest at q_start, fresh controller
    fk: Callable  # (models, q) -> end-effector poses: reachable targets, harness only
    run_chunk: Callable  # (models, targets, carry, budget) -> (carry, trace) after `chunk` primitives


@functools.lru_cache(maxsize=8)
def make_rollout(arm_cfg: ArmConfig, prim_cfg: PrimitiveConfig, ctrl_cfg, chunk: int,
                 controller: Controller | None = None) -> Rollout:
    """The batched rollout: per-trial arms, starts, FK targets, and a chunk of controller steps.

    ``run_chunk`` advances every trial by ``chunk`` primitives; a trial stops (frozen, zero torque)
    once it reached its target, produced a non-finite pose, or spent ``budget`` control steps.
    Cached on its (hashable) arguments, so repeated runs of one config reuse the compiled code.
    Its trace is (dist to target before the step, torque sent, pose after, joint angles after) per
    step; the joint angles are for figures only.
    """
    params = arm_params(arm_cfg)
    prim = primitive(prim_cfg)
    _, base = arm.build(params)
    ctrl = controller or kmfdq(ctrl_cfg, n_joints=3, tau_max=arm_cfg.torque_limit)
    _, in_axes = arm.instances(base, jnp.ones((1, 3)), jnp.ones((1, 3)))

    def models(lengths, masses):
        return arm.instances(base, lengths, masses)[0]

    def start_one(model, q, key):
        data = arm.reset(model, q)
        pose = arm.observe(data)
        zero = jnp.zeros((), jnp.int32)
        stats = Stats(zero, zero, zero - 1, zero - 1, jnp.zeros((), bool))
        return Carry(data, ctrl.init(key, pose), pose, stats)

    def step_one(model, target, c: Carry, budget):
        tau, decided = ctrl.decide(c.cstate, c.pose, target)
        st = c.stats
        reached = decided.done & (st.done_step < 0)
        st = st._replace(done_step=jnp.where(reached, st.steps, st.done_step),
                         done_control_step=jnp.where(reached, st.control_steps, st.done_control_step))
        active = ~decided.done & ~st.nan & (st.control_steps < budget)
        data = primitives.execute(model, c.data, tau, prim, params.timestep)
        pose = arm.observe(data)
        ok = jnp.all(jnp.isfinite(pose))
        recorded = ctrl.record(decided, c.pose, tau, pose)
        st = st._replace(
            steps=st.steps + active,
            control_steps=st.control_steps + (active & ~decided.exploring),
            nan=st.nan | (active & ~ok),
        )
        keep = active & ok
        new = Carry(data, recorded, pose, st)
        old = Carry(c.data, decided, c.pose, st)  # a frozen trial keeps its arm, pose and memory
        out = jax.tree.map(lambda n, o: jnp.where(keep, n, o), new, old)
        trace = (dq.dist(c.pose, target), jnp.where(active, tau, 0), out.pose, out.data.qpos)
        return out, trace

    def start(ms, q, keys):
        return jax.vmap(start_one, in_axes=(in_axes, 0, 0))(ms, q, keys)

    def fk(ms, q):
        return jax.vmap(arm.fk, in_axes=(in_axes, 0))(ms, q)

    def run_chunk(ms, targets, carry, budget):
        step = jax.vmap(step_one, in_axes=(in_axes, 0, 0, None))
        return jax.lax.scan(lambda c, _: step(ms, targets, c, budget), carry, None, length=chunk)

    return Rollout(jax.jit(models), jax.jit(start), jax.jit(fk), jax.jit(run_chunk, donate_argnums=2))


def finished(stats: Stats, budget: int) -> Array:
    """Trials with nothing left to do: reached, failed with NaN, or out of control budget."""
    return (stats.done_step >= 0) | stats.nan | (stats.control_steps >= budget)


def run(cfg: SweepConfig, progress: Callable[[int, int, int, int], None] | None = None,
        controller: Controller | None = None, first: int = 0) -> dict:
    """Runs trials ``first … first + cfg.trials.n − 1`` as one batched rollout; per-trial numpy arrays.

    ``controller`` replaces the KMF-DQ controller of ``cfg.controller`` with any other
    :class:`~kmfdq.controller.Controller` (same init/decide/record shape).
    """
    n, budget, h = cfg.trials.n, cfg.trials.budget, horizon(cfg)
    mesh = _trial_mesh()
    padded = mesh.devices.size * math.ceil(n / mesh.devices.size)  # trial i is trial i whatever the padding
    trials = shard(sample_trials(cfg, first + jnp.arange(padded)), mesh)
    ro = make_rollout(cfg.arm, cfg.primitive, cfg.controller, cfg.run.chunk, controller)
    models = ro.models(trials.link_lengths, trials.link_masses)
    targets = ro.fk(models, trials.q_target)
    carry = ro.start(models, trials.q_start, trials.key)
    traces, steps = [], 0
    while steps < h:
        carry, trace = ro.run_chunk(models, targets, carry, budget)
        traces.append(trace)
        steps += cfg.run.chunk
        fin = np.asarray(finished(carry.stats, budget))[:n]
        if progress:
            progress(min(steps, h), h, int(fin.sum()), n)
        if fin.all():
            break
    return _collect(trials, targets, carry, traces, n, h)


def _collect(trials, targets, carry, traces, n, h) -> dict:
    take = lambda x: np.asarray(x)[:n]
    st = jax.tree.map(take, carry.stats)
    pose, target = take(carry.pose), take(targets)
    pos_err, ori_err = errors(pose, target)
    reached = st.done_step >= 0
    reason = np.where(reached, 0, np.where(st.nan, 2, 1))
    # (steps, B, ...) chunks → (B, h, ...): cut to the horizon, and if the run stopped early (every
    # trial finished, so frozen), padded with the frozen values and zero torque.
    def full(j):
        x = np.concatenate([take(np.swapaxes(t[j], 0, 1)) for t in traces], axis=1)[:, :h]
        pad = [(0, 0), (0, h - x.shape[1])] + [(0, 0)] * (x.ndim - 2)
        return np.pad(x, pad, mode="constant" if j == 1 else "edge")

    dist, tau, poses, qpos = (full(j) for j in range(4))
    return dict(
        q_start=take(trials.q_start), q_target=take(trials.q_target),
        link_lengths=take(trials.link_lengths), link_masses=take(trials.link_masses),
        target=target, final_pose=pose,
        steps=st.steps, control_steps=st.control_steps,
        done_step=st.done_step, done_control_step=st.done_control_step,
        reached=reached, reason=reason,
        pos_err_m=pos_err, ori_err_rad=ori_err,
        final_dist=np.asarray(dq.dist(pose, target)),
        dist_trace=dist, tau_trace=tau, pose_trace=poses, qpos_trace=qpos,
        residual=take(carry.cstate.residual),
        reexplored=take(carry.cstate.reexplored),
    )


def errors(pose: Array, target: Array) -> tuple[np.ndarray, np.ndarray]:
    """Final position error (m) and orientation error (rad) between poses."""
    pos = np.linalg.norm(np.asarray(dq.translation(pose) - dq.translation(target)), axis=-1)
    ori = np.asarray(quat.angle(quat.mul(quat.conj(dq.rotation(pose)), dq.rotation(target))))
    return pos, ori


def metrics(cfg: SweepConfig, r: dict) -> dict:
    """Summary metrics of a run (success counts every primitive; the *_control_steps one only control)."""
    budget = cfg.trials.budget
    ok = r["reached"] & (r["done_step"] <= budget)
    ok_ctrl = r["reached"] & (r["done_control_step"] <= budget)
    steps = r["done_step"][ok]
    med = lambda x: float(np.median(x)) if x.size else None
    p90 = lambda x: float(np.percentile(x, 90)) if x.size else None
    failures = {name: int(np.sum(r["reason"] == i)) for i, name in enumerate(REASONS) if i > 0}
    # Reached, but only after spending more than the budget on primitives (exploration included).
    failures["over_budget_with_exploration"] = int(np.sum(r["reached"] & ~ok))
    return dict(
        trials=int(r["reached"].size),
        budget=budget,
        success_rate=float(ok.mean()),
        success_rate_control_steps=float(ok_ctrl.mean()),
        steps_median=med(steps),
        steps_p90=p90(steps),
        control_steps_median=med(r["done_control_step"][ok_ctrl]),
        pos_err_mm_median=med(1000 * r["pos_err_m"][ok]),
        ori_err_deg_median=med(np.rad2deg(r["ori_err_rad"][ok])),
        pos_err_mm_max=float(np.max(1000 * r["pos_err_m"][ok])) if ok.any() else None,
        ori_err_deg_max=float(np.rad2deg(np.max(r["ori_err_rad"][ok]))) if ok.any() else None,
        reexplored_mean=float(np.mean(r["reexplored"])),
        failures=failures,
    )


def print_progress(steps: int, horizon: int, done: int, n: int) -> None:
    """A one-line progress bar on stderr: primitives stepped and trials finished."""
    width = 30
    fill = int(width * steps / horizon)
    sys.stderr.write(f"\r[{'#' * fill}{'.' * (width - fill)}] step {steps}/{horizon}  trials finished {done}/{n}")
    if steps >= horizon or done == n:
        sys.stderr.write("\n")
    sys.stderr.flush()


def table(m: dict) -> str:
    """The summary table printed after a sweep."""
    fmt = lambda v, spec: "—" if v is None else format(v, spec)
    rows = [
        ("trials", str(m["trials"])),
        ("budget (primitives)", str(m["budget"])),
        ("success_rate", fmt(100 * m["success_rate"], ".1f") + " %"),
        ("success_rate_control_steps", fmt(100 * m["success_rate_control_steps"], ".1f") + " %"),
        ("steps_median / p90", f"{fmt(m['steps_median'], '.1f')} / {fmt(m['steps_p90'], '.1f')}"),
        ("pos_err_mm_median (max)", f"{fmt(m['pos_err_mm_median'], '.3f')} ({fmt(m['pos_err_mm_max'], '.3f')})"),
        ("ori_err_deg_median (max)", f"{fmt(m['ori_err_deg_median'], '.4f')} ({fmt(m['ori_err_deg_max'], '.4f')})"),
        ("re-explorations per trial", fmt(m["reexplored_mean"], ".2f")),
        ("failures", ", ".join(f"{k} {v}" for k, v in m["failures"].items())),
    ]
    w = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{w}}  {v}" for k, v in rows)


def device_count() -> int:
    """Devices the trial axis is sharded over."""
    return len(jax.devices())
