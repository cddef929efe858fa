"""The calibrating model-based controller: ``model_based`` whose arm model is refined online from poses.

Outside the pose-only set, as ``model_based`` is: it is told the nominal arm (never a trial's actual one)
and sees only poses. It plans exactly as ``model_based`` does (IK, inertia, simulated shots), on a
believed arm with parameters θ, the log of each DH row's length factor (n), starting from the nominal
arm (θ = 0). After each primitive it asks how well that arm predicts what it saw:

* the pose fit: q̂ = IK_θ(pose before), and the residual of FK_θ(q̂) against that pose (6);
* the prediction: the primitive's torque simulated on the believed arm (MJX) from rest at q̂, and the
  residual of the pose it ends at against the pose observed after (6);

both in tangent coordinates (ω/2, t/2). θ follows by recursive Gauss–Newton: the residual's Jacobian J
in θ (forward mode through the MJX primitive; q̂'s dependence on θ by the implicit function theorem, a
Gauss–Newton step of the IK), an information matrix A kept in the state (a prior A₀ on the nominal arm):
a few damped Gauss–Newton steps on |θ − θ₀|²_A + |r(θ)|² from the belief θ₀ before the primitive, each
step's length capped, then A ← ρ·A + JᵀJ (an iterated extended Kalman update). A joint offset needs no
parameter: it is a shift of q̂ that the IK absorbs (kinematics and inertia both follow the real
configuration).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from kmfdq.algebra import dq, spd
from kmfdq.algebra.regression import tangent
from kmfdq.controllers import model_based as mb_
from kmfdq.controllers.contract import Controller, Decision
from kmfdq.controllers.settings import CalibratingConfig, ControllerConfig, ModelBasedConfig, TaskConfig
from kmfdq.sim import mjx_arm, primitives
from kmfdq.sim.arm import Arm
from kmfdq.sim.settings import Primitive

Array = jnp.ndarray


class State(NamedTuple):
    plan: mb_.State  # model_based's picture of the trial, on the believed arm
    theta: Array  # (n,) log link factors
    info: Array  # (n, n) the information matrix A of θ
    q_seen: Array  # (n,) q̂ of the pose the last primitive started from
    error: Array  # () |r| of the last update: how far the believed arm missed what was seen


def belief(nominal: Arm) -> mb_.Belief:
    """The nominal arm with each DH row's lengths (a model file's links) × exp(θ): FK analytic for a DH
    table, MJX's kinematics for a model file."""
    _, base = mjx_arm.build(nominal)
    n = nominal.n
    masses = np.asarray(nominal.link_masses)

    def model(theta):
        dtype = base.body_pos.dtype
        return mjx_arm.instance(base, nominal, jnp.exp(jnp.asarray(theta, dtype)), jnp.asarray(masses, dtype),
                                mjx_arm.Change.none(n, dtype))

    def fk(theta, q):
        if nominal.model is not None:
            return mjx_arm.fk(model(theta), q).astype(q.dtype)
        return mjx_arm.dh_fk(nominal, q, jnp.exp(jnp.asarray(theta, q.dtype)))

    return mb_.Belief(fk, model)


