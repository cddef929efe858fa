"""Config → one batched rollout of many trials → metrics and arrays (Section 5).

This is the experiment harness: the only layer that knows both the simulator and the controller.
It uses joint angles to place starts and to make reachable targets by forward kinematics; the
controller only ever receives end-effector poses. Trial ``i`` draws everything from
``fold_in(key(seed), i)``, so what it draws does not depend on the batch it ran in.

Trials step in *lanes*: one jitted program advances a fixed number of trials (``run.lanes``) by a
chunk of primitives, ``vmap`` over lanes inside a ``lax.while_loop`` that stops early once every
lane has finished. Between chunks the host packs the trials still running into as few lane
batches as they fill, so finished trials cost nothing: the study costs the steps its trials
need, not its slowest trial times the number of trials, and a study of any size runs the same
compiled program (for a given lane width and device count). The trial axis is split over every
visible device (a ``jax.sharding.Mesh``); each device packs and steps its own block of trials
with ``shard_map``, with no communication between devices.
"""

from __future__ import annotations

import functools
import math
import sys
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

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


def trial_mesh(devices: int | None = None) -> Mesh:
    """A 1-D mesh over the first ``devices`` visible devices (all by default); axis "trials"."""
    return Mesh(np.array(jax.devices()[:devices]), ("trials",))


def shard(tree, mesh: Mesh):
    """Places every array's leading (trial) axis across the mesh's devices, in contiguous blocks."""
    spec = NamedSharding(mesh, P("trials"))
    return jax.tree.map(lambda x: jax.device_put(x, spec), tree)


class Rollout(NamedTuple):
    """The jitted pieces of a batched study (all functions of arrays; trial or lane axis first).

    ``arms`` is a pair (link_lengths, link_masses), each (B, 3): the per-trial MJX models are made
    from it inside each program. Arrays of all trials are sharded over ``mesh`` in contiguous
    blocks; ``take`` and ``put`` move lanes between those and a lane batch by per-device local
    indices (see ``run``).
    """

    mesh: Mesh
    start: Callable  # (arms, q_start, keys) -> Carry at rest at q_start, fresh controller
    fk: Callable  # (arms, q) -> end-effector poses: reachable targets, harness only
    run_chunk: Callable  # (arms, targets, carry, budget) -> (carry, trace, executed) of a lane batch
    take: Callable  # (tree, idx) -> the lanes idx of every leaf (idx beyond a block: a repeated lane)
    put: Callable  # (tree, idx, lanes) -> tree with lanes written back (idx beyond a block: dropped)


