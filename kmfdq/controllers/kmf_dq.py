"""The KMF-DQ controller (Section 4, Fig. 1) as one value of the controller contract.

A model-free controller sees only end-effector poses (unit dual quaternions), the target and its own
state: this module imports the DQ algebra and the regression and nothing of the simulator — the import
graph is the proof (``tests/test_layers.py``). ``kmfdq(cfg, n_joints, tau_max, task)`` builds KMF-DQ;
``kmf_linear`` is the same controller with an ordinary least-squares local model in place of DQLC/DQreg
(the "why dual quaternions?" ablation). Under gravity (``holding: learned``) KMF-DQ also learns a holding
torque from how the braked arm creeps after each primitive, still from poses alone, and tells the harness
through ``actuation``.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from kmfdq.algebra import dq, quat
from kmfdq.algebra.regression import dqreg, lstsq, tangent
from kmfdq.controllers import friction as fr
from kmfdq.controllers.contract import Actuation, Controller, Decision
from kmfdq.controllers.settings import ControllerConfig, RegressionConfig, TaskConfig
from kmfdq.controllers.task import hold, looked

Array = jnp.ndarray


class Memory(NamedTuple):
    """Observations: the pose each primitive started from, the displacement it caused
    (``dq.rel``, eq. 9) and the primitive's torque magnitudes (eq. 19). A ring buffer."""

    start: Array  # (M, 8)
    disp: Array  # (M, 8)
    prim: Array  # (M, n)
    count: Array  # () int32, entries ever written


class Holding(NamedTuple):
    """The learned holding torque (``holding: learned``) and the drift matrix it is corrected through."""

    hold: Array  # (n,) the holding torque
    drift: Array  # (6, n) creep over one look phase per N·m of hold error, a column per joint
    measured: Array  # (n,) bool: the column has been probed
    column: Array  # () int32: the first joint the next primitive's look probes


class Friction(NamedTuple):
    """The learned dead band (``friction: learned``, :mod:`kmfdq.controllers.friction`)."""

    band: Array  # (n,) b̂: each joint's offset added to the waves
    floor: Array  # (n,) the least the dead band can be: exploratory waves that moved nothing
    sent: Array  # (M, n) the torques sent, beside memory's effective ones (re-read when b̂ changes)


class State(NamedTuple):
    """Everything the controller knows: its memory, counters, phase and RNG key."""

    memory: Memory
    explore_left: Array  # () int32, exploratory primitives still to send
    reexplored: Array  # () int32, re-exploration primitives granted so far
    exploring: Array  # () bool, the last decided primitive was exploratory
    anticipated: Array  # (8,) the model's predicted displacement lc(Ψ, w) of the last primitive
    residual: Array  # () DQreg residual of the last control step
    done: Array  # () bool, dist(pose, target) < σ was seen ``confirm`` times in a row: hold
    key: Array
    within: Array  # () int32, looks in a row within σ of the target (this one included)
    fresh_from: Array  # () int32, entries written before this one are stale (``forget: surprise``)
    scale: Array  # () exploratory torques' fraction of each joint's limit (adapted: ``explore_size``)
    log_gain: Array  # () sum over explorations of log(DQdist moved / rms torque fraction sent)
    gains: Array  # () int32, explorations in log_gain
    holding: Holding | None = None  # ``holding: learned`` only
    friction: Friction | None = None  # ``friction: learned`` only


def subgoal(pose: Array, target: Array, step_cap: float, final_cap: float = 0.0) -> Array:
    """The intermediate target: ScLERP from pose toward target (eq. 8), at most ``step_cap`` away.

    With ``final_cap`` > 0 the approach ends in a short step: from within ``step_cap + final_cap``
    of the target the sub-goal stops ``final_cap`` short of it, so the last step, whose error is a
    fraction of its length, starts at most ``final_cap`` away.
    """
    d = dq.dist(pose, target)
    step = jnp.minimum(step_cap, jnp.maximum(final_cap, d - final_cap))
    t = jnp.minimum(1.0, step / jnp.maximum(d, step))
    return dq.sclerp(pose, target, t)


RMS_UNIFORM = 1 / np.sqrt(3)
"""The rms of a uniform draw in [-1, 1]: an exploratory primitive's rms torque fraction per unit scale."""

