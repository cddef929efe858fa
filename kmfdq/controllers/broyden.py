"""The Broyden baseline: model-free Jacobian estimation, the classic uncalibrated alternative.

Jägersand-style visual servoing with a Broyden update: an estimate Ĵ (6 × n) maps torque
magnitudes b to the tangent coordinates y = (ω/2, t/2) (``regression.tangent``) of the
displacement ``dq.rel`` that the primitive b causes. Ĵ starts as the least-squares fit of the same
initial exploration primitives that KMF-DQ sends; each control step sends
b = clip(damped pseudo-inverse of Ĵ · y) for the ScLERP sub-goal's displacement y (KMF-DQ's
sub-goals and step caps; σ is the task's), and after it Ĵ ← Ĵ + (Δy − Ĵb)bᵀ / (bᵀb) (the rank-one secant
update). One global linear model, where KMF-DQ keeps a local one per neighbourhood.

Pose-only, as KMF-DQ: this module imports the DQ algebra and nothing of the simulator.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from kmfdq.algebra import dq, spd
from kmfdq.algebra.regression import ridge_solve, tangent
from kmfdq.controllers.contract import Controller, Decision
from kmfdq.controllers.kmf_dq import limits, subgoal
from kmfdq.controllers.settings import BroydenConfig, ControllerConfig, TaskConfig
from kmfdq.controllers.task import hold, looked

Array = jnp.ndarray


class State(NamedTuple):
    jac: Array  # (6, n) Ĵ: torque magnitudes → displacement tangent coordinates
    sbb: Array  # (n, n) Σ b bᵀ over the initial exploration (its least-squares fit)
    sby: Array  # (n, 6) Σ b Δyᵀ
    explore_left: Array  # () int32
    exploring: Array  # () bool, the last decided primitive was exploratory
    done: Array  # () bool, the hold rule (``controller.hold``) holds
    key: Array
    within: Array  # () int32, looks in a row within σ


def secant_update(jac: Array, b: Array, dy: Array) -> Array:
    """Broyden's rank-one update Ĵ + (Δy − Ĵb)bᵀ/(bᵀb): the least change of Ĵ that explains Δy = Ĵb."""
    bb = b @ b
    safe = jnp.where(bb > 0, bb, 1)
    return jnp.where(bb > 0, jac + jnp.outer(dy - jac @ b, b) / safe, jac)


def damped_step(jac: Array, y: Array, damping: float) -> Array:
    """b = (ĴᵀĴ + λ²I)⁻¹Ĵᵀy, λ² = damping·tr(ĴᵀĴ)/n: the damped pseudo-inverse of Ĵ applied to y."""
    return ridge_solve(jac.T @ jac, jac.T @ y, damping)


def broyden(cfg: ControllerConfig, bcfg: BroydenConfig, n_joints: int, tau_max,
            task: TaskConfig = TaskConfig()) -> Controller[State]:
    """The Broyden controller; ``cfg`` gives the sub-goal caps and the initial exploration (shared with KMF-DQ)."""
    cfg = cfg.for_joints(n_joints)
    limit = limits(tau_max, n_joints)
    explore = cfg.explore_scale * limit

    def init(key: Array, pose: Array) -> State:
        dtype = pose.dtype
        return State(
            jac=jnp.zeros((6, n_joints), dtype), sbb=jnp.zeros((n_joints, n_joints), dtype),
            sby=jnp.zeros((n_joints, 6), dtype), explore_left=jnp.asarray(cfg.initial_explore, jnp.int32),
            exploring=jnp.zeros((), bool), done=jnp.zeros((), bool), key=key,
            within=jnp.zeros((), jnp.int32))

    def decide(state: State, pose: Array, target: Array) -> tuple[Array, State, Decision]:
        dtype = pose.dtype
        done, within, look = hold(state.done, state.within, pose, target, task.sigma, task.confirm)
        key, sub = jax.random.split(state.key)
        explore_tau = jax.random.uniform(sub, (n_joints,), dtype, -1, 1) * jnp.asarray(explore, dtype)
        y = tangent(dq.rel(pose, subgoal(pose, target, cfg.step_cap, cfg.final_cap)))
        lim = jnp.asarray(limit, dtype)
        control_tau = jnp.clip(damped_step(state.jac, y, bcfg.damping), -lim, lim)
        exploring = (state.explore_left > 0) & ~done & ~look
        tau = jnp.where(done | look, 0, jnp.where(exploring, explore_tau, control_tau)).astype(dtype)
        new = state._replace(explore_left=state.explore_left - exploring.astype(jnp.int32),
                             exploring=exploring, done=done, key=key, within=within)
        return tau, new, Decision(done=done, exploring=exploring)

    def record(state: State, pose_before: Array, tau: Array, pose_after: Array) -> State:
        """Exploration: accumulate the least-squares fit and take Ĵ from it after the last one; else the secant
        update."""
        dy = tangent(dq.rel(pose_before, pose_after))
        sbb = state.sbb + jnp.outer(tau, tau)
        sby = state.sby + jnp.outer(tau, dy)
        fitted = ridge_solve(sbb, sby).T
        jac = jnp.where(state.exploring, jnp.where(state.explore_left == 0, fitted, state.jac),
                        secant_update(state.jac, tau, dy))
        recorded = state._replace(
            jac=jac, sbb=jnp.where(state.exploring, sbb, state.sbb), sby=jnp.where(state.exploring, sby, state.sby))
        frozen = state.done | looked(state.done, state.within)  # a look teaches nothing
        return jax.tree.map(lambda new, old: jnp.where(frozen, old, new), recorded, state)

    def summary(state: State) -> dict[str, Array]:
        """The condition number of the final Ĵ (large: the estimate lost a direction): √(λmax/λmin) of its
        smaller Gram matrix, by power iteration (no LAPACK call in a study's programs: kmfdq.algebra.spd)."""
        jac = state.jac
        gram = jac @ jac.T if jac.shape[0] < jac.shape[1] else jac.T @ jac
        lo, hi = spd.extreme_eigenvalues(gram)
        return {"jacobian_cond": jnp.sqrt(hi / jnp.maximum(lo, jnp.finfo(lo.dtype).tiny))}

    def retarget(state: State) -> State:
        return state._replace(done=jnp.zeros_like(state.done), within=jnp.zeros_like(state.within))

    return Controller(init, decide, record, summary, retarget, explore_max=cfg.initial_explore)
