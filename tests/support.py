"""What the test modules share."""

import contextlib

import jax
import jax.monitoring
import jax.numpy as jnp
import mujoco
import numpy as np

from kmfdq.cli.main import main as kmfdq_main
from kmfdq.sim import mjx_arm
from kmfdq.sim import primitives as P


class Command:
    """One subcommand of the ``kmfdq`` command line, called in this process: ``robustness.main(argv)``."""

    def __init__(self, name: str):
        self.name = name

    def main(self, argv: list[str]) -> dict:
        return kmfdq_main([self.name, *argv])


robustness, compare, adaptation, polygon = Command("run"), Command("compare"), Command("adapt"), Command("polygon")


# The small study the harness tests share (one controller/arm/chunk setting, so they share compiled
# code: the budget is a run-time argument).
SMALL = {
    "seed": 3,
    "trials": {"n": 8, "budget": 30},
    "controller": {"memory": 48, "initial_explore": 4, "reexplore_max": 4},
    "run": {"chunk": 8, "lanes": 8},
}

# XLA's options for the programs a test calls a few times, checked against native MuJoCo or an independent
# reference with tolerances far above float32 round-off: XLA's compile time is what counts there.
FAST_COMPILE = {"xla_backend_optimization_level": 0}

# What a trial's result is: the arrays compared across batches, device counts and entry points.
TRAJECTORY = ("q_start", "q_target", "link_scale", "link_masses", "target", "final_pose", "steps",
              "control_steps", "done_step", "reason", "reexplored", "dist_trace", "tau_trace", "pose_trace",
              "qpos_trace")


def ambient_dtype():
    """The ambient float dtype (float32, or float64 under JAX_ENABLE_X64=1)."""
    return jnp.zeros(()).dtype


def check_derivatives(name, f, args):
    """Values, jax.grad (of a fixed random projection), jacfwd and jacrev of f w.r.t. all args are
    finite at every point (one jitted, vmapped program per op); f may return a pytree."""
    args = tuple(jnp.asarray(np.asarray(a), ambient_dtype()) for a in args)
    argnums = tuple(range(len(args)))
    proj = jax.tree_util.tree_map(
        lambda s: jnp.asarray(np.random.default_rng(0).normal(size=s.shape), ambient_dtype()),
        jax.eval_shape(f, *(a[0] for a in args)),
    )
    scalar = lambda *a: sum(jnp.sum(p * o)  # noqa: E731
                            for p, o in zip(jax.tree_util.tree_leaves(proj), jax.tree_util.tree_leaves(f(*a))))
    transforms = {"value": f, "grad": jax.grad(scalar, argnums), "jacfwd": jax.jacfwd(f, argnums),
                  "jacrev": jax.jacrev(f, argnums)}

    @jax.jit
    def all_finite(*a):
        def point(*b):
            return {k: jnp.all(jnp.array([jnp.all(jnp.isfinite(l)) for l in jax.tree_util.tree_leaves(tr(*b))]))
                    for k, tr in transforms.items()}

        return jax.vmap(point)(*a)

    res = all_finite(*args)
    bad = {k: np.nonzero(~np.asarray(v))[0].tolist() for k, v in res.items() if not np.all(np.asarray(v))}
    assert not bad, f"{name}: non-finite at point indices {bad}"


def native_rollout(params, qpos, tau, prim):
    """Reference: mj_step loop on the same MJCF with the same per-step torques and the same brake."""
    m = mujoco.MjModel.from_xml_string(mjx_arm.mjcf(params))
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_forward(m, d)
    factor, braking = P.schedule(prim, params.timestep)
    tau = np.clip(tau, -np.asarray(params.torque_limit), np.asarray(params.torque_limit))
    normal = m.dof_damping.copy()
    for f, b in zip(factor, braking):
        # the brake of primitives.execute: each joint at max(floor, rate·M_jj) of the state d holds
        braked = np.maximum(prim.brake_damping, prim.brake_rate * mjx_arm.native_mass_diagonal(m, d))
        m.dof_damping[:] = braked if b else normal
        d.ctrl[:] = f * tau
        mujoco.mj_step(m, d)
    m.dof_damping[:] = normal
    mujoco.mj_forward(m, d)  # as execute does: site poses of the final qpos
    return m, d


def lapack_calls(cfg, controller) -> dict[str, list[str]]:
    """The LAPACK kernels (custom calls) in a study's chunk, start and summary programs, as {program: names}
    with the empty ones left out, for ``controller`` (a registered name, or a Controller as
    ``sweep.programs`` takes it) on ``cfg`` (a SweepConfig or its dict). Lowered, not compiled; after a study
    of the same programs in this process the trace is reused."""
    from kmfdq import config
    from kmfdq.controllers import registry
    from kmfdq.harness import family, prefetch, rollout, sweep

    cfg = cfg if isinstance(cfg, config.SweepConfig) else config.from_dict(config.SweepConfig, cfg)
    if isinstance(controller, str):
        spec = registry.get(controller)
        fam = family.family(spec, cfg)
        ro = sweep.programs(cfg, fam, spec)
        knobs = [family.knobs(fam, cfg)[k] for k in fam.knobs]
    else:
        ro, knobs = sweep.programs(cfg, controller), []
    dtype, b = ambient_dtype(), cfg.run.lanes
    setup = rollout.nominal_setup(cfg.arm, b, 1, dtype)._replace(
        sigma=jnp.full((b,), cfg.task.sigma, dtype), knobs=jnp.tile(jnp.asarray(knobs, dtype).reshape(1, -1), (b, 1)))
    spec_of = lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype)  # noqa: E731
    args = jax.tree.map(spec_of, (setup, jnp.zeros((b, cfg.arm.n), dtype), jax.random.split(jax.random.key(0), b)))
    jitted = lambda f: getattr(f, "jitted", f)  # noqa: E731  (a named controller's programs are stored)
    carry = jax.eval_shape(jitted(ro.start), *args)
    block = jax.tree.map(prefetch._lanes(ro, b), (setup, jax.ShapeDtypeStruct((b, 8), dtype), carry))
    texts = {"run_chunk": jitted(ro.run_chunk).lower(*block).as_text(),
             "start": jitted(ro.start).lower(*args).as_text(),
             "summary": jitted(ro.summary).lower(block[0], block[2].cstate).as_text()}
    found = {k: sorted({w.split("(")[0] for w in t.replace('"', " ").split() if "lapack_" in w})
             for k, t in texts.items()}
    return {k: v for k, v in found.items() if v}


@contextlib.contextmanager
def compiles():
    """The names of the programs XLA compiles (or reads from the persistent cache) inside the block, as a list."""
    names = []

    def listen(event, secs, **kw):
        if event == "/jax/core/compile/backend_compile_duration":
            names.append(kw.get("fun_name"))

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        yield names
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)


def as_another_process():
    """Forgets what this process loaded and compiled of stored programs, as a fresh process starts."""
    from kmfdq._runtime import stored

    stored._LOADED.clear()
    stored._COMPILED.clear()
