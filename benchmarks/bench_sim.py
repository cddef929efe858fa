"""Simulator benchmark: MJX env-steps/s vs native mujoco.rollout, residual speed after the brake, time-step study.

  python benchmarks/bench_sim.py [--quick] [--out results.json] [--host-devices 2] [--preset ur5e]

Throughput: B arms each run one primitive's worth of steps (eq. 18 wave, then zero torque) from
random starts (|tau_j| up to each joint's limit); MJX is a jitted, vmapped lax.scan of mjx.step (timed after
compilation, best of --repeats, interleaved with the native runs), native is mujoco.rollout with 2 threads on the
same time step, controls and step count.  ``mjx+flags`` also disables constraint/sensor/warm-start work
(irrelevant here: the arm has no constraints, so mjx.forward skips the solver either way).
``execute`` is kmfdq.sim.primitives.execute (wave + damping brake) vmapped, on the model as built (a sparse
joint-space inertia) and with MJX's dense default (``execute dense M``).  Env-steps per CPU-second
(process CPU time, all threads) are printed too: steadier than wall time on a shared machine, and
they show that XLA runs the MJX batch on about one core while the rollout uses two.

Settle: max |qvel| after primitives.execute (0.3 s wave + 0.1 s brake) for random starts and random
|tau_j| <= limit_j, plus the corners ±limit.

Time step: a few representative primitives (wave + brake; |tau| <= 10 and <= 1) on native MuJoCo
(float64; MJX matches it to ~1e-6 in float32) for several dt, end-effector pose compared with dt = 1 ms
every 20 ms along the trajectory and at rest after the brake (all the controller observes); the paper
arm only (``--preset paper3``, the default).
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import time


from kmfdq.cli import common as cli  # noqa: E402
from kmfdq._runtime import xla_flags

xla_flags.apply(sys.argv, default=1)  # before jax starts: XLA fixes the CPU device count then

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from jax.sharding import Mesh, NamedSharding, PartitionSpec  # noqa: E402
from kmfdq.sim.engine import mjx  # noqa: E402
from mujoco import rollout as mj_rollout  # noqa: E402

from kmfdq.sim import mjx_arm, arm  # noqa: E402
from kmfdq.sim import primitives as P  # noqa: E402
from kmfdq.config import to_dict  # noqa: E402

TORQUE_MAX = 10.0  # the paper arm's limit: the time-step study's scale


def random_batch(key, batch, params):
    """Random starts q0 (B,n) in [-pi, pi) and primitives tau (B,n) within each joint's torque limit."""
    k1, k2 = jax.random.split(key)
    lim = jnp.asarray(params.torque_limit)
    q0 = jax.random.uniform(k1, (batch, params.n), minval=-math.pi, maxval=math.pi)
    tau = jax.random.uniform(k2, (batch, params.n), minval=-lim, maxval=lim)
    return q0, tau


def mjx_rollout_fn(model, factor):
    """Jitted (q0 (B,3), tau (B,3)) -> final qpos (B,3): vmapped lax.scan of mjx.step under ctrl = factor_k tau."""
    factor = jnp.asarray(factor, model.body_pos.dtype)

    def one(q0, tau):
        def body(d, f):
            return mjx.step(model, d.replace(ctrl=f * tau)), None

        data, _ = jax.lax.scan(body, mjx_arm.reset(model, q0), factor)
        return data.qpos

    return jax.jit(jax.vmap(one))


def mjx_execute_fn(model, prim, dt):
    """Jitted (q0, tau) -> final qpos of primitives.execute (wave + brake), vmapped."""

    def one(q0, tau):
        return P.execute(model, mjx_arm.reset(model, q0), tau, prim, dt).qpos

    return jax.jit(jax.vmap(one))


def native_states(mj_model, q0):
    """Full-physics initial states (B, nstate) at rest at q0 (B,3)."""
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    data = mujoco.MjData(mj_model)
    out = np.zeros((len(q0), mujoco.mj_stateSize(mj_model, spec)))
    for i, q in enumerate(np.asarray(q0, np.float64)):
        mujoco.mj_resetData(mj_model, data)
        data.qpos[:] = q
        mujoco.mj_getState(mj_model, data, out[i], spec)
    return out


def timed(fn):
    """(wall s, process CPU s over all threads) of one call fn()."""
    wall, cpu = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - wall, time.process_time() - cpu


def no_while_in_step(model):
    """True when one mjx.step traces to no while loop (the constraint solver is a while loop)."""
    jaxpr = jax.make_jaxpr(mjx.step)(model, mjx_arm.reset(model, jnp.zeros(model.nq)))
    return "while" not in str(jaxpr)


