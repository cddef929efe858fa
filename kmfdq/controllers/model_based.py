"""The model-based baseline: inverse kinematics and inverse dynamics on the *nominal* arm.

This controller is **outside the pose-only (model-free) set**: it knows the nominal arm of the
config (DH table or model file, masses, damping, torque limits; it imports :mod:`kmfdq.sim.mjx_arm` and MuJoCo MJX)
and is never told a trial's actual arm. Like the others it receives only poses, through the same
:class:`~kmfdq.controllers.contract.Controller` contract. Each step it

1. estimates the joint angles q̂ of the observed pose by Levenberg–Marquardt (damped
   Gauss-Newton) on the nominal forward kinematics (the DH table's; an arm from a model file:
   MJX's kinematics of it), the pose error in tangent coordinates (ω/2, t/2) (multi-start in
   ``init``, later warm-started from its own prediction);
2. solves the same IK for the target (multi-start, and warm from the last goal);
3. sends the square wave that the nominal dynamics predict moves the joints by the wrapped joint
   difference Δq: from rest, M·q̈ + B·q̇ = ±τ gives Δq ≈ (M + B·d/2)⁻¹·τ·d²/4, with M(q̂) the
   nominal joint-space inertia (MJX's composite rigid body algorithm). τ is scaled uniformly so that
   every |τ_j| ≤ τ_max_j, which keeps the planned joint-space direction; then ``shoot`` times (config) τ is
   corrected by the miss of a simulated primitive on the nominal MJX arm (Coriolis, changing M).
"""

from __future__ import annotations

import functools
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from kmfdq.sim.engine import mjx

from kmfdq.sim import mjx_arm, primitives
from kmfdq.algebra import dq, spd
from kmfdq.controllers.contract import Controller, Decision
from kmfdq.controllers.settings import ControllerConfig, ModelBasedConfig, TaskConfig
from kmfdq.controllers.task import hold
from kmfdq.sim.settings import Primitive
from kmfdq.algebra.regression import tangent
from kmfdq.sim.arm import Arm

Array = jnp.ndarray

LM_DAMPING = 1e-3  # initial Levenberg–Marquardt damping, relative to mean(diag JᵀJ)


class State(NamedTuple):
    """The controller's joint-space picture of the trial, all on the nominal model."""

    q: Array  # (n,) joint angles expected at the next pose: the last estimate plus the planned step
    goal: Array  # (n,) IK of the target, a start for the next goal IK
    residual: Array  # () DQdist(FK(q̂), pose) of the last pose estimate (large: the model is wrong)
    goal_residual: Array  # () DQdist(FK(goal), target)
    done: Array  # () bool, the hold rule (``controller.hold``) holds
    within: Array  # () int32, looks in a row within σ


def wrap(a: Array) -> Array:
    """Angles wrapped to [−π, π): the shortest way round an unlimited revolute joint."""
    return jnp.remainder(a + jnp.pi, 2 * jnp.pi) - jnp.pi


def ik(fk, pose: Array, q0: Array, iters: int) -> tuple[Array, Array]:
    """Levenberg–Marquardt on |tangent(rel(FK(q), pose))|² from q0; (q wrapped, DQdist(FK(q), pose))."""
    n = q0.shape[-1]
    eye = jnp.eye(n, dtype=q0.dtype)

    def error(q):
        e = tangent(dq.rel(fk(q), pose))  # |e| ≈ DQdist(FK(q), pose)
        return e, e

    def step(_, carry):
        q, lam = carry
        jac, e = jax.jacfwd(error, has_aux=True)(q)
        g = jac.T @ jac
        mu = lam * jnp.trace(g) / n + jnp.finfo(q.dtype).tiny / jnp.finfo(q.dtype).eps
        q_new = q - spd.cho_solve(g + mu * eye, jac.T @ e)
        e_new = error(q_new)[0]
        better = jnp.all(jnp.isfinite(q_new)) & (e_new @ e_new < e @ e)
        # Accepted: trust the Gauss-Newton model more; rejected: damp harder (bounded both ways).
        lam = jnp.clip(jnp.where(better, lam / 4, lam * 8), 1e-9, 1e9)
        return jnp.where(better, q_new, q), lam

    q, _ = jax.lax.fori_loop(0, iters, step, (q0, jnp.asarray(LM_DAMPING, q0.dtype)))
    q = wrap(q)
    return q, dq.dist(fk(q), pose)


