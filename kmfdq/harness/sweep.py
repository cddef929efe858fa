"""A study: trials → one lane-packed, batched rollout → per-trial arrays (Section 5).

This is the experiment harness loop, the only layer that knows both the simulator and the
controller (through :mod:`kmfdq.harness.rollout`'s programs). Trials step in *lanes*: one jitted program
advances a fixed number of trials (``run.lanes``) by a chunk of primitives and stops early once
every lane has finished. Between chunks the host packs the trials still running into as few lane
batches as they fill, so finished trials cost nothing: the study costs the steps its trials need,
not its slowest trial times the number of trials, and a study of any size runs the same compiled
program (for a given lane width and device count). The trial axis is split over every visible
device; each device packs and steps its own block of trials, with no communication between devices.
On the devices the trials are held in blocks of one lane batch each, so no program has the shape of
the whole study: a grid's cells together compile nothing a single cell did not.
"""

from __future__ import annotations

import functools
import math
import time
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from kmfdq._runtime import memory
from kmfdq.errors import ResourceError
from kmfdq.sim import mjx_arm, events
from kmfdq.config import SweepConfig
from kmfdq.config.keys import ProgramKey
from kmfdq.controllers import registry
from kmfdq.controllers.contract import Controller, Family
from kmfdq.controllers.registry import Registered
from kmfdq.harness import checkpoint, family, prefetch, results, rollout, trials
from kmfdq.harness.rollout import TraceRow


def horizon(cfg: SweepConfig, controller: Controller) -> int:
    """The most primitives a trial can send: its control budget plus every exploration."""
    return cfg.trials.budget + controller.explore_max


FIXED_BYTES = 2 << 30
"""What a study holds whatever its size (JAX, MJX, XLA compiling its programs), with room; docs/performance.md."""

PER_KEPT = 6.0
"""Peak bytes per byte of a trial's kept arrays: what the law in docs/performance.md measured (about 4: the
draws, setups, the carry's copies while a chunk's lanes are put back, the results), times a margin of 1.5."""


def memory_needed(cells: list[SweepConfig], controllers: list[Controller]) -> int:
    """Bytes the studies ``cells`` (one, or a grid's group run side by side) would hold at their peak, from their
    configs: ``FIXED_BYTES`` plus, per trial, ``PER_KEPT`` × the arrays the sweep keeps of it.

    Those are its traces on the host (horizon × (1 + 2 joints + 8) floats, :class:`Traces`) and its carry on
    the device: MJX data (a serial arm's, by its joints), the controller's state (its ``init``'s shapes,
    traced without compiling: KMF-DQ's memory × (16 + joints) floats), the poses and stats. A per-trial
    bound: the trace grows with the budget (the horizon), the state with ``controller.memory``."""
    itemsize = jnp.zeros(()).dtype.itemsize
    total = 0
    for cfg, ctrl in zip(cells, controllers):
        pose = jax.ShapeDtypeStruct((8,), jnp.zeros(()).dtype)
        state = jax.eval_shape(lambda p, c=ctrl: c.init(jax.random.key(0), p), pose)
        state_bytes = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(state))
        n = cfg.arm.n
        trace = horizon(cfg, ctrl) * (1 + 2 * n + 8) * itemsize
        mjx_data = (256 + 128 * n + 16 * n * n) * itemsize  # paper3, float32: 2,132 B measured
        total += cfg.trials.n * (trace + mjx_data + state_bytes + 32 * itemsize)
    return int(FIXED_BYTES + PER_KEPT * total)


def check_memory(cells: list[SweepConfig], controller: Registered | Controller | None = None) -> None:
    """Refuses (``ResourceError``, one line) studies whose :func:`memory_needed` exceeds the memory available,
    before any heavy work: a study sized past the machine would otherwise be killed by the kernel midway."""
    controller = registry.resolve(controller)
    built = [controller.build(c) if isinstance(controller, Registered) else controller for c in cells]
    need, have = memory_needed(cells, built), memory.available()
    if have is not None and need > have:
        n = sum(c.trials.n for c in cells)
        raise ResourceError(f"trials.n: {n:,} trials would need about {memory.gib(need)} of memory, and "
                            f"{memory.gib(have)} is available; run fewer trials")