STALE = 1e3
"""Added to a stale entry's distance (DQdist is a few units at most): stale entries rank after every fresh one."""


def written_at(memory: Memory) -> Array:
    """The write index (0, 1, …) of the entry in each slot of the ring (M,); slots never written: < 0."""
    m = memory.start.shape[0]
    j = jnp.arange(m)
    return j + m * jnp.floor_divide(memory.count - 1 - j, m)


def nearest(memory: Memory, pose: Array, k: int, fresh_from: Array | int = 0) -> Array:
    """Indices of the k entries whose start pose is nearest (DQdist) to ``pose``; entries written before
    ``fresh_from`` are stale: chosen only when fewer than k fresh ones exist."""
    at = written_at(memory)
    d = jnp.where(at >= 0, dq.dist(memory.start, pose), jnp.inf)
    d = jnp.where(at < fresh_from, d + STALE, d)
    return jax.lax.top_k(-d, k)[1]


class LocalFit(NamedTuple):
    """A local model's answer for one step: the primitive, its predicted displacement, the misfit."""

    tau: Array  # (n,) torque magnitudes to send
    anticipated: Array  # (8,) the displacement the model predicts tau causes
    residual: Array  # () DQdist(desired, anticipated)


LocalModel = Callable[[Array, Array, Array, Any], LocalFit]
"""(desired (8,), Ψ (k, 8) observed displacements, A (n, k) their primitives, tau_max) -> LocalFit."""


def dq_regression(cfg: RegressionConfig) -> LocalModel:
    """KMF-DQ's local model: w = DQreg(desired, Ψ) under |A·w| ≤ τ_max, b = A·w (eqs. 20–23)."""

    def fit(desired, psi, a, tau_max):
        w = dqreg(desired, psi, a, tau_max, max_iter=cfg.max_iter, tol=cfg.tol)
        tau = jnp.clip(a @ w.w, -tau_max, tau_max)  # eq. 22
        return LocalFit(tau, dq.lc(psi, w.w), w.residual)

    return fit


def from_tangent(y: Array) -> Array:
    """The pose whose tangent coordinates (ω/2, t/2) (``regression.tangent``) are y (..., 6)."""
    v = y[..., :3]
    r = quat.exp(jnp.concatenate([jnp.zeros_like(v[..., :1]), v], axis=-1))
    return dq.from_rt(r, 2 * y[..., 3:])


def linear_regression(desired, psi, a, tau_max) -> LocalFit:
    """The ablation's local model: ordinary least squares J (6, n) of the displacements' tangent
    coordinates on the primitives, T ≈ J·A, then b = argmin |J·b − y| for the sub-goal's y (no DQLC/DQreg)."""
    t = tangent(psi)  # (k, 6)
    jac = lstsq(a.T, t).T  # (6, n): t_i ≈ J a_i
    tau = jnp.clip(lstsq(jac, tangent(desired)), -tau_max, tau_max)
    anticipated = from_tangent(jac @ tau)
    return LocalFit(tau, anticipated, dq.dist(desired, anticipated))


def self_motion_brakes(n_joints: int) -> np.ndarray | None:
    """The brake multipliers r (n,) of the holding scheme's extra look phase, from 1 to 2 and distinct, on
    an arm of more than six joints (None up to six). There the drift matrix D (6, n) has a null space, the
    arm's self-motion, and a hold error in it creeps nothing the camera sees; at joint j's brake scaled by
    r_j the same error creeps by about D·diag(1/r)·e, which is not zero."""
    return 1 + np.arange(n_joints) / (n_joints - 1) if n_joints > 6 else None


def limits(tau_max, n_joints: int) -> np.ndarray:
    """Per-joint torque limits (n,) from a number or a sequence of n."""
    return np.broadcast_to(np.asarray(tau_max, np.float64), (n_joints,))