def throughput(params, prim, batches, repeats, key):
    """Env-steps/s of MJX (as built, with extra disable flags, and execute) and of native rollout per batch size."""
    mj_model, model = mjx_arm.build(params)
    dense = model.replace(opt=model.opt.replace(jacobian=mjx.JacobianType.DENSE))  # MJX's default below 60 joints
    factor, _ = P.schedule(prim, params.timestep)
    n = len(factor)
    flags = mjx.DisableBit.CONSTRAINT | mjx.DisableBit.SENSOR | mjx.DisableBit.WARMSTART
    flagged = model.replace(opt=model.opt.replace(disableflags=model.opt.disableflags | flags))
    rows = []
    datas = [mujoco.MjData(mj_model) for _ in range(2)]
    with mj_rollout.Rollout(nthread=2) as pool:
        for batch in batches:
            key, sub = jax.random.split(key)
            q0, tau = random_batch(sub, batch, params)
            fns = {
                "mjx": mjx_rollout_fn(model, factor),
                "mjx+flags": mjx_rollout_fn(flagged, factor),
                "execute": mjx_execute_fn(model, prim, params.timestep),
                "execute dense M": mjx_execute_fn(dense, prim, params.timestep),
            }
            compile_s, outs = {}, {}
            for name, fn in fns.items():
                t = time.perf_counter()
                outs[name] = np.asarray(jax.block_until_ready(fn(q0, tau)))
                compile_s[name] = time.perf_counter() - t
            state0 = native_states(mj_model, q0)
            control = factor[None, :, None] * np.asarray(tau, np.float64)[:, None, :]
            states, _ = pool.rollout(mj_model, datas, state0, control)
            native_qpos = states[:, -1, 1 : 1 + mj_model.nq]
            calls = {name: (lambda fn=fn: jax.block_until_ready(fn(q0, tau))) for name, fn in fns.items()}
            devices = jax.devices()
            if len(devices) > 1 and batch % len(devices) == 0:  # --host-devices: the batch split over CPU devices
                sharding = NamedSharding(Mesh(np.array(devices), ("batch",)), PartitionSpec("batch"))
                qs, ts = jax.device_put(q0, sharding), jax.device_put(tau, sharding)
                fn = fns["mjx"]
                jax.block_until_ready(fn(qs, ts))
                calls[f"mjx/{len(devices)}dev"] = lambda: jax.block_until_ready(fn(qs, ts))
            calls["native"] = lambda: pool.rollout(mj_model, datas, state0, control)
            best = {name: math.inf for name in calls}
            best_cpu = dict(best)
            for _ in range(repeats):  # interleaved, so that load from other processes hits all alike
                for name, call in calls.items():
                    wall, cpu = timed(call)
                    best[name], best_cpu[name] = min(best[name], wall), min(best_cpu[name], cpu)
            rate = {name: batch * n / s for name, s in best.items()}
            rate_cpu = {name: batch * n / s for name, s in best_cpu.items()}
            rows.append(
                dict(
                    batch=batch,
                    steps=n,
                    steps_per_s=rate,
                    steps_per_cpu_s=rate_cpu,
                    native_over_mjx=rate["native"] / rate["mjx"],
                    native_over_mjx_flags=rate["native"] / rate["mjx+flags"],
                    execute_sparse_over_dense=rate["execute"] / rate["execute dense M"],
                    compile_s=compile_s,
                    max_qpos_diff_mjx_native=float(np.abs(outs["mjx"] - native_qpos).max()),
                )
            )
            r = rows[-1]
            print(
                f"B={batch:5d}  mjx {rate['mjx']:>10,.0f}  mjx+flags {rate['mjx+flags']:>10,.0f}  "
                f"execute {rate['execute']:>10,.0f} (dense M {rate['execute dense M']:>10,.0f})  "
                f"native(2 thr) {rate['native']:>10,.0f} env-steps/s  "
                f"native/mjx {r['native_over_mjx']:.2f}  |dq| {r['max_qpos_diff_mjx_native']:.1e}  "
                f"(compile {compile_s['mjx']:.0f} s)\n"
                f"         per CPU-second: mjx {rate_cpu['mjx']:>10,.0f}  native {rate_cpu['native']:>10,.0f}"
                + "".join(f"  {k} {rate[k]:,.0f}/s ({rate_cpu[k]:,.0f}/CPU-s)" for k in rate if "dev" in k),
                flush=True,
            )
    return rows, no_while_in_step(model)


