"""The jitted programs of a batched study: per-trial arms, starts, FK targets, chunks of steps.

One step, as data flows: ``decide`` on the pose seen → the primitive on the trial's MJX arm as its
events leave it (``kmfdq.sim.events``) → ``observe`` → the camera (``kmfdq.sim.camera``) → ``record``. The
harness keeps its own bookkeeping (:class:`Stats`) beside the controller's state, which it passes
through without looking inside; what it needs to know comes back as a
:class:`~kmfdq.controllers.contract.Decision`. Joint angles appear only in the trace (for figures).
"""

from __future__ import annotations

import functools
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from kmfdq.sim import mjx_arm, camera, events as events_, primitives
from kmfdq import config
from kmfdq.algebra import dq
from kmfdq.harness import results
from kmfdq._runtime import stored
from kmfdq.config.keys import ProgramKey
from kmfdq.controllers.contract import Controller, Family
from kmfdq.sim.settings import Primitive
from kmfdq.sim.arm import Arm

Array = jnp.ndarray


class Stats(NamedTuple):
    """Per-trial bookkeeping of the rollout (harness side, not seen by the controller)."""

    steps: Array  # primitives executed (exploration included)
    control_steps: Array  # primitives decided by the model (Decision.exploring false)
    done_step: Array  # primitives spent when the target was reached, −1 if not yet
    done_control_step: Array
    nan: Array  # bool: the simulation or the controller produced a non-finite pose
    held: Array  # bool: the controller holds (done_step ≥ 0 when the true pose is then within σ)
    explored_after: Array  # exploratory primitives sent from the trial's last event on


class Physics(NamedTuple):
    """The trials' joint damping and brake (``config.PHYSICS``; their masses are in ``Setup.var``), leading
    axis trials: what the simulator uses in place of the compiled model's own numbers."""

    damping: Array  # (B, n) N·m·s/rad, each joint's
    brake_damping: Array  # (B,) N·m·s/rad, every joint's while the brake is on

    @staticmethod
    def of(desc: Arm, prim: Primitive, b: int, dtype=None) -> "Physics":
        """The arm's and primitive's numbers for ``b`` trials."""
        dtype = dtype or jnp.zeros(()).dtype
        row = lambda v: jnp.asarray(np.tile(np.asarray(v, np.float64), (b, 1)), dtype)
        return Physics(row(desc.damping), jnp.full((b,), prim.brake_damping, dtype))


def with_physics(model, phys: Physics):
    """The model (one trial's, or a batch's with its leading axis) with the trial's joint damping."""
    return model.replace(dof_damping=jnp.asarray(phys.damping, model.dof_damping.dtype))


class Setup(NamedTuple):
    """Per-trial inputs of the programs besides the target (leading axis: trials). The settings here are
    traced values, not constants: trials with other budgets, controller settings or arm numbers share a
    program."""

    var: mjx_arm.Variation  # (B, n) each: the trial's drawn arm
    event_at: Array  # (B, E) int32: the primitive each event happens at
    obs_key: Array  # (B,) keys of the camera's noise
    budget: Array  # (B,) int32: control steps the trial may spend
    sigma: Array  # (B,) the σ a noisy camera's hold is judged by (``task.sigma``)
    knobs: Array  # (B, K) the traced settings of the controller family (``config.TRACED``), in its order
    phys: Physics  # the trial's joint damping and brake


class Carry(NamedTuple):
    data: Any  # mjx.Data
    cstate: Any  # the controller's state: any pytree, never looked into here
    pose: Array  # the true end-effector pose
    seen: Array  # the pose as the controller saw it (the camera's; ``pose`` without noise)
    stats: Stats


class TraceRow(NamedTuple):
    """One primitive of a trial's trace."""

    dist: Array  # () DQdist to the target before the primitive
    tau: Array  # (n,) torque sent (zero once the trial stopped)
    pose: Array  # (8,) end-effector pose after it
    qpos: Array  # (n,) joint angles after it (figures only)


def trial_mesh(devices: int | None = None) -> Mesh:
    """A 1-D mesh over this process's first ``devices`` devices (all by default); axis "trials"."""
    return Mesh(np.array(jax.local_devices()[:devices]), ("trials",))