def programs(cfg: SweepConfig, controller: Controller | Family, spec: Registered | None = None) -> rollout.Rollout:
    """The jitted programs of a study of ``controller`` (cached: studies alike in these settings share them).

    They are built on the study's :class:`~kmfdq.config.keys.ProgramKey` (of the registered ``spec``, if
    any): its arm's numbers, the brake and the events' primitives reach them per trial
    (``rollout.Setup``), so only the settings that shape them count."""
    return rollout.make_rollout(ProgramKey.of(cfg, spec), controller)


def run(cfg: SweepConfig, progress: Callable[[int, int, int, int], None] | None = None,
        controller: Registered | Controller | None = None, first: int = 0, saver: "Saver | None" = None) -> dict:
    """Runs trials ``first … first + cfg.trials.n − 1`` as one batched rollout; per-trial numpy arrays.

    ``controller`` is a registered controller (``registry.resolve``; None: KMF-DQ), whose numeric settings
    the programs take as traced values (``harness.family``), or any
    :class:`~kmfdq.controllers.contract.Controller`. Trials are split over the devices in contiguous blocks.
    Every chunk, each device packs its trials still running into batches of ``cfg.run.lanes`` lanes (empty
    lanes if it has fewer) and each batch is stepped by the one compiled chunk program, so a study with
    the same config, ``lanes`` and device count gives the same arrays on every run. A trial's trajectory
    can still differ at float32 round-off with the lane positions packing gives it (docs/reproducibility.md);
    another device count compiles a partitioned program, equal up to round-off too.
    ``progress(step, horizon, finished, n)`` is called between chunks. With a ``saver`` the state between
    chunks goes to disk now and then (:class:`Saver`), and a run resumed from it continues where it stopped.
    """
    return _run([cfg], registry.resolve(controller), progress, first, saver)[0]


def run_cells(cells: list[SweepConfig], controller: Registered | Controller | None = None,
              progress: Callable[[int, int, int, int], None] | None = None) -> list[dict]:
    """Runs several studies that share their programs (equal :class:`~kmfdq.config.keys.ProgramKey`) as one rollout.

    Their trials sit side by side in the same lane batches, each with its own traced settings, budget,
    seed and trial count. Each study's draws, starts and targets are those :func:`run` gives it alone;
    its trajectories are too up to float32 round-off, which the lane positions packing gives a trial can
    move (docs/reproducibility.md). ``lane_steps`` is the rollout's, shared.
    """
    controller = registry.resolve(controller)
    if len({ProgramKey.of(c, controller) for c in cells}) > 1:
        raise ValueError("run_cells: the studies differ in settings that shape the compiled programs")
    return _run(list(cells), controller, progress, 0, None)