def settle(params, prim, batch, key):
    """Residual max |qvel| (rad/s) after primitives.execute, random primitives and the ±limit corners."""
    _, model = mjx_arm.build(params)
    fn = jax.jit(jax.vmap(lambda q0, tau: P.execute(model, mjx_arm.reset(model, q0), tau, prim, params.timestep).qvel))
    k1, k2 = jax.random.split(key)
    q0, tau = random_batch(k1, batch, params)
    speed = np.abs(np.asarray(fn(q0, tau))).max(axis=-1)
    n = params.n
    signs = np.array(np.meshgrid(*[[-1.0, 1.0]] * n, indexing="ij")).reshape(n, -1).T  # (2^n, n)
    corners = jnp.asarray(np.tile(signs, (max(1, batch // len(signs)), 1)) * np.asarray(params.torque_limit), q0.dtype)
    q0c, _ = random_batch(k2, len(corners), params)
    speed_c = np.abs(np.asarray(fn(q0c, corners))).max(axis=-1)
    out = dict(
        batch=batch,
        random_max=float(speed.max()),
        random_p50=float(np.median(speed)),
        random_p99=float(np.percentile(speed, 99)),
        corners_max=float(speed_c.max()),
        corners_p99=float(np.percentile(speed_c, 99)),
    )
    print(
        f"residual max|qvel| after the {prim.brake:g} s brake (max({prim.brake_damping:g} N m s/rad, "
        f"{prim.brake_rate:g}/s·M_jj)): random "
        f"max {out['random_max']:.1e} (p50 {out['random_p50']:.1e}, p99 {out['random_p99']:.1e}), "
        f"±limit corners max {out['corners_max']:.1e} rad/s  (B={batch} each)",
        flush=True,
    )
    return out


def native_trajectory(params, prim, q0, tau, every):
    """End-effector (pos (K,3), R (K,3,3)) at t = 0, every, 2 every, ... through wave + brake, native MuJoCo."""
    m = mujoco.MjModel.from_xml_string(mjx_arm.mjcf(params))
    d = mujoco.MjData(m)
    d.qpos[:] = q0
    mujoco.mj_forward(m, d)
    factor, braking = P.schedule(prim, params.timestep)
    stride = round(every / params.timestep)
    assert abs(stride * params.timestep - every) < 1e-12, (every, params.timestep)
    normal = m.dof_damping.copy()
    pos, rot = [d.site_xpos[0].copy()], [d.site_xmat[0].reshape(3, 3).copy()]
    for k, (f, b) in enumerate(zip(factor, braking), start=1):
        braked = np.maximum(prim.brake_damping, prim.brake_rate * mjx_arm.native_mass_diagonal(m, d))
        m.dof_damping[:] = braked if b else normal
        d.ctrl[:] = f * tau
        mujoco.mj_step(m, d)
        if k % stride == 0:
            mujoco.mj_kinematics(m, d)  # mj_step leaves site poses at the start of the step
            pos.append(d.site_xpos[0].copy())
            rot.append(d.site_xmat[0].reshape(3, 3).copy())
    return np.array(pos), np.array(rot)


def timestep_study(prim, dts, reference_dt, fine_dt, every, n_prims, torque_max, seed):
    """Max ee position (m) / rotation (rad) deviation from dt = reference_dt over the trajectory and at rest.

    Also the deviation from dt = fine_dt, an estimate of each dt's error against the converged motion.
    """
    rng = np.random.default_rng(seed)
    q0s = rng.uniform(-math.pi, math.pi, (n_prims, 3))
    q0s[0] = np.deg2rad([125.0, 0.0, -15.0])  # Table 2's start
    taus = rng.uniform(-torque_max, torque_max, (n_prims, 3))
    taus[0] = np.array([6.0, -4.0, 3.0]) * torque_max / TORQUE_MAX
    traj = {
        dt: [native_trajectory(arm.Arm(timestep=dt), prim, q, t, every) for q, t in zip(q0s, taus)]
        for dt in sorted(set(dts) | {reference_dt, fine_dt})
    }

    def deviation(dt, ref):
        """(max pos, max rot, final pos, final rot) deviation of dt's trajectories from ref's."""
        out = np.zeros(4)
        for (p, r), (p_ref, r_ref) in zip(traj[dt], traj[ref]):
            assert len(p) == len(p_ref)
            e_pos = np.linalg.norm(p - p_ref, axis=-1)
            cos = (np.einsum("kij,kij->k", r, r_ref) - 1) / 2  # trace(R^T R_ref) = 1 + 2 cos(angle)
            e_rot = np.arccos(np.clip(cos, -1, 1))
            out = np.maximum(out, [e_pos.max(), e_rot.max(), e_pos[-1], e_rot[-1]])
        return [float(v) for v in out]

    rows = []
    for dt in dts:
        dev, fine = deviation(dt, reference_dt), deviation(dt, fine_dt)
        rows.append(dict(dt=dt, steps=sum(P.n_steps(prim, dt)),
                         max_pos_err_m=dev[0], max_rot_err_rad=dev[1], final_pos_err_m=dev[2], final_rot_err_rad=dev[3],
                         max_pos_err_vs_fine_m=fine[0], max_rot_err_vs_fine_rad=fine[1]))
    within = lambda keys: [r["dt"] for r in rows if max(r[k] for k in keys) <= 1e-3]
    largest = max(within(("max_pos_err_m", "max_rot_err_rad")), default=None)
    largest_final = max(within(("final_pos_err_m", "final_rot_err_rad")), default=None)
    print(f"\ntime-step study, |tau| <= {torque_max:g}, {n_prims} primitives ({prim.duration:g} s wave + "
          f"{prim.brake:g} s brake): ee deviation from dt = {reference_dt} s sampled every {every * 1e3:g} ms "
          f"(max over the trajectory, and at rest at the end); last two: max vs dt = {fine_dt} s")
    print(f"{'dt (s)':>8} {'steps':>6} {'pos (m)':>9} {'rot (rad)':>9} {'end pos':>9} {'end rot':>9}"
          f" | {'pos fine':>9} {'rot fine':>9}")
    for r in rows:
        print(f"{r['dt']:>8g} {r['steps']:>6d} {r['max_pos_err_m']:>9.2e} {r['max_rot_err_rad']:>9.2e} "
              f"{r['final_pos_err_m']:>9.2e} {r['final_rot_err_rad']:>9.2e} | "
              f"{r['max_pos_err_vs_fine_m']:>9.2e} {r['max_rot_err_vs_fine_rad']:>9.2e}")
    print(f"largest dt within 1e-3 (m and rad) of dt = {reference_dt}: over the trajectory {largest}, "
          f"at rest after the brake {largest_final}")
    return dict(torque_max=torque_max, reference_dt=reference_dt, fine_dt=fine_dt, every_s=every,
                n_primitives=n_prims, rows=rows,
                largest_dt_within_1e3=largest, largest_dt_within_1e3_final=largest_final)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="small batches, few repeats (a smoke test)")
    parser.add_argument("--out", default=None, help="write the results as JSON to this path")
    parser.add_argument("--repeats", type=int, default=None, help="timed repeats per case (best is kept)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--host-devices", type=int, default=1,
                        help="also time MJX with the batch sharded over this many XLA CPU devices")
    parser.add_argument("--preset", default="paper3", choices=sorted(arm.PRESETS), help="the arm to step")
    args = parser.parse_args()
    args.out = cli.out_file(args.out)  # a bad --out stops before any work

    params, prim = arm.Arm(preset=args.preset), P.Primitive()
    batches = (1, 100) if args.quick else (1, 100, 1000)
    repeats = args.repeats or (2 if args.quick else 7)
    key = jax.random.key(args.seed)
    k_tp, k_settle = jax.random.split(key)
    print(
        f"jax {jax.__version__} ({jax.default_backend()}, {jnp.zeros(()).dtype}), mujoco {mujoco.__version__}, "
        f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}; arm {args.preset} ({params.n} joints), "
        f"dt = {params.timestep} s, "
        f"{sum(P.n_steps(prim, params.timestep))} steps per primitive",
        flush=True,
    )
    rows, no_solver = throughput(params, prim, batches, repeats, k_tp)
    print(f"mjx.step traces to no while loop (solver skipped, no constraints): {no_solver}")
    residual = settle(params, prim, 256 if args.quick else 4096, k_settle)
    dts = (0.002, 0.005) if args.quick else (0.0005, 0.001, 0.002, 0.004, 0.005, 0.01)
    studies = [timestep_study(prim, dts, 0.001, 1e-4, 0.02, 2 if args.quick else 8, t, args.seed)
               for t in (10.0, 1.0)] if args.preset == "paper3" else []
    results = dict(
        meta=dict(
            jax=jax.__version__,
            mujoco=mujoco.__version__,
            backend=jax.default_backend(),
            dtype=str(jnp.zeros(()).dtype),
            cpus=os.cpu_count(),
            load_after=os.getloadavg()[0],
            machine=platform.machine(),
            quick=args.quick,
            host_devices=len(jax.devices()),
            repeats=repeats,
        ),
        params=dict(arm=to_dict(params), primitive=to_dict(prim)),
        throughput=rows,
        solver_skipped=no_solver,
        residual_speed=residual,
        timestep_study=studies,
    )
    cli.write_json(args.out, results)


if __name__ == "__main__":
    cli.run(main)