@functools.lru_cache(maxsize=8)
def make_rollout(arm_cfg: ArmConfig, prim_cfg: PrimitiveConfig, ctrl_cfg, chunk: int,
                 controller: Controller | None = None, devices: int | None = None) -> Rollout:
    """The batched rollout: per-trial arms, starts, FK targets, and a chunk of controller steps.

    ``run_chunk`` advances a batch of lanes by up to ``chunk`` primitives and stops early once all
    of them have finished; a trial stops (frozen, zero torque) once it reached its target, produced
    a non-finite pose, or spent ``budget`` control steps. Its trace is (dist to target before the
    step, torque sent, pose after, joint angles after) per primitive, padded with the frozen values
    after the loop stopped; the joint angles are for figures only. ``executed`` (one per device) is
    the number of primitives the loop ran. Cached on its (hashable) arguments, so repeated runs of
    one config reuse the compiled code; the budget is a run-time argument.
    """
    params = arm_params(arm_cfg)
    prim = primitive(prim_cfg)
    _, base = arm.build(params)
    ctrl = controller or kmfdq(ctrl_cfg, n_joints=3, tau_max=arm_cfg.torque_limit)
    _, in_axes = arm.instances(base, jnp.ones((1, 3)), jnp.ones((1, 3)))
    mesh = trial_mesh(devices)
    local = functools.partial(jax.shard_map, mesh=mesh, check_vma=False)

    def models(arms):
        return arm.instances(base, *arms)[0]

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
        # A frozen trial keeps its arm, pose and controller state; only the controller's hold persists.
        old = Carry(c.data, c.cstate._replace(done=decided.done), c.pose, st)
        out = jax.tree.map(lambda n, o: jnp.where(keep, n, o), new, old)
        trace = (dq.dist(c.pose, target), jnp.where(active, tau, 0), out.pose, out.data.qpos)
        return out, trace

    def frozen(target, c: Carry):
        """The trace row of a trial that does not move."""
        return (dq.dist(c.pose, target), jnp.zeros_like(c.data.ctrl), c.pose, c.data.qpos)

    def start(arms, q, keys):
        return jax.vmap(start_one, in_axes=(in_axes, 0, 0))(models(arms), q, keys)

    def fk(arms, q):
        return jax.vmap(arm.fk, in_axes=(in_axes, 0))(models(arms), q)

    def chunk_local(arms, targets, carry, budget):
        step = jax.vmap(step_one, in_axes=(in_axes, 0, 0, None))
        ms = models(arms)
        rows = jax.vmap(frozen)(targets, carry)
        buf = jax.tree.map(lambda r: jnp.zeros((chunk,) + r.shape, r.dtype), rows)

        def cond(s):
            i, c, _ = s
            return (i < chunk) & jnp.any(~finished(c.stats, budget))

        def body(s):
            i, c, buf = s
            c, row = step(ms, targets, c, budget)
            return i + 1, c, jax.tree.map(lambda b, r: b.at[i].set(r), buf, row)

        i, carry, buf = jax.lax.while_loop(cond, body, (jnp.zeros((), jnp.int32), carry, buf))
        rows = jax.vmap(frozen)(targets, carry)
        after = jnp.arange(chunk) >= i
        fill = lambda b, r: jnp.where(after.reshape((chunk,) + (1,) * r.ndim), r[None], b)
        return carry, jax.tree.map(fill, buf, rows), i[None]

    def run_chunk(arms, targets, carry, budget):
        return local(chunk_local, in_specs=(P("trials"), P("trials"), P("trials"), P()),
                     out_specs=(P("trials"), P(None, "trials"), P("trials")))(arms, targets, carry, budget)

    def take(tree, idx):
        return local(lambda t, i: jax.tree.map(lambda x: x.at[i].get(mode="clip"), t),
                     in_specs=(P("trials"), P("trials")), out_specs=P("trials"))(tree, idx)

    def put(tree, idx, lanes):
        return local(lambda t, i, v: jax.tree.map(lambda x, y: x.at[i].set(y, mode="drop"), t, v),
                     in_specs=(P("trials"), P("trials"), P("trials")), out_specs=P("trials"))(tree, idx, lanes)

    return Rollout(mesh, jax.jit(start), jax.jit(fk), jax.jit(run_chunk, donate_argnums=2),
                   jax.jit(take), jax.jit(put, donate_argnums=0))


def finished(stats: Stats, budget: int) -> Array:
    """Trials with nothing left to do: reached, failed with NaN, or out of control budget."""
    return (stats.done_step >= 0) | stats.nan | (stats.control_steps >= budget)


def run(cfg: SweepConfig, progress: Callable[[int, int, int, int], None] | None = None,
        controller: Controller | None = None, first: int = 0) -> dict:
    """Runs trials ``first … first + cfg.trials.n − 1`` as one batched rollout; per-trial numpy arrays.

    Trials are split over the devices in contiguous blocks. Every chunk, each device packs its
    trials still running into batches of ``cfg.run.lanes`` lanes (empty lanes if it has fewer) and
    each batch is stepped by the one compiled chunk program, so a trial's trajectory is
    bit-for-bit the same in every study with the same config, ``lanes`` and device count,
    whatever its trial count or the lanes the trial ran in (another device count compiles a
    partitioned program: equal up to float32 round-off). ``controller`` replaces the KMF-DQ
    controller of ``cfg.controller`` with any other :class:`~kmfdq.controller.Controller`.
    """
    n, budget, h, chunk = cfg.trials.n, cfg.trials.budget, horizon(cfg), cfg.run.chunk
    ro = make_rollout(cfg.arm, cfg.primitive, cfg.controller, chunk, controller)
    ndev = ro.mesh.devices.size
    block = math.ceil(n / ndev)  # trials per device; trial i sits on device i // block
    width = cfg.run.lanes  # per device
    trials = shard(sample_trials(cfg, first + jnp.arange(block * ndev)), ro.mesh)
    arms = (trials.link_lengths, trials.link_masses)
    targets = ro.fk(arms, trials.q_target)
    carry = ro.start(arms, trials.q_start, trials.key)
    real = np.arange(block * ndev) < n  # the rest pads the last block and never runs
    host = _Traces(n, h, block, carry)
    ran = []  # primitives each batch's loop ran, per device (kept on device: no sync per batch)
    for t in range(0, h, chunk):
        fin = np.asarray(finished(carry.stats, budget)) | ~real
        if progress:
            progress(t, h, int(fin[:n].sum()), n)
        if fin.all():
            break
        for idx in _lane_batches(~fin.reshape(ndev, block), width):
            lane_idx = shard(jnp.asarray(idx.reshape(-1)), ro.mesh)
            lane_carry, trace, steps = ro.run_chunk(*ro.take((arms, targets, carry), lane_idx), budget)
            carry = ro.put(carry, lane_idx, lane_carry)
            host.add(t, idx, trace)
            ran.append(steps)
    else:  # the horizon ran out (a trial can not outlast it: horizon() counts every primitive)
        if progress:
            progress(h, h, int(np.asarray(finished(carry.stats, budget))[:n].sum()), n)
    return _collect(trials, targets, carry, host, n, width * int(sum(np.sum(r) for r in ran)))