def shard(tree, mesh: Mesh):
    """Places every array's leading (trial) axis across the mesh's devices, in contiguous blocks."""
    spec = NamedSharding(mesh, P("trials"))
    return jax.tree.map(lambda x: jax.device_put(x, spec), tree)


def setup_of(draws, budget, sigma, phys: Physics, knobs=None) -> Setup:
    """The Setup of drawn trials (``trials.Trials``) with a budget, σ, the physics (``Physics.of``) and the
    family's settings (K,) each (one value for all, or one per trial)."""
    b, dtype = draws.q_start.shape[0], draws.q_start.dtype
    col = lambda v, dt: jnp.broadcast_to(jnp.asarray(v, dt), (b,))
    knobs = jnp.zeros((b, 0), dtype) if knobs is None else jnp.asarray(knobs, dtype)
    knobs = jnp.broadcast_to(knobs, (b, knobs.shape[-1]))
    phys = Physics(*(jnp.broadcast_to(jnp.asarray(x, dtype), (b,) + jnp.shape(x)[1:]) for x in phys))
    return Setup(mjx_arm.Variation(draws.link_scale, draws.link_masses), draws.event_at, draws.obs_key,
                 col(budget, jnp.int32), col(sigma, dtype), knobs, phys)


def nominal_setup(desc: Arm, b: int, budget: int, dtype=None, prim: Primitive = Primitive()) -> Setup:
    """A Setup of ``b`` trials on the nominal arm with a control ``budget``, without events or camera noise,
    for a controller without traced settings (one-off runs, tests)."""
    dtype = dtype or jnp.zeros(()).dtype
    var = mjx_arm.Variation(jnp.ones((b, desc.n), dtype), jnp.asarray(np.tile(desc.link_masses, (b, 1)), dtype))
    return Setup(var, jnp.zeros((b, 0), jnp.int32), jax.random.split(jax.random.key(0), b),
                 jnp.full((b,), budget, jnp.int32), jnp.zeros((b,), dtype), jnp.zeros((b, 0), dtype),
                 Physics.of(desc, prim, b, dtype))


FK_BATCH = 16
"""Trials per call of the FK program (``Rollout.fk``): a vmapped FK rounds differently in a batch of
1,200 than of 100 (and inside a ``lax.map`` than outside), so a grid's cells, whose trials run together,
would get other targets than alone. In calls of a fixed size a trial's target does not depend on the rest."""


@jax.jit
def finished(stats: Stats, budget: int) -> Array:
    """Trials with nothing left to do: reached, failed with NaN, or out of control budget."""
    return stats.held | stats.nan | (stats.control_steps >= budget)


class Rollout(NamedTuple):
    """The jitted pieces of a batched study (all functions of arrays; trial or lane axis first).

    ``setup`` is a :class:`Setup`: the per-trial MJX models, budgets and controller settings come from it
    inside each program.
    Per-trial arrays are sharded over ``mesh`` in contiguous blocks; ``take``, ``take_into`` and ``put``
    move lanes between such a block and a lane batch by per-device local indices (see ``sweep.run``,
    which holds a study's trials in blocks of one lane batch's size, so that no program's shape depends
    on the trial count).
    """

    mesh: Mesh
    controller: Family
    start: Callable  # (setup, q_start, keys) -> Carry at rest at q_start, fresh controller
    fk: Callable  # (setup, q) -> poses of the arms after their events: reachable targets, harness only
    run_chunk: Callable  # (setup, targets, carry) -> (carry, TraceRow (chunk, B, ...), executed)
    take: Callable  # (tree, idx) -> the lanes idx of every leaf (idx beyond a block: a repeated lane)
    take_into: Callable  # (lanes, tree, idx) -> lanes, those whose idx lies within the block taken from tree
    put: Callable  # (tree, idx, lanes) -> tree with lanes written back (idx beyond a block: dropped)
    summary: Callable  # (setup, controller states (B, ...)) -> {name: (B,)}, the controller's report
    retarget: Callable  # (setup, controller states (B, ...)) -> states for a new target, memory kept
    rest: Callable  # (setup, carry) -> true poses after REST_S more seconds at the controller's holding torque