def _run(cells: list[SweepConfig], controller: Registered | Controller, progress, first: int,
         saver: "Saver | None") -> list[dict]:
    cfg = cells[0]  # the programs' settings (every cell's but the traced ones)
    if isinstance(controller, Registered):
        spec = controller
        loading = prefetch.start(cfg, spec)  # loaded in the background while the host draws the trials
        fam = family.family(spec, cfg)
        fixed = [spec.build(c) for c in cells]  # for the horizon: explore_max is a number
        values = [family.knobs(fam, c) for c in cells]
    else:
        spec, fam, fixed, values, loading = None, controller, [controller] * len(cells), [{}] * len(cells), set()
    sizes, horizons = [c.trials.n for c in cells], [horizon(c, k) for c, k in zip(cells, fixed)]
    n, h, chunk = sum(sizes), max(horizons), cfg.run.chunk
    ro = programs(cfg, fam, spec)
    ndev = ro.mesh.devices.size
    block = math.ceil(n / ndev)  # trials per device; trial i sits on device i // block
    width = cfg.run.lanes  # per device
    padded = sizes[:-1] + [sizes[-1] + block * ndev - n]  # the last cell's trials pad the last block
    dtype = jnp.zeros(()).dtype
    draws = [trials.sample(c, np.arange(first, first + m)) for c, m in zip(cells, padded)]
    impl = jax.random.key_impl(draws[0].key)
    draws = jax.tree.map(lambda *x: np.concatenate([_raw(v) for v in x]), *draws)  # on the host, keys as data
    column = lambda per_cell, dt: np.repeat(np.asarray(per_cell), padded, axis=0).astype(dt)  # cell → trials
    names = fam.knobs if isinstance(fam, Family) else ()
    knobs = column(np.asarray([[v[k] for k in names] for v in values], np.float64).reshape(len(cells), len(names)),
                   dtype)
    phys = rollout.Physics(column([c.arm.damping for c in cells], dtype),
                           column([c.primitive.brake_damping for c in cells], dtype))
    setup = rollout.Setup(mjx_arm.Variation(draws.link_scale, draws.link_masses), draws.event_at, draws.obs_key,
                          column([c.trials.budget for c in cells], np.int32),
                          column([c.task.sigma for c in cells], dtype), knobs, phys)
    # The device holds the trials in blocks of one lane batch (``width`` trials per device): every program
    # then has the shapes of a block, whatever the trial count, so a grid's cells together, or a study of
    # another size, compile nothing a 100-trial study did not.
    rows = [np.arange(ndev)[:, None] * block + np.minimum(np.arange(b, b + width), block - 1)
            for b in range(0, block, width)]  # a device's rows past its last trial repeat it
    keys = lambda raw: jax.random.wrap_key_data(jnp.asarray(raw), impl=impl)
    cold = "run_chunk" not in loading
    setups, targets, carries = [], [], []  # per block
    for i, r in enumerate(rows):
        at = lambda x: x[r.reshape(-1)]
        s = jax.tree.map(lambda x: jnp.asarray(at(x)), setup._replace(obs_key=None))
        s = s._replace(obs_key=keys(at(setup.obs_key)))
        q_start, key = jnp.asarray(at(draws.q_start)), keys(at(draws.key))
        if i == 0 and cold:  # XLA compiles the chunk program in the background while FK and the starts run
            prefetch.chunk_ahead(ro, s, q_start, key, width * ndev)
        # FK on one device, then shard: a trial's target pose does not depend on the device count
        s, goal, q_start, key = rollout.shard((s, ro.fk(s, jnp.asarray(at(draws.q_target))), q_start, key), ro.mesh)
        setups.append(s)
        targets.append(goal)
        carries.append(ro.start(s, q_start, key))
    block_of = lambda b: (setups[b], targets[b], carries[b])
    if cold:  # and this thread the loop's other programs while that compile goes on
        prefetch.loop_ahead(ro, block_of(0), width * ndev)
    unblock = functools.partial(_unblock, ndev=ndev, block=block)
    first_n = lambda tree: jax.tree.map(lambda x: x[:n], tree)
    real = np.arange(block * ndev) < n  # the rest pads the last block and never runs
    host = Traces(n, h, block, carries[0])
    ran = []  # primitives each batch's loop ran, per device (kept on device: no sync per batch)
    t0, lane_steps0 = 0, 0
    if saver is not None and saver.resumed is not None:
        t0, carries, lane_steps0 = saver.resume(carries, host)
    finished = lambda: unblock([rollout.finished(c.stats, s.budget) for s, c in zip(setups, carries)])
    # Summed on the host: a jax sum over the devices' counts is an all-reduce, and with as many CPU devices
    # as XLA's pool threads several in flight can take every thread while waiting for the other device
    # (XLA aborts the process after 40 s with a SIGABRT; docs/performance.md).
    lane_steps = lambda: lane_steps0 + width * int(sum(np.asarray(r).sum() for r in ran))
    for t in range(t0, h, chunk):
        fin = finished() | ~real
        if progress:
            progress(t, h, int(fin[:n].sum()), n)
        if fin.all():
            break
        if saver is not None and t > t0:
            saver.maybe_save(t, carries, host, lane_steps)
        for idx in lane_batches(~fin.reshape(ndev, block), width):
            # an empty lane (idx = block) repeats the device's last trial, as a take from one block does
            which, j = np.divmod(np.minimum(idx, block - 1), width)
            used = np.unique(which)
            sel = lambda b, keep: rollout.shard(jnp.asarray(np.where(keep & (which == b), j, width).reshape(-1)),
                                                ro.mesh)
            lanes = ro.take(block_of(used[0]), sel(used[0], True))
            for b in used[1:]:
                lanes = ro.take_into(lanes, block_of(b), sel(b, True))
            lane_carry, trace, steps = ro.run_chunk(*lanes)
            for b in used:
                carries[b] = ro.put(carries[b], sel(b, idx < block), lane_carry)
            host.add(t, idx, trace)
            ran.append(steps)
    else:  # the horizon ran out (a trial can not outlast it: horizon() counts every primitive)
        if progress:
            progress(h, h, int(finished()[:n].sum()), n)
    pose, target = first_n(unblock([c.pose for c in carries])), first_n(unblock(targets))
    final_dist = results.distances(pose, target)  # op by op: jitted, dq.dist rounds the errors otherwise
    # Under gravity a reached pose must hold: the arm left a while longer at the controller's holding torque.
    rested = first_n(unblock([ro.rest(s, c) for s, c in zip(setups, carries)])) if cfg.arm.gravity else None
    after = results.rowwise(lambda at: _after(cfg.events, cfg.arm.n, at, pose.dtype), draws.event_at[:n])
    summary = first_n(unblock([ro.summary(s, c.cstate) for s, c in zip(setups, carries)]))
    r = results.collect(first_n(draws._replace(key=None, obs_key=None)), target,
                        first_n(unblock([c.stats for c in carries])), pose, final_dist, host.fill(final_dist),
                        summary, lane_steps(), after, rested)
    return results.split(r, sizes, horizons)


