"""The jitted programs of a batched study: per-trial arms, starts, FK targets, chunks of steps.

One step, as data flows: ``decide`` on the pose seen → the primitive on the MJX arm → ``observe``
→ ``record``. The harness keeps its own bookkeeping (:class:`Stats`) beside the controller's state,
which it passes through without looking inside; what it needs to know comes back as a
:class:`~kmfdq.controller.Decision`. Joint angles appear only in the trace (for figures).
"""

from __future__ import annotations

import functools
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from kmfdq import arm, dq, primitives
from kmfdq.config import Primitive
from kmfdq.controller import Controller
from kmfdq.robot import Arm

Array = jnp.ndarray


class Stats(NamedTuple):
    """Per-trial bookkeeping of the rollout (harness side, not seen by the controller)."""

    steps: Array  # primitives executed (exploration included)
    control_steps: Array  # primitives decided by the model (Decision.exploring false)
    done_step: Array  # primitives spent when the target was reached, −1 if not yet
    done_control_step: Array
    nan: Array  # bool: the simulation or the controller produced a non-finite pose


class Carry(NamedTuple):
    data: Any  # mjx.Data
    cstate: Any  # the controller's state: any pytree, never looked into here
    pose: Array
    stats: Stats


class TraceRow(NamedTuple):
    """One primitive of a trial's trace."""

    dist: Array  # () DQdist to the target before the primitive
    tau: Array  # (n,) torque sent (zero once the trial stopped)
    pose: Array  # (8,) end-effector pose after it
    qpos: Array  # (n,) joint angles after it (figures only)


def trial_mesh(devices: int | None = None) -> Mesh:
    """A 1-D mesh over the first ``devices`` visible devices (all by default); axis "trials"."""
    return Mesh(np.array(jax.devices()[:devices]), ("trials",))


def shard(tree, mesh: Mesh):
    """Places every array's leading (trial) axis across the mesh's devices, in contiguous blocks."""
    spec = NamedSharding(mesh, P("trials"))
    return jax.tree.map(lambda x: jax.device_put(x, spec), tree)


def finished(stats: Stats, budget: int) -> Array:
    """Trials with nothing left to do: reached, failed with NaN, or out of control budget."""
    return (stats.done_step >= 0) | stats.nan | (stats.control_steps >= budget)


class Rollout(NamedTuple):
    """The jitted pieces of a batched study (all functions of arrays; trial or lane axis first).

    ``arms`` is an :class:`arm.Variation` (B, n each): the per-trial MJX models are made from it
    inside each program. Arrays of all trials are sharded over ``mesh`` in contiguous
    blocks; ``take`` and ``put`` move lanes between those and a lane batch by per-device local
    indices (see ``sweep.run``).
    """

    mesh: Mesh
    controller: Controller
    start: Callable  # (arms, q_start, keys) -> Carry at rest at q_start, fresh controller
    fk: Callable  # (arms, q) -> end-effector poses: reachable targets, harness only
    run_chunk: Callable  # (arms, targets, carry, budget) -> (carry, TraceRow (chunk, B, ...), executed)
    take: Callable  # (tree, idx) -> the lanes idx of every leaf (idx beyond a block: a repeated lane)
    put: Callable  # (tree, idx, lanes) -> tree with lanes written back (idx beyond a block: dropped)
    summary: Callable  # controller states (B, ...) -> {name: (B,)}, the controller's report
    retarget: Callable  # controller states (B, ...) -> states for a new target, memory kept


@functools.lru_cache(maxsize=16)
def make_rollout(desc: Arm, prim: Primitive, ctrl: Controller, chunk: int,
                 devices: int | None = None) -> Rollout:
    """The batched rollout of the controller ``ctrl`` on the arm: starts, FK targets, chunks of steps.

    ``run_chunk`` advances a batch of lanes by up to ``chunk`` primitives and stops early once all
    of them have finished; a trial stops (frozen, zero torque, its controller state as it was)
    once its controller holds, it produced a non-finite pose, or it spent ``budget`` control
    steps. Its trace rows after the loop stopped are the frozen values. ``executed`` (one per
    device) is the number of primitives the loop ran. Cached on its (hashable) arguments, so
    repeated runs of one config reuse the compiled code; the budget is a run-time argument.
    """
    _, base = arm.build(desc)
    one = jnp.ones((1, desc.n))
    _, in_axes = arm.instances(base, desc, arm.Variation(one, one))
    mesh = trial_mesh(devices)
    local = functools.partial(jax.shard_map, mesh=mesh, check_vma=False)

    def models(arms):
        return arm.instances(base, desc, arms)[0]

    def start_one(model, q, key):
        data = arm.reset(model, q)
        pose = arm.observe(data)
        zero = jnp.zeros((), jnp.int32)
        stats = Stats(zero, zero, zero - 1, zero - 1, jnp.zeros((), bool))
        return Carry(data, ctrl.init(key, pose), pose, stats)

    def step_one(model, target, c: Carry, budget):
        tau, decided, decision = ctrl.decide(c.cstate, c.pose, target)
        st = c.stats
        reached = decision.done & (st.done_step < 0)
        st = st._replace(done_step=jnp.where(reached, st.steps, st.done_step),
                         done_control_step=jnp.where(reached, st.control_steps, st.done_control_step))
        active = ~decision.done & ~st.nan & (st.control_steps < budget)
        data = primitives.execute(model, c.data, tau, prim, desc.timestep)
        pose = arm.observe(data)
        ok = jnp.all(jnp.isfinite(pose))
        recorded = ctrl.record(decided, c.pose, tau, pose)
        st = st._replace(
            steps=st.steps + active,
            control_steps=st.control_steps + (active & ~decision.exploring),
            nan=st.nan | (active & ~ok),
        )
        keep = active & ok
        # A frozen trial keeps its arm, pose and controller state: deciding again on the same
        # state and pose gives the same decision, whatever its neighbours in the batch do.
        out = jax.tree.map(lambda n, o: jnp.where(keep, n, o), Carry(data, recorded, pose, st),
                           Carry(c.data, c.cstate, c.pose, st))
        return out, TraceRow(dq.dist(c.pose, target), jnp.where(active, tau, 0), out.pose, out.data.qpos)

    def frozen(target, c: Carry) -> TraceRow:
        """The trace row of a trial that does not move."""
        return TraceRow(dq.dist(c.pose, target), jnp.zeros_like(c.data.ctrl), c.pose, c.data.qpos)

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

    return Rollout(mesh, ctrl, jax.jit(start), jax.jit(fk), jax.jit(run_chunk, donate_argnums=2),
                   jax.jit(take), jax.jit(put, donate_argnums=0),
                   jax.jit(jax.vmap(ctrl.summary)), jax.jit(jax.vmap(ctrl.retarget)))