def kmfdq(cfg: ControllerConfig, n_joints: int, tau_max, task: TaskConfig = TaskConfig(),
          local_model: LocalModel | None = None) -> Controller[State]:
    """The KMF-DQ controller of Section 4 with the settings ``cfg`` for an arm of ``n_joints`` joints
    with torque limits ``tau_max`` (a number or one per joint), reaching within ``task.sigma``.

    ``local_model`` maps the k nearest observations to a primitive (default: DQreg,
    :func:`dq_regression`); memory, exploration, sub-goals and the surprise rule stay the same.
    Exploratory torques are uniform in ±scale·tau_max per joint: a joint's limit is sized to what it
    carries, so one fraction suits the base and the wrist of one arm alike. The scale starts at
    ``explore_scale`` and is then set from the moves seen, so that exploratory primitives move about
    ``explore_size`` (DQdist) on whatever arm this is; re-explorations kick at ``kick_scale`` of it.
    With ``holding: learned`` the controller also learns a holding torque (:func:`_watch` below).
    """
    cfg = cfg.for_joints(n_joints)
    m, k = cfg.memory, cfg.k
    fit_local = local_model or dq_regression(cfg.regression)
    limit = limits(tau_max, n_joints)
    learned = cfg.holding == "learned"
    frictional = cfg.friction == "learned"
    probe = cfg.probe * limit
    stiff = self_motion_brakes(n_joints)
    redundant = stiff is not None
    brakes = np.ones((cfg.probes + redundant, n_joints))  # each look phase after the first, per joint
    if redundant:
        brakes[-1] = stiff

    def init(key: Array, pose: Array) -> State:
        dtype = pose.dtype
        memory = Memory(
            start=jnp.zeros((m, 8), dtype).at[:, 0].set(1),
            disp=jnp.zeros((m, 8), dtype).at[:, 0].set(1),
            prim=jnp.zeros((m, n_joints), dtype),
            count=jnp.zeros((), jnp.int32),
        )
        holding = Holding(hold=jnp.zeros((n_joints,), dtype), drift=jnp.zeros((6, n_joints), dtype),
                          measured=jnp.zeros((n_joints,), bool),
                          column=jnp.zeros((), jnp.int32)) if learned else None
        friction = Friction(band=jnp.zeros((n_joints,), dtype), floor=jnp.zeros((n_joints,), dtype),
                            sent=jnp.zeros((m, n_joints), dtype)) if frictional else None
        return State(
            memory=memory,
            explore_left=jnp.asarray(cfg.initial_explore, jnp.int32),
            reexplored=jnp.zeros((), jnp.int32),
            exploring=jnp.zeros((), bool),
            anticipated=dq.identity(dtype=dtype),
            residual=jnp.zeros((), dtype),
            done=jnp.zeros((), bool),
            key=key,
            within=jnp.zeros((), jnp.int32),
            fresh_from=jnp.zeros((), jnp.int32),
            scale=jnp.asarray(cfg.explore_scale, dtype),
            log_gain=jnp.zeros((), dtype),
            gains=jnp.zeros((), jnp.int32),
            holding=holding,
            friction=friction,
        )

    def unready(state: State) -> Array:
        """Under ``holding: learned``, no hold has been corrected yet: the first primitive only looks."""
        return ~jnp.all(state.holding.measured) if learned else jnp.zeros((), bool)

    def decide(state: State, pose: Array, target: Array) -> tuple[Array, State, Decision]:
        """One step of Fig. 1: hold, explore, or regress the k nearest observations (eqs. 20–23)."""
        dtype = pose.dtype
        done, within, look = hold(state.done, state.within, pose, target, task.sigma, task.confirm)
        key, sub = jax.random.split(state.key)
        kick = jnp.where(state.memory.count < cfg.initial_explore, 1.0, cfg.kick_scale).astype(dtype)
        explore_tau = (jax.random.uniform(sub, (n_joints,), dtype, -1, 1)
                       * (jnp.asarray(limit, dtype) * state.scale * kick))

        # Control: desired displacement to the sub-goal, fitted on the k nearest observations.
        desired = dq.rel(pose, subgoal(pose, target, cfg.step_cap, cfg.final_cap))
        idx = nearest(state.memory, pose, k, state.fresh_from)
        a = state.memory.prim[idx].T
        fit = fit_local(desired, state.memory.disp[idx], a, jnp.asarray(limit, dtype))  # eqs. 20–21

        still = done | look | unready(state)
        # A fit that is not finite (a degenerate neighbourhood) is never sent: the step explores instead.
        failed = ~jnp.all(jnp.isfinite(fit.tau)) | ~jnp.all(jnp.isfinite(fit.anticipated))
        exploring = ((state.explore_left > 0) | failed) & ~still
        tau = jnp.where(still, 0, jnp.where(exploring, explore_tau, fit.tau)).astype(dtype)
        if frictional:  # the wave that moves as the effective torque tau would without friction
            tau = fr.compensate(tau, state.friction.band, jnp.asarray(limit, dtype))
        new = state._replace(
            explore_left=jnp.maximum(state.explore_left - exploring.astype(jnp.int32), 0),
            exploring=exploring,
            anticipated=jnp.where(exploring, dq.identity(dtype=dtype), fit.anticipated.astype(dtype)),
            residual=jnp.where(exploring | still, state.residual, fit.residual.astype(dtype)),
            done=done,
            key=key,
            within=within,
        )
        return tau, new, Decision(done=done, exploring=exploring)

    def record(state: State, pose_before: Array, tau: Array, pose_after: Array) -> State:
        """Store the observation (eq. 9) and re-explore if the model's prediction was poor."""
        achieved = dq.rel(pose_before, pose_after)
        mem = state.memory
        i = mem.count % m
        sent = tau
        if frictional:  # memory holds effective torques, which displacements are about linear in
            tau = fr.effective(sent, state.friction.band)
        stored = Memory(
            start=mem.start.at[i].set(pose_before),
            disp=mem.disp.at[i].set(achieved),
            prim=mem.prim.at[i].set(tau),
            count=mem.count + 1,
        )
        # Surprise: the achieved displacement against the model's own prediction.
        expected = dq.dist(dq.identity(dtype=pose_before.dtype), state.anticipated)
        error = dq.dist(state.anticipated, achieved)
        surprised = ~state.exploring & (error > cfg.surprise_ratio * expected) & (error > cfg.surprise_min)
        grant = jnp.where(surprised, jnp.minimum(cfg.reexplore_count, cfg.reexplore_max - state.reexplored), 0)
        dtype = pose_before.dtype
        # Exploration sized to the sub-goals: the gain (DQdist moved per rms torque fraction) seen so far
        # sets the scale at which a uniform exploratory primitive moves about ``explore_size``.
        moved = dq.dist(dq.identity(dtype=dtype), achieved)
        rms = jnp.sqrt(jnp.mean(jnp.square(tau / jnp.asarray(limit, dtype))))
        seen = state.exploring & (rms > 0) & (moved > (fr.STILL if frictional else 0))
        log_gain = state.log_gain + jnp.where(seen, jnp.log(jnp.where(seen, moved / jnp.where(seen, rms, 1), 1)), 0)
        gains = state.gains + seen.astype(jnp.int32)
        adapted = cfg.explore_size / (jnp.exp(log_gain / jnp.maximum(gains, 1)) * RMS_UNIFORM)
        scale = jnp.where((cfg.explore_size > 0) & (gains > 0), jnp.clip(adapted, 1e-3, 1.0), state.scale)
        recorded = state._replace(
            memory=stored,
            explore_left=state.explore_left + grant,
            reexplored=state.reexplored + grant,
            scale=scale.astype(dtype), log_gain=log_gain.astype(dtype), gains=gains,
        )
        if cfg.forget == "surprise":  # what the model was built on may be out of date: prefer what follows
            recorded = recorded._replace(fresh_from=jnp.where(surprised, mem.count, state.fresh_from))
        if frictional:
            recorded = _learn_band(recorded, sent, moved, pose_after)
        # A held (done) trial keeps its state frozen; a look teaches nothing.
        frozen = state.done | looked(state.done, state.within) | unready(state)
        return jax.tree.map(lambda new, old: jnp.where(frozen, old, new), recorded, state)

    def _learn_band(state: State, sent: Array, moved: Array, pose: Array) -> State:
        """The dead band after the primitive ``sent`` (:mod:`kmfdq.controllers.friction`): its floor from an
        exploratory wave that moved nothing, then a step of the search on how linear the
        ``friction_window`` nearest observations are in it; memory's effective torques re-read under the new b̂."""
        f, mem = state.friction, state.memory
        dtype = pose.dtype
        lim = jnp.asarray(limit, dtype)
        written = f.sent.at[(mem.count - 1) % m].set(sent)
        floor = fr.still(f.floor, sent, moved, state.exploring)
        idx = nearest(mem, pose, cfg.friction_window, state.fresh_from)
        band = fr.search(f.band, floor, written[idx], tangent(mem.disp[idx]), lim, cfg.friction_step)
        band = jnp.where(mem.count >= cfg.friction_window, band, jnp.maximum(f.band, floor)).astype(dtype)
        prim = jnp.where((written_at(mem) >= 0)[:, None], fr.effective(written, band), mem.prim)
        return state._replace(memory=mem._replace(prim=prim.astype(dtype)),
                              friction=Friction(band=band, floor=floor.astype(dtype), sent=written))

    def cols(state: State) -> Array:
        """The joints (P,) the next primitive's look probes: ``probes`` of them in turn."""
        return (state.holding.column + jnp.arange(cfg.probes)) % n_joints

    def _watch(state: State, settled: Array, looks: Array) -> State:
        """The holding scheme: after every primitive the braked arm is left at the hold for one look phase,
        and for one more per probe at the hold plus ``probe``·limit on one joint. A hold error e creeps the
        arm by y₀ ≈ D·e over the first (the brake makes the creep slow and linear in e); each probe phase's
        creep minus y₀, over its offset, is a column of D, measured where the arm is now; and the hold is
        corrected by the least-squares −D⁺·y₀. With ``probes`` = n the whole of D is fresh every primitive
        (it changes quickly with the pose); with fewer, the columns are refreshed in turn. On an arm of
        more than six joints a last phase at the hold, joint j braked r_j times as hard, creeps by about
        D·diag(1/r)·e (a braked joint turns at its torque over its damping), and the correction solves both
        creeps together, which leaves no direction unseen."""
        hs = state.holding
        dtype = settled.dtype
        froms = jnp.concatenate([settled[None], looks[:-1]])
        y = tangent(dq.rel(froms, looks))  # (P + 1, 6) each phase's creep, (P + 2, 6) on a redundant arm
        j = cols(state)
        p = jnp.asarray(probe, dtype)
        drift = hs.drift.at[:, j].set(((y[1:cfg.probes + 1] - y[0]) / p[j][:, None]).T)
        measured = hs.measured.at[j].set(True)
        if redundant:
            a, b = jnp.concatenate([drift, drift / jnp.asarray(stiff, dtype)]), jnp.concatenate([y[0], y[-1]])
        else:
            a, b = drift, y[0]
        fix = jnp.where(jnp.all(measured), -lstsq(a, b), 0)
        lim = jnp.asarray(limit, dtype)
        new = hs._replace(hold=jnp.clip(hs.hold + fix, -lim, lim), drift=drift, measured=measured,
                          column=(hs.column + cfg.probes) % n_joints)
        return state._replace(holding=jax.tree.map(lambda a, b: jnp.where(state.done, b, a), new, hs))

    def summary(state: State) -> dict[str, Array]:
        """The last control step's regression residual and the re-explorations granted."""
        return {"residual": state.residual, "reexplored": state.reexplored}

    def retarget(state: State) -> State:
        """A new target: stop holding, and grant the re-exploration allowance afresh."""
        return state._replace(done=jnp.zeros_like(state.done), reexplored=jnp.zeros_like(state.reexplored),
                              within=jnp.zeros_like(state.within))

    def actuation(state: State) -> Actuation:
        """The holding torque, and the probe offsets and brakes of the look phases after the primitive."""
        hs = state.holding
        dtype = hs.hold.dtype
        j = cols(state)
        offsets = jnp.zeros(brakes.shape, dtype)
        offsets = offsets.at[jnp.arange(cfg.probes), j].set(jnp.asarray(probe, dtype)[j])
        return Actuation(hs.hold, offsets, jnp.asarray(brakes, dtype))

    return Controller(init, decide, record, summary, retarget,
                      explore_max=cfg.initial_explore + cfg.reexplore_max,
                      actuation=actuation if learned else None, watch=_watch if learned else None)


def kmf_linear(cfg: ControllerConfig, n_joints: int, tau_max, task: TaskConfig = TaskConfig()) -> Controller[State]:
    """KMF-DQ's memory, neighbours, exploration and sub-goals with a linear local model (the ablation)."""
    return kmfdq(cfg, n_joints, tau_max, task, local_model=linear_regression)