class Trial(NamedTuple):
    """One trial's pure functions on a key's arm (vmap them over a :class:`Setup`'s leading axis): the
    study's programs (``make_rollout``) and ``kmfdq.diff``'s differentiable rollouts are both made of them."""

    controller: Callable  # (setup) -> the trial's Controller, the family at its traced settings
    models: Callable  # (setup (B, ...)) -> the trials' models for a whole chunk (None with events)
    model_axes: Any  # vmap in_axes of ``models``' output
    model_at: Callable  # (setup, step) -> the trial's model at primitive ``step``, its events applied
    start: Callable  # (setup, q, key) -> Carry at rest at q, fresh controller
    step: Callable  # (model, setup, target, carry) -> (carry, TraceRow): one primitive
    frozen: Callable  # (target, carry) -> the TraceRow of a trial that does not move


def trial_programs(key: ProgramKey, family: Family) -> Trial:
    """The per-trial functions of the programs of ``key`` with the controller ``family`` (see make_rollout)."""
    desc, prim, events, obs = key.arm, key.primitive, key.events, key.observation

    def controller(s: Setup) -> Controller:
        """The trial's controller: the family at the trial's settings (integer ones stored as exact floats)."""
        exact = lambda k, v: v.astype(jnp.int32) if config.is_int(k) else v
        return family.build({k: exact(k, s.knobs[i]) for i, k in enumerate(family.knobs)})

    _, base = mjx_arm.build(desc)
    dtype = base.body_pos.dtype
    in_axes = mjx_arm.instance_axes(base).replace(dof_damping=0)  # with_physics'

    def models(setup):
        """The trials' models for a whole chunk (None with events: each step makes its own)."""
        return None if events else with_physics(mjx_arm.instances(base, desc, setup.var)[0], setup.phys)

    def model_at(s: Setup, step):
        """One trial's model at primitive ``step``, its events up to then applied."""
        change = events_.change_at(events, desc.n, s.event_at, step, dtype)
        return with_physics(mjx_arm.instance(base, desc, s.var.link_scale, s.var.link_masses, change), s.phys)

    model_axes = None if events else in_axes

    def look(s: Setup, pose, i):
        """The pose the controller sees after primitive i − 1 (i = 0: at the start)."""
        return camera.seen(obs, pose, jax.random.fold_in(s.obs_key, i))

    def start_one(s: Setup, q, key):
        data = mjx_arm.reset(model_at(s, jnp.zeros((), jnp.int32)), q)
        pose = mjx_arm.observe(data)
        seen = look(s, pose, 0)
        zero, no = jnp.zeros((), jnp.int32), jnp.zeros((), bool)
        stats = Stats(zero, zero, zero - 1, zero - 1, no, no, zero)
        return Carry(data, controller(s).init(key, seen), pose, seen, stats)

    def step_one(model, s: Setup, target, c: Carry):
        ctrl, st = controller(s), c.stats
        if events:
            model = model_at(s, st.steps)
        tau, decided, decision = ctrl.decide(c.cstate, c.seen, target)
        act = ctrl.actuation(decided) if ctrl.actuation is not None else None
        # Only a trial still running can reach its target: one out of budget (or NaN) that is stepped
        # again because its lane batch goes on must not, or its result would depend on its neighbours.
        live = ~st.nan & (st.control_steps < s.budget)
        held = decision.done & live
        reached = held if not obs.noisy else held & (dq.dist(c.pose, target) < s.sigma)
        reached = reached & (st.done_step < 0)
        st = st._replace(done_step=jnp.where(reached, st.steps, st.done_step),
                         done_control_step=jnp.where(reached, st.control_steps, st.done_control_step),
                         held=st.held | held)
        active = ~held & live
        data = primitives.execute(model, c.data, tau, prim, desc.timestep, act, s.phys.brake_damping)
        pose = mjx_arm.observe(data)
        seen = look(s, pose, st.steps + 1)
        ok = jnp.all(jnp.isfinite(pose))
        recorded = ctrl.record(decided, c.seen, tau, seen)
        if ctrl.watch is not None:  # the braked arm left at the hold, then at each probe's offset and brake
            def phase(d, x):
                h, brake = x
                d = primitives.rest(model, d, h, prim.look, prim, desc.timestep, s.phys.brake_damping * brake)
                return d, mjx_arm.observe(d)

            holds = act.hold + jnp.concatenate([jnp.zeros_like(act.probe[:1]), act.probe])
            brakes = jnp.concatenate([jnp.ones_like(act.brake[:1]), act.brake])
            data, poses = jax.lax.scan(phase, data, (holds, brakes))
            keys = jax.random.split(jax.random.fold_in(s.obs_key, st.steps + 1), poses.shape[0])
            seens = jax.vmap(lambda p, k: camera.seen(obs, p, k))(poses, keys)
            recorded = ctrl.watch(recorded, seen, seens)
            pose, seen = poses[-1], seens[-1]
            ok = ok & jnp.all(jnp.isfinite(pose))
        after = st.steps >= events_.last_at(s.event_at)
        st = st._replace(
            steps=st.steps + active,
            control_steps=st.control_steps + (active & ~decision.exploring),
            nan=st.nan | (active & ~ok),
            explored_after=st.explored_after + (active & decision.exploring & after),
        )
        keep = active & ok
        # A frozen trial keeps its arm, pose and controller state: deciding again on the same
        # state and pose gives the same decision, whatever its neighbours in the batch do.
        out = jax.tree.map(lambda n, o: jnp.where(keep, n, o), Carry(data, recorded, pose, seen, st),
                           Carry(c.data, c.cstate, c.pose, c.seen, st))
        return out, TraceRow(dq.dist(c.pose, target), jnp.where(active, tau, 0), out.pose, out.data.qpos)

    def frozen(target, c: Carry) -> TraceRow:
        """The trace row of a trial that does not move."""
        return TraceRow(dq.dist(c.pose, target), jnp.zeros_like(c.data.ctrl), c.pose, c.data.qpos)

    return Trial(controller, models, model_axes, model_at, start_one, step_one, frozen)