def ik_best(fk, pose: Array, starts: Array, iters: int) -> tuple[Array, Array]:
    """IK from each start (s, n); the solution of least pose residual."""
    qs, res = jax.vmap(lambda q0: ik(fk, pose, q0, iters))(starts)
    i = jnp.argmin(res)
    return qs[i], res[i]


PRIMES = (2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37)


def seeds(n_starts: int, n_joints: int, dtype) -> Array:
    """Fixed joint-space IK starts (n_starts, n) spread over [−π, π)ⁿ: a Halton sequence."""

    def halton(i, base):
        x, f = 0.0, 1.0
        while i > 0:
            f /= base
            x += f * (i % base)
            i //= base
        return x

    pts = np.array([[halton(i + 1, b) for b in PRIMES[:n_joints]] for i in range(n_starts)])
    return jnp.asarray(2 * np.pi * pts - np.pi, dtype)


def mass_matrix(model: mjx.Model, q: Array) -> Array:
    """The joint-space inertia M(q) (n, n) of ``model``: MJX's composite rigid body algorithm."""
    data = mjx.make_data(model).replace(qpos=q.astype(model.body_pos.dtype))
    data = mjx.crb(model, mjx.com_pos(model, mjx.kinematics(model, data)))
    return mjx.full_m(model, data).astype(q.dtype)


def square_wave_torque(inertia: Array, step: Array, duration: float) -> Array:
    """τ with Δq = inertia⁻¹·τ·d²/4: what a ±τ square wave from rest does with a constant inertia."""
    return inertia @ step * (4 / duration**2)


def within(tau: Array, tau_max: Array, cap: Array | float = 1.0) -> Array:
    """The largest factor s ≤ cap with |s·τ_j| ≤ τ_max_j for every joint (cap for τ = 0)."""
    mag = jnp.abs(tau)
    room = jnp.min(jnp.where(mag > 0, tau_max / jnp.where(mag > 0, mag, 1), jnp.inf))
    return jnp.minimum(cap, room)


def plan(inertia: Array, full: Array, duration: float, tau_max: Array) -> tuple[Array, Array]:
    """(τ, α): the square wave that ``inertia`` predicts moves the joints by α·full, with α ≤ 1 as
    large as |τ_j| ≤ τ_max allows (one factor for all joints: the direction is kept)."""
    tau = square_wave_torque(inertia, full, duration)
    alpha = within(tau, tau_max)
    return jnp.clip(alpha * tau, -tau_max, tau_max), alpha


class Belief(NamedTuple):
    """The arm a model-based controller believes in, as functions of its parameters θ (any pytree; () for
    the nominal arm): what its IK, its inertia and its simulated primitives are computed on."""

    fk: Callable  # (θ, q (n,)) -> the end-effector pose (8,)
    model: Callable  # (θ) -> the mjx.Model of that arm


def nominal_belief(nominal: Arm) -> Belief:
    """The nominal arm, fixed (θ = ()): the DH table's FK (a model file's: MJX's kinematics of it)."""
    _, model = mjx_arm.build(nominal)

    def fk(theta, q):
        if nominal.model is not None:  # an arm from a model file: MJX's kinematics of the nominal model
            return mjx_arm.fk(model, q).astype(q.dtype)
        return mjx_arm.dh_fk(nominal, q)

    return Belief(fk, lambda theta: model)


class Planner(NamedTuple):
    """The model-based controller's steps on a :class:`Belief` at parameters θ (``model_based`` keeps θ = ();
    ``calibrating`` refines it)."""

    init: Callable  # (θ, pose) -> State
    decide: Callable  # (θ, state, pose, target) -> (tau, state, Decision, q̂ of the pose)