def calibrating(cfg: ControllerConfig, mb: ModelBasedConfig, cal: CalibratingConfig, nominal: Arm,
                prim: Primitive, task: TaskConfig = TaskConfig()) -> Controller[State]:
    """The calibrating controller (module docstring), told the nominal arm only."""
    n = p = nominal.n
    arm = belief(nominal)
    plan_ = mb_.planner(mb, nominal, prim, task, arm)
    sg = jax.lax.stop_gradient

    def seen_q(theta, pose, q0):
        """q̂ = IK_θ(pose) from q0, valued as the IK solves it; its derivative in θ is the implicit one."""
        q_hat, _ = mb_.ik(lambda q: arm.fk(sg(theta), q), pose, sg(q0), cal.ik_iters)
        q_hat = sg(q_hat)
        err = lambda q, th: tangent(dq.rel(arm.fk(th, q), pose))
        jac = jax.jacfwd(err)(q_hat, sg(theta))
        g = jac.T @ jac
        g = g + (1e-6 * jnp.trace(g) / n + jnp.finfo(g.dtype).tiny / jnp.finfo(g.dtype).eps) * jnp.eye(n, dtype=g.dtype)
        delta = spd.cho_solve(g, jac.T @ err(q_hat, theta))
        return q_hat - (delta - sg(delta))

    def residual(theta, q0, before, tau, after):
        """The believed arm's pose fit of ``before`` and its miss of ``after`` (12,) (module docstring),
        twice: the value and jacfwd's aux."""
        q = seen_q(theta, before, q0)
        fit = tangent(dq.rel(arm.fk(theta, q), before))
        model = arm.model(theta)
        sim = primitives.execute(model, mjx_arm.reset(model, q), tau, prim, nominal.timestep)
        miss = tangent(dq.rel(arm.fk(theta, sim.qpos.astype(q.dtype)), after))
        r = jnp.concatenate([fit, miss])
        return r, r

    def init(key: Array, pose: Array) -> State:
        del key  # the IK starts are fixed
        theta = jnp.zeros((p,), pose.dtype)
        st = plan_.init(theta, pose)
        return State(st, theta, cal.prior * jnp.eye(p, dtype=pose.dtype), st.q, jnp.zeros((), pose.dtype))

    def decide(state: State, pose: Array, target: Array) -> tuple[Array, State, Decision]:
        tau, st, decision, q_hat = plan_.decide(state.theta, state.plan, pose, target)
        return tau, state._replace(plan=st, q_seen=q_hat), decision

    def record(state: State, pose_before: Array, tau: Array, pose_after: Array) -> State:
        """``cal.iterations`` Gauss–Newton steps on |θ − θ₀|²_A + |r(θ)|² from what this primitive showed
        (θ₀, A: the belief before it), then A ← forget·A + JᵀJ (module docstring)."""
        theta0 = state.theta
        lin = lambda th: jax.jacfwd(residual, has_aux=True)(th, state.q_seen, pose_before, tau, pose_after)

        def iterate(_, carry):
            theta, _, _ = carry
            jac, r = lin(theta)  # (12, p), (12,)
            info = cal.forget * state.info + jac.T @ jac
            damp = cal.damping * jnp.trace(info) / p * jnp.eye(p, dtype=info.dtype)
            step = spd.cho_solve(info + damp, cal.forget * state.info @ (theta - theta0) + jac.T @ r)
            size = jnp.linalg.norm(step)
            step = step * jnp.minimum(1.0, cal.step_max / jnp.where(size > 0, size, 1.0))
            ok = jnp.all(jnp.isfinite(step)) & jnp.all(jnp.isfinite(info))
            return jnp.where(ok, theta - step, theta), jnp.where(ok, info, state.info), jnp.linalg.norm(r)

        start = (theta0, state.info, state.error)
        theta, info, error = jax.lax.fori_loop(0, cal.iterations, iterate, start)
        keep = ~state.plan.done & jnp.all(jnp.isfinite(theta))
        return state._replace(theta=jnp.where(keep, theta, theta0), info=jnp.where(keep, info, state.info),
                              error=jnp.where(keep, error, state.error))

    def summary(state: State) -> dict[str, Array]:
        """model_based's residuals on the believed arm, the believed link factors, and the last update's
        miss |r|."""
        factors = {f"link_factor_{j + 1}": jnp.exp(state.theta[j]) for j in range(n)}
        return {**mb_.summary(state.plan), **factors, "calibration_miss": state.error}

    def retarget(state: State) -> State:
        """A new target: stop holding; the calibration is kept."""
        return state._replace(plan=mb_.retarget(state.plan))

    return Controller(init, decide, record, summary, retarget, explore_max=0)