@functools.lru_cache(maxsize=16)
def make_rollout(key: ProgramKey, ctrl: Controller | Family) -> Rollout:
    """The batched rollout of the controller ``ctrl`` on the key's arm: starts, FK targets, chunks of steps.

    ``key`` names every setting the programs depend on as constants (``ProgramKey.of`` a study config).
    ``ctrl`` is a :class:`~kmfdq.controllers.contract.Controller`, or a
    :class:`~kmfdq.controllers.contract.Family` built per trial from the setup's ``knobs``. With the key's
    ``events`` each trial's arm changes at its events' primitives; with a noisy ``observation`` the
    controller sees the camera's poses, and a trial whose controller holds has reached its target only if
    its true pose is within the setup's ``sigma`` (without noise, holding is reaching).

    ``run_chunk`` advances a batch of lanes by up to ``key.chunk`` primitives and stops early once all
    of them have finished; a trial stops (frozen, zero torque, its controller state as it was)
    once its controller holds, it produced a non-finite pose, or it spent its budget of control
    steps. Its trace rows after the loop stopped are the frozen values. ``executed`` (one per
    device) is the number of primitives the loop ran. Cached on the key and the controller, so
    repeated runs of one config reuse the compiled code; a named family's programs are also kept on
    disk under ``key.text()`` (``kmfdq._runtime.stored``).
    """
    chunk, devices = key.chunk, key.devices
    family = ctrl if isinstance(ctrl, Family) else Family.fixed(ctrl)
    one = trial_programs(key, family)
    controller, models, model_axes, model_at = one.controller, one.models, one.model_axes, one.model_at
    start_one, step_one, frozen = one.start, one.step, one.frozen
    desc, prim = key.arm, key.primitive
    mesh = trial_mesh(devices)
    local = functools.partial(jax.shard_map, mesh=mesh, check_vma=False)

    def start(setup, q, keys):
        # One trial at a time (a scan): a trial's start is then the same in a batch of any size (a
        # vmapped MJX forward pass rounded the start pose differently in a batch of 16 than of 8 or 100).
        return local(lambda s, q, k: jax.lax.map(lambda a: start_one(*a), (s, q, k)),
                     in_specs=(P("trials"),) * 3, out_specs=P("trials"))(setup, q, keys)

    def rest(setup, carry):
        def one(s, c):
            ctrl = controller(s)
            hold = ctrl.actuation(c.cstate).hold if ctrl.actuation is not None else jnp.zeros_like(c.data.ctrl)
            return mjx_arm.observe(primitives.rest(model_at(s, c.stats.steps), c.data, hold, results.REST_S, prim,
                                               desc.timestep, s.phys.brake_damping))
        return jax.vmap(one)(setup, carry)

    def fk(setup, q):
        final = lambda s, q: mjx_arm.fk(model_at(s, jnp.asarray(events_.NEVER, jnp.int32)), q)
        return jax.vmap(final)(setup, q)

    def chunk_local(setup, targets, carry):
        step = jax.vmap(step_one, in_axes=(model_axes, 0, 0, 0))
        ms = models(setup)
        rows = jax.vmap(frozen)(targets, carry)
        buf = jax.tree.map(lambda r: jnp.zeros((chunk,) + r.shape, r.dtype), rows)

        def cond(s):
            i, c, _ = s
            return (i < chunk) & jnp.any(~finished(c.stats, setup.budget))

        def body(s):
            i, c, buf = s
            c, row = step(ms, setup, targets, c)
            return i + 1, c, jax.tree.map(lambda b, r: b.at[i].set(r), buf, row)

        i, carry, buf = jax.lax.while_loop(cond, body, (jnp.zeros((), jnp.int32), carry, buf))
        rows = jax.vmap(frozen)(targets, carry)
        after = jnp.arange(chunk) >= i
        fill = lambda b, r: jnp.where(after.reshape((chunk,) + (1,) * r.ndim), r[None], b)
        return carry, jax.tree.map(fill, buf, rows), i[None]

    def run_chunk(setup, targets, carry):
        return local(chunk_local, in_specs=(P("trials"), P("trials"), P("trials")),
                     out_specs=(P("trials"), P(None, "trials"), P("trials")))(setup, targets, carry)

    def take(tree, idx):
        return local(lambda t, i: jax.tree.map(lambda x: x.at[i].get(mode="clip"), t),
                     in_specs=(P("trials"), P("trials")), out_specs=P("trials"))(tree, idx)

    def take_into(lanes, tree, idx):
        def local_take(a, t, i):
            inside = i < jax.tree.leaves(t)[0].shape[0]
            mask = lambda x: inside.reshape(inside.shape + (1,) * (x.ndim - 1))
            return jax.tree.map(lambda y, x: jnp.where(mask(x), x.at[i].get(mode="clip"), y), a, t)
        return local(local_take, in_specs=(P("trials"),) * 3, out_specs=P("trials"))(lanes, tree, idx)

    def put(tree, idx, lanes):
        return local(lambda t, i, v: jax.tree.map(lambda x, y: x.at[i].set(y, mode="drop"), t, v),
                     in_specs=(P("trials"), P("trials"), P("trials")), out_specs=P("trials"))(tree, idx, lanes)

    summary = lambda s, c: controller(s).summary(c)
    retarget = lambda s, c: controller(s).retarget(c)
    programs = dict(start=jax.jit(start), fk=jax.jit(fk), run_chunk=jax.jit(run_chunk, donate_argnums=2),
                    take=jax.jit(take), take_into=jax.jit(take_into, donate_argnums=0),
                    put=jax.jit(put, donate_argnums=0), summary=jax.jit(jax.vmap(summary)),
                    retarget=jax.jit(jax.vmap(retarget)), rest=jax.jit(rest))
    if family.ident is not None:  # a named controller: its programs can be kept on disk (kmfdq._runtime.stored)
        store = key.text()
        donate = dict(run_chunk=lambda a: _mask(a, 2), take_into=lambda a: _mask(a, 0), put=lambda a: _mask(a, 0))
        programs = {k: stored.stored(f, k, store, donate.get(k)) for k, f in programs.items()}
    fk_program = programs["fk"]
    programs["fk"] = lambda setup, q: jnp.asarray(results.rowwise(fk_program, setup, q, rows=FK_BATCH))
    return Rollout(mesh, family, **programs)


def _mask(args: tuple, i: int) -> list[bool]:
    """Per flat leaf of ``args``: whether it belongs to argument ``i`` (donated)."""
    return [j == i for j, a in enumerate(args) for _ in jax.tree.leaves(a)]