def planner(mb: ModelBasedConfig, nominal: Arm, prim: Primitive, task: TaskConfig, belief: Belief) -> Planner:
    """IK on ``belief``'s FK, the square wave its inertia predicts, ``mb.shoot`` corrections by its simulation."""
    n = nominal.n
    limit, duration = np.asarray(nominal.torque_limit), prim.duration

    def effective_inertia(model, q):
        """M(q) + B·d/2: the joint damping B of the wave, to first order."""
        return mass_matrix(model, q) + jnp.diag(jnp.asarray([b * duration / 2 for b in nominal.damping], q.dtype))

    def shoot(model, q, full, inertia, planned):
        """(τ, α) corrected by the miss of τ simulated on the believed arm, then rescaled together
        as far as the limits allow (α ≤ 1: never past the goal)."""
        tau, alpha = planned
        tau_max = jnp.asarray(limit, q.dtype)
        sim = primitives.execute(model, mjx_arm.reset(model, q), tau, prim, nominal.timestep)
        tau = tau + square_wave_torque(inertia, alpha * full - wrap(sim.qpos.astype(q.dtype) - q), duration)
        s = within(tau, tau_max, 1 / alpha)
        return jnp.clip(s * tau, -tau_max, tau_max), s * alpha

    def init(theta, pose: Array) -> State:
        """Multi-start IK of the first pose."""
        fk = functools.partial(belief.fk, theta)
        q, res = ik_best(fk, pose, seeds(mb.ik_starts, n, pose.dtype), mb.ik_iters)
        return State(q=q, goal=q, residual=res, goal_residual=jnp.zeros_like(res), done=jnp.zeros((), bool),
                     within=jnp.zeros((), jnp.int32))

    def decide(theta, state: State, pose: Array, target: Array):
        """Estimate q̂, solve the goal, send the square wave toward it (zero torque once done)."""
        fk, model = functools.partial(belief.fk, theta), belief.model(theta)
        done, within, look = hold(state.done, state.within, pose, target, task.sigma, task.confirm)
        # One batch of IK solves: the pose from its prediction, the target from many starts.
        starts = jnp.concatenate([state.q[None], state.goal[None], seeds(mb.ik_starts, n, pose.dtype)])
        poses = jnp.concatenate([pose[None], jnp.broadcast_to(target, (len(starts) - 1, 8))])
        qs, residuals = jax.vmap(lambda x, s: ik(fk, x, s, mb.ik_iters))(poses, starts)
        best = 1 + jnp.argmin(residuals[1:])
        q, res, goal, goal_res = qs[0], residuals[0], qs[best], residuals[best]

        inertia = effective_inertia(model, q)
        full = wrap(goal - q)
        tau, alpha = jax.lax.fori_loop(0, mb.shoot, lambda _, p: shoot(model, q, full, inertia, p),
                                       plan(inertia, full, duration, jnp.asarray(limit, q.dtype)))
        step = alpha * full
        ok = jnp.all(jnp.isfinite(tau)) & ~done & ~look  # a look: zero torque, the arm stays
        tau = jnp.where(ok, tau, 0).astype(pose.dtype)
        new = State(q=wrap(q + jnp.where(ok, step, 0)), goal=goal, residual=res, goal_residual=goal_res, done=done,
                    within=within)
        # A held (done) trial keeps its state frozen.
        new = jax.tree.map(lambda n, o: jnp.where(state.done, o, n), new, state)
        return tau, new, Decision(done=done, exploring=jnp.zeros((), bool)), q

    return Planner(init, decide)


def summary(state: State) -> dict[str, Array]:
    """The IK residuals, on the believed model, of the last pose and of the target."""
    return {"ik_residual": state.residual, "goal_residual": state.goal_residual}


def retarget(state: State) -> State:
    """A new target: stop holding (the goal IK is multi-started every step anyway)."""
    return state._replace(done=jnp.zeros_like(state.done), within=jnp.zeros_like(state.within))


def model_based(cfg: ControllerConfig, mb: ModelBasedConfig, nominal: Arm, prim: Primitive,
                task: TaskConfig = TaskConfig()) -> Controller[State]:
    """The model-based controller on the nominal arm, reaching within ``task.sigma`` as the others do."""
    plan_ = planner(mb, nominal, prim, task, nominal_belief(nominal))

    def init(key: Array, pose: Array) -> State:
        del key  # the IK starts are fixed
        return plan_.init((), pose)

    def decide(state: State, pose: Array, target: Array) -> tuple[Array, State, Decision]:
        return plan_.decide((), state, pose, target)[:3]

    def record(state: State, pose_before: Array, tau: Array, pose_after: Array) -> State:
        """Nothing to learn: the next ``decide`` re-estimates q̂ from the pose it sees."""
        return state

    return Controller(init, decide, record, summary, retarget, explore_max=0)