def _raw(x) -> np.ndarray:
    """A host copy of an array (of typed PRNG keys: their key data)."""
    return np.asarray(jax.random.key_data(x) if jnp.issubdtype(x.dtype, jax.dtypes.prng_key) else x)


def _unblock(parts, ndev: int, block: int):
    """Per-trial arrays (ndev · block, ...) in trial order, on the host, from the same leaves of each block."""
    def join(*xs):
        x = np.stack([np.asarray(v).reshape((ndev, -1) + v.shape[1:]) for v in xs], axis=1)
        return x.reshape((ndev, -1) + x.shape[3:])[:, :block].reshape((ndev * block,) + x.shape[3:])
    return jax.tree.map(join, *parts)


@functools.partial(jax.jit, static_argnums=(0, 1, 3))
def _after(evs, n_joints: int, event_at, dtype):
    """Each trial's arm change after its last event."""
    return jax.vmap(lambda at: events.change_at(evs, n_joints, at, events.NEVER, dtype))(event_at)


def lane_batches(running: np.ndarray, width: int) -> list[np.ndarray]:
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


class Traces:
    """Host copies of the per-trial traces (n, horizon, ...), filled chunk by chunk as lanes run.

    A trial that finished stops being stepped; its rows after its last chunk are its frozen values
    (its final distance and pose, zero torque), as if it had kept stepping.
    """

    def __init__(self, n: int, h: int, block: int, carry: rollout.Carry):
        # shaped from the carry without touching its data
        rows = TraceRow(((), carry.pose.dtype), (carry.data.ctrl.shape[1:], carry.data.ctrl.dtype),
                        (carry.pose.shape[1:], carry.pose.dtype), (carry.data.qpos.shape[1:], carry.data.qpos.dtype))
        self.x = TraceRow(*(np.zeros((n, h) + shape, dtype) for shape, dtype in rows))
        self.block = block  # trials per device: lane index idx of device d is trial d * block + idx
        self.until = np.zeros(n, int)  # rows filled per trial
        self.pending = []

    def add(self, t: int, idx: np.ndarray, trace: TraceRow) -> None:
        self.pending.append((t, idx, trace))  # kept on device until fill(): no sync per chunk

    def flush(self) -> None:
        """Writes every pending chunk into the host arrays (a sync with the devices)."""
        n, h = self.x.dist.shape
        for t, idx, trace in self.pending:
            trial = (np.arange(idx.shape[0])[:, None] * self.block + idx).reshape(-1)
            lane = np.flatnonzero((idx.reshape(-1) < self.block) & (trial < n))
            rows = min(trace.dist.shape[0], h - t)
            for x, tr in zip(self.x, trace):
                x[trial[lane], t:t + rows] = np.swapaxes(np.asarray(tr)[:rows, lane], 0, 1)
            self.until[trial[lane]] = t + rows
        self.pending = []

    def state(self) -> dict[str, np.ndarray]:
        """The filled rows so far, as arrays (for a checkpoint)."""
        self.flush()
        return {**self.x._asdict(), "until": self.until}

    def set_state(self, arrays: dict[str, np.ndarray]) -> None:
        """Takes back what ``state`` gave (a resumed run)."""
        self.x = TraceRow(*(np.array(arrays[k]) for k in TraceRow._fields))
        self.until = np.array(arrays["until"])
        self.pending = []

    def fill(self, final_dist: np.ndarray) -> TraceRow:
        """The traces (n, horizon, ...) with every pending chunk written and the frozen rows after each trial's end."""
        self.flush()
        x = self.x
        for i, u in enumerate(self.until):
            x.dist[i, u:], x.tau[i, u:], x.pose[i, u:], x.qpos[i, u:] = (final_dist[i], 0, x.pose[i, u - 1],
                                                                          x.qpos[i, u - 1])
        return x


