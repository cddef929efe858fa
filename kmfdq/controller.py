"""The KMF-DQ controller (Section 4, Fig. 1) as a pair of pure functions over a fixed-size state.

The controller is kinematic-model-free: its only inputs are end-effector poses (unit dual
quaternions), the target pose and its own memory. This module imports the DQ algebra and the
regression and nothing of the simulator — the import graph is the proof.

Shape, borrowed from optax: ``kmfdq(cfg, n_joints, tau_max) -> Controller(init, decide, record)``,

* ``init(key, pose) -> state``
* ``decide(state, pose, target) -> (primitive, state)``
* ``record(state, pose_before, primitive, pose_after) -> state``

all single-trial, jittable and vmappable; a sweep runs any ``Controller``.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from kmfdq import dq
from kmfdq.config import ControllerConfig
from kmfdq.regression import dqreg

Array = jnp.ndarray


class Memory(NamedTuple):
    """Observations: the pose each primitive started from, the displacement it caused
    (``dq.rel``, eq. 9) and the primitive's torque magnitudes (eq. 19). A ring buffer."""

    start: Array  # (M, 8)
    disp: Array  # (M, 8)
    prim: Array  # (M, n)
    count: Array  # () int32, entries ever written


class State(NamedTuple):
    """Everything the controller knows: its memory, counters, phase and RNG key."""

    memory: Memory
    explore_left: Array  # () int32, exploratory primitives still to send
    reexplored: Array  # () int32, re-exploration primitives granted so far
    exploring: Array  # () bool, the last decided primitive was exploratory
    anticipated: Array  # (8,) the model's predicted displacement lc(Ψ, w) of the last primitive
    residual: Array  # () DQreg residual of the last control step
    done: Array  # () bool, dist(pose, target) < σ was seen: hold
    key: Array


class Controller(NamedTuple):
    """A controller as three pure functions (see the module docstring)."""

    init: Callable[..., State]
    decide: Callable[..., tuple[Array, State]]
    record: Callable[..., State]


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


def nearest(memory: Memory, pose: Array, k: int) -> Array:
    """Indices of the k entries whose start pose is nearest (DQdist) to ``pose``."""
    m = memory.start.shape[0]
    valid = jnp.arange(m) < memory.count
    d = jnp.where(valid, dq.dist(memory.start, pose), jnp.inf)
    return jax.lax.top_k(-d, k)[1]


def kmfdq(cfg: ControllerConfig, n_joints: int, tau_max: float) -> Controller:
    """The KMF-DQ controller of Section 4 with the settings ``cfg``."""
    m, k = cfg.memory, cfg.k

    def init(key: Array, pose: Array) -> State:
        dtype = pose.dtype
        memory = Memory(
            start=jnp.zeros((m, 8), dtype).at[:, 0].set(1),
            disp=jnp.zeros((m, 8), dtype).at[:, 0].set(1),
            prim=jnp.zeros((m, n_joints), dtype),
            count=jnp.zeros((), jnp.int32),
        )
        return State(
            memory=memory,
            explore_left=jnp.asarray(cfg.initial_explore, jnp.int32),
            reexplored=jnp.zeros((), jnp.int32),
            exploring=jnp.zeros((), bool),
            anticipated=dq.identity(dtype=dtype),
            residual=jnp.zeros((), dtype),
            done=jnp.zeros((), bool),
            key=key,
        )

    def decide(state: State, pose: Array, target: Array) -> tuple[Array, State]:
        """One step of Fig. 1: hold, explore, or regress the k nearest observations (eqs. 20–23)."""
        dtype = pose.dtype
        done = state.done | (dq.dist(pose, target) < cfg.sigma)
        key, sub = jax.random.split(state.key)
        explore_tau = jax.random.uniform(sub, (n_joints,), dtype, -cfg.explore_torque, cfg.explore_torque)

        # Control: desired displacement to the sub-goal, regressed on the k nearest observations.
        desired = dq.rel(pose, subgoal(pose, target, cfg.step_cap, cfg.final_cap))
        idx = nearest(state.memory, pose, k)
        psi = state.memory.disp[idx]  # (k, 8), eq. 20
        a = state.memory.prim[idx].T  # (n, k), eq. 21
        fit = dqreg(desired, psi, a, tau_max, max_iter=cfg.regression.max_iter, tol=cfg.regression.tol)
        control_tau = jnp.clip(a @ fit.w, -tau_max, tau_max)  # eq. 22
        anticipated = dq.lc(psi, fit.w)

        exploring = (state.explore_left > 0) & ~done
        tau = jnp.where(done, 0, jnp.where(exploring, explore_tau, control_tau)).astype(dtype)
        new = state._replace(
            explore_left=state.explore_left - exploring.astype(jnp.int32),
            exploring=exploring,
            anticipated=jnp.where(exploring, dq.identity(dtype=dtype), anticipated),
            residual=jnp.where(exploring | done, state.residual, fit.residual.astype(dtype)),
            done=done,
            key=key,
        )
        return tau, new

    def record(state: State, pose_before: Array, tau: Array, pose_after: Array) -> State:
        """Store the observation (eq. 9) and re-explore if the model's prediction was poor."""
        achieved = dq.rel(pose_before, pose_after)
        mem = state.memory
        i = mem.count % m
        stored = Memory(
            start=mem.start.at[i].set(pose_before),
            disp=mem.disp.at[i].set(achieved),
            prim=mem.prim.at[i].set(tau),
            count=mem.count + 1,
        )
        # Surprise: the achieved displacement against the model's own prediction lc(Ψ, w).
        expected = dq.dist(dq.identity(dtype=pose_before.dtype), state.anticipated)
        error = dq.dist(state.anticipated, achieved)
        surprised = ~state.exploring & (error > cfg.surprise_ratio * expected) & (error > cfg.surprise_min)
        grant = jnp.where(surprised, jnp.minimum(cfg.reexplore_count, cfg.reexplore_max - state.reexplored), 0)
        recorded = state._replace(
            memory=stored,
            explore_left=state.explore_left + grant,
            reexplored=state.reexplored + grant,
        )
        # A held (done) trial keeps its state frozen.
        return jax.tree.map(lambda new, old: jnp.where(state.done, old, new), recorded, state)

    return Controller(init, decide, record)