def _lane_batches(running: np.ndarray, width: int) -> list[np.ndarray]:
    """Per-device local indices (devices, width) of the running trials (devices, block), packed in order;
    empty lanes hold ``block`` (beyond the block: take repeats a lane, put drops it)."""
    ndev, block = running.shape
    alive = [np.flatnonzero(r) for r in running]
    batches = []
    for s in range(max(math.ceil(len(a) / width) for a in alive)):
        idx = np.full((ndev, width), block, np.int32)
        for d, a in enumerate(alive):
            part = a[s * width:(s + 1) * width]
            idx[d, :part.size] = part
        batches.append(idx)
    return batches


class _Traces:
    """Host copies of the per-trial traces (n, horizon, ...), filled chunk by chunk as lanes run.

    A trial that finished stops being stepped; its rows after its last chunk are its frozen values
    (its final distance and pose, zero torque), as if it had kept stepping.
    """

    def __init__(self, n: int, h: int, block: int, carry: Carry):
        # (dist, torque, pose, joint angles), shaped from the carry without touching its data
        rows = (((), carry.pose.dtype), (carry.data.ctrl.shape[1:], carry.data.ctrl.dtype),
                (carry.pose.shape[1:], carry.pose.dtype), (carry.data.qpos.shape[1:], carry.data.qpos.dtype))
        self.x = [np.zeros((n, h) + shape, dtype) for shape, dtype in rows]
        self.block = block  # trials per device: lane index idx of device d is trial d * block + idx
        self.until = np.zeros(n, int)  # rows filled per trial
        self.pending = []

    def add(self, t: int, idx: np.ndarray, trace) -> None:
        self.pending.append((t, idx, trace))  # kept on device until arrays(): no sync per chunk

    def arrays(self, final_dist: np.ndarray) -> list[np.ndarray]:
        n, h = self.x[0].shape[:2]
        for t, idx, trace in self.pending:
            trial = (np.arange(idx.shape[0])[:, None] * self.block + idx).reshape(-1)
            lane = np.flatnonzero((idx.reshape(-1) < self.block) & (trial < n))
            rows = min(trace[0].shape[0], h - t)
            for x, tr in zip(self.x, trace):
                x[trial[lane], t:t + rows] = np.swapaxes(np.asarray(tr)[:rows, lane], 0, 1)
            self.until[trial[lane]] = t + rows
        self.pending = []
        dist, tau, pose, qpos = self.x
        for i, u in enumerate(self.until):
            dist[i, u:], tau[i, u:], pose[i, u:], qpos[i, u:] = final_dist[i], 0, pose[i, u - 1], qpos[i, u - 1]
        return self.x


def _collect(trials, targets, carry, traces: _Traces, n, executed) -> dict:
    take = lambda x: np.asarray(x)[:n]
    st = jax.tree.map(take, carry.stats)
    pose, target = take(carry.pose), take(targets)
    pos_err, ori_err = errors(pose, target)
    reached = st.done_step >= 0
    reason = np.where(reached, 0, np.where(st.nan, 2, 1))
    final_dist = np.asarray(dq.dist(pose, target))
    dist, tau, poses, qpos = traces.arrays(final_dist)
    return dict(
        q_start=take(trials.q_start), q_target=take(trials.q_target),
        link_lengths=take(trials.link_lengths), link_masses=take(trials.link_masses),
        target=target, final_pose=pose,
        steps=st.steps, control_steps=st.control_steps,
        done_step=st.done_step, done_control_step=st.done_control_step,
        reached=reached, reason=reason,
        pos_err_m=pos_err, ori_err_rad=ori_err,
        final_dist=final_dist,
        dist_trace=dist, tau_trace=tau, pose_trace=poses, qpos_trace=qpos,
        residual=take(carry.cstate.residual),
        reexplored=take(carry.cstate.reexplored),
        lane_steps=np.asarray(executed),  # primitives stepped by all lanes, empty ones included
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