class Saver:
    """Writes the sweep's state to a run directory's checkpoint between chunks, at most every ``every_s``
    seconds, and once more when ``stop`` is set (by a SIGINT handler), then raises :class:`Interrupted`;
    with ``resume``, the run starts from that checkpoint.

    ``meta`` (``checkpoint.meta``: the config, controller and device count) is stored with the state;
    a resumed run must present the same.
    """

    def __init__(self, path, meta: dict, every_s: float, resume: bool = False):
        self.path, self.meta, self.every_s = path, meta, every_s
        self.last = time.monotonic()
        self.stop = False
        self.resumed = None
        if resume:
            self.resumed = checkpoint.load(path)
            checkpoint.check_matches(self.resumed["meta"], meta)

    def resume(self, carry, host: "Traces"):
        """(primitive index, carry, lane-steps so far) of the checkpoint; the host traces take its rows."""
        r = self.resumed
        host.set_state(r["traces"])
        return r["meta"]["t"], checkpoint.restore(carry, r["carry"]), r["meta"]["lane_steps"]

    def maybe_save(self, t: int, carry, host: "Traces", lane_steps: Callable[[], int]) -> None:
        if self.stop or time.monotonic() - self.last >= self.every_s:
            checkpoint.save(self.path, t, carry, host.state(), lane_steps(), {"run": self.meta})
            self.last = time.monotonic()
        if self.stop:
            raise Interrupted(self.path, t)


class Interrupted(KeyboardInterrupt):
    """A run stopped on request after writing its checkpoint at primitive ``t``."""

    def __init__(self, path, t: int):
        super().__init__(f"stopped at primitive {t}; checkpoint {path}")
        self.path, self.t = path, t


def device_count() -> int:
    """Devices the trial axis is sharded over (this process's)."""
    return len(jax.local_devices())
