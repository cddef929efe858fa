"""Your own controller: a factory registered once, then run by name as the built-in ones are."""
import jax
import jax.numpy as jnp

import kmfdq
from kmfdq import dq
from kmfdq.controllers import Controller, Decision


def random_walk(settings):
    """The study's settings in (the task, the controller sections, the arm's joint count and torque
    limits), a Controller out: pure single-trial functions of arrays, run inside the batched programs."""
    n, sigma = settings.arm.n, settings.task.sigma
    scale = settings.controller.explore_scale * jnp.asarray(settings.arm.torque_limit)

    def decide(key, pose, target):
        key, sub = jax.random.split(key)
        done = dq.dist(pose, target) < sigma
        tau = jnp.where(done, 0.0, jax.random.uniform(sub, (n,), pose.dtype, -1, 1) * scale)
        return tau.astype(pose.dtype), key, Decision(done=done, exploring=jnp.zeros((), bool))

    return Controller(init=lambda key, pose: key, decide=decide,
                      record=lambda key, before, tau, after: key, summary=lambda key: {})


kmfdq.register_controller("random_walk", random_walk)
study = {"trials": {"n": 4, "budget": 10}}                           # the default study, smaller
r = kmfdq.run(study, controller="random_walk", progress=False)      # or out="runs/mine": a run directory
reached, final = r.metrics["success_rate"], r.arrays["final_dist"].round(2)
print(f"random_walk: {reached:.0%} reached, final DQdist {final}")
