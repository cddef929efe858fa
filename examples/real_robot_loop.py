"""KMF-DQ driving an arm of your own, one primitive at a time: observe -> decide -> send the wave -> record.

Two plain functions stand in for the hardware: ``camera()`` returns the end effector's pose as a unit dual
quaternion, and ``send_wave(tau)`` runs one square-wave primitive (eq. 18) on the motors and returns once
the arm has settled. Here they drive a toy planar arm; on a robot they talk to its camera and its motor
drivers. The controller sees poses and the torques it sent, nothing else.
"""
import jax
import jax.numpy as jnp
import numpy as np

from kmfdq import dq, quat
from kmfdq.config import ControllerConfig, TaskConfig
from kmfdq.controllers.kmf_dq import kmfdq

# --- the hardware: a planar 3-link arm whose joints turn by 0.05 rad per N·m of a wave ---------------
LINKS = np.array([0.4, 0.3, 0.2])
q = np.zeros(3)


def pose_of(angles):
    turn = np.cumsum(angles)
    at = [float((LINKS * np.cos(turn)).sum()), float((LINKS * np.sin(turn)).sum()), 0.0]
    return dq.from_rt(quat.from_axis_angle(jnp.array([0.0, 0.0, 1.0]), float(turn[-1])), jnp.array(at))


def camera():
    return pose_of(q)


def send_wave(tau):
    global q
    q = q + 0.05 * np.asarray(tau)


# --- the controller: KMF-DQ for 3 joints with torque limits of 10 N·m ---------------------------------
ctrl = kmfdq(ControllerConfig(), n_joints=3, tau_max=10.0, task=TaskConfig(sigma=0.01))
decide, record = jax.jit(ctrl.decide), jax.jit(ctrl.record)
target = pose_of(np.array([0.6, -0.4, 0.5]))
pose = camera()
state = ctrl.init(jax.random.key(0), pose)
for step in range(150):
    tau, state, decision = decide(state, pose, target)
    if decision.done:
        break
    send_wave(tau)
    seen = camera()
    state = record(state, pose, tau, seen)
    pose = seen
print(f"{'reached' if decision.done else 'not reached'} after {step} primitives, "
      f"DQdist {float(dq.dist(pose, target)):.4f}")
