"""Actuation primitives (eq. 18): square-wave joint torques executed on the MJX arm, then a damping brake.

A primitive is a torque magnitude per joint, tau (n_joints,).  ``execute`` applies the square
wave of eq. 18 from rest for ``Primitive.duration`` seconds and then lets the arm settle for
``Primitive.brake`` seconds with zero torque and each joint's damping raised to what that joint
carries, ``max(brake_damping, brake_rate·M_jj(q))`` with M the joint-space inertia: a joint's speed
decays at about ``brake_rate`` per second on a 0.5 kg link and on an industrial shoulder alike, so
eq. 18's settling means the same on every arm (the simulator's inertia; no controller reads it). The
brake is a passive damper switched on for a fixed time.  One ``lax.scan`` runs both phases.

Under gravity a controller may add an :class:`Actuation`: a holding torque kept through the whole
primitive; ``look`` then leaves the braked arm at that hold (plus a probe's offset) a while longer, so
that its creep, slowed by the brake to a few milliradians, shows the hold's error.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np
from kmfdq.sim.engine import mjx
from kmfdq.sim import mjx_arm

from kmfdq.sim.settings import Primitive  # the one type of a primitive's timing: the config section ``primitive:``

if TYPE_CHECKING:  # what a controller adds to the wave: the controller contract's type (a layer above)
    from kmfdq.controllers.contract import Actuation

__all__ = ["Primitive", "square_wave", "n_steps", "schedule", "execute", "rest"]


def square_wave(tau, t, duration):
    """Eq. 18 with t0 = 0: +tau for t in [0, d/2), -tau for t in [d/2, d], 0 otherwise; tau (...,n), t (...)."""
    tau = jnp.asarray(tau)
    t = jnp.asarray(t, tau.dtype)[..., None]
    sign = jnp.where((t >= 0) & (t < duration / 2), 1.0, 0.0) - jnp.where(
        (t >= duration / 2) & (t <= duration), 1.0, 0.0
    )
    return sign.astype(tau.dtype) * tau


def _round_up(x: float) -> int:
    """Smallest integer >= x, tolerating x a few ulps above an integer (0.3 / 0.002 = 150.00000000000003)."""
    return max(int(math.ceil(x - 1e-9 * max(1.0, abs(x)))), 0)


def n_steps(prim: Primitive, dt: float) -> tuple[int, int]:
    """Physics steps of the wave and of the brake for time step dt (static Python ints)."""
    dt = float(dt)
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be finite and > 0, got {dt}")
    return _round_up(prim.duration / dt), _round_up(prim.brake / dt)


def schedule(prim: Primitive, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-step torque factor (n,) (eq. 18 averaged over each step, times tau) and brake flags (n,) as numpy.

    Step k holds its torque over [k dt, (k+1) dt).  The factor is the mean of eq. 18's sign over that
    interval, so it is exactly +1 / -1 where the interval lies in one half of the wave, and the wave's
    net impulse is zero for every dt (a step straddling d/2 gets 0, one straddling d a fraction).
    """
    n_wave, n_brake = n_steps(prim, dt)
    t0 = np.arange(n_wave, dtype=np.float64) * dt
    t1 = t0 + dt
    half, end = prim.duration / 2, prim.duration
    overlap = lambda a, b: np.clip(np.minimum(t1, b) - np.maximum(t0, a), 0.0, None)
    factor = (overlap(0.0, half) - overlap(half, end)) / dt
    factor = np.round(factor, 12)  # snap 1 - 1e-16 to 1 so that float32 and float64 agree
    factor = np.concatenate([factor, np.zeros(n_brake)])
    braking = np.concatenate([np.zeros(n_wave, bool), np.ones(n_brake, bool)])
    return factor, braking


def _like(tree, ref):
    """tree with every array leaf cast to the dtype of the matching leaf of ref (strong-typed)."""
    return jax.tree_util.tree_map(
        lambda x, r: jnp.asarray(x, r.dtype) if isinstance(r, jax.Array) else x, tree, ref
    )


def execute(model: mjx.Model, data: mjx.Data, tau, prim: Primitive, dt: float,
            act: "Actuation | None" = None, brake_damping=None) -> mjx.Data:
    """Runs primitive tau (n_joints,) (eq. 18, clipped to the torque limit) from rest, then the brake; one lax.scan.

    dt must be the model's time step as a Python float (``Arm.timestep``); prim and dt are
    static (jit with static_argnames=("prim", "dt")).  With ``act`` the holding torque is added (the
    sum clipped to the limit).
    ``brake_damping`` (a traced value, say a trial's) replaces ``prim.brake_damping``.
    Returns the data after the brake, passed through mjx.forward so that its site poses belong to
    its final qpos (as reset's do), with the same dtypes as the input so that feeding it back to the
    jitted function does not retrace.
    """
    factor, braking = schedule(prim, dt)
    lo, hi = model.actuator_ctrlrange[:, 0], model.actuator_ctrlrange[:, 1]
    tau = jnp.clip(jnp.asarray(tau, data.ctrl.dtype), lo, hi)
    normal = model.dof_damping
    floor = jnp.full_like(normal, prim.brake_damping if brake_damping is None else brake_damping)

    def step(d, x):
        f, brake = x
        m_jj = mjx_arm.mass_diagonal(model, d).astype(floor.dtype)  # M at d's state
        braked = jnp.maximum(floor, prim.brake_rate * m_jj)
        m = model.replace(dof_damping=jnp.where(brake, braked, normal))
        ctrl = f * tau if act is None else jnp.clip(act.hold + f * tau, lo, hi)
        d = d.replace(ctrl=ctrl.astype(d.ctrl.dtype))
        return _like(mjx.step(m, d), d), None

    dtype = data.ctrl.dtype
    xs = (jnp.asarray(factor, dtype), jnp.asarray(braking))
    out, _ = jax.lax.scan(step, data, xs)
    # mjx.step leaves positions-derived fields (site poses) at the last step's start: bring them up to date
    return _like(mjx.forward(model, out), data)


def rest(model: mjx.Model, data: mjx.Data, hold, seconds: float, prim: Primitive, dt: float,
         brake_damping=None) -> mjx.Data:
    """The arm left ``seconds`` at the holding torque ``hold`` (n,) with the brake on: the settling
    phase, continued (a reached pose must hold). Static seconds, prim and dt, as in :func:`execute`;
    ``brake_damping`` a number or one per joint (n,)."""
    lo, hi = model.actuator_ctrlrange[:, 0], model.actuator_ctrlrange[:, 1]
    brake = prim.brake_damping if brake_damping is None else brake_damping
    m = model.replace(dof_damping=jnp.full_like(model.dof_damping, brake))
    ctrl = jnp.clip(jnp.asarray(hold, data.ctrl.dtype), lo, hi)

    def step(d, _):
        return _like(mjx.step(m, d.replace(ctrl=ctrl)), d), None

    out, _ = jax.lax.scan(step, data, None, length=max(1, round(seconds / dt)))
    return _like(mjx.forward(model, out), data)
