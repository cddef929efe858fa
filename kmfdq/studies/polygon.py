"""The polygon experiment (Section 5, Table 2, Figs. 3–6): reach target poses in order.

The controller's memory is kept from one target to the next: between targets the harness calls
the controller's ``retarget`` (KMF-DQ: stop holding, a fresh re-exploration allowance). Joint
angles are read from the simulator for Fig. 5 only.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from kmfdq.algebra import dq, quat
from kmfdq._runtime import xla_flags
from kmfdq.config import PolygonConfig
from kmfdq.config.keys import ProgramKey
from kmfdq.controllers import registry
from kmfdq.controllers.registry import Registered, Settings
from kmfdq.errors import check
from kmfdq.harness import results, rollout
from kmfdq.output import rundir
from kmfdq.studies.study import Result, load

CHUNK = 10


def target_poses(cfg: PolygonConfig) -> jnp.ndarray:
    """Table 2's targets as unit DQs (position, Euler XYZ → r + ε/2·t·r)."""
    pos = jnp.asarray([t.position for t in cfg.targets])
    r = quat.from_euler_xyz(jnp.asarray([t.euler_xyz for t in cfg.targets]))
    return dq.from_rt(r, pos.astype(r.dtype))


def run(cfg: PolygonConfig, controller: "str | Registered | None" = None) -> dict:
    """Reaches each target in turn with a registered controller (None: KMF-DQ); returns per-target traces
    and results."""
    spec = registry.resolve(controller)
    check(isinstance(spec, Registered), "controller", "a registered controller (the polygon builds it from the config)")
    ctrl = spec.build(cfg)
    key = ProgramKey("", Settings.of(cfg), CHUNK, 1, devices=1)  # one trial, the controller's settings as constants
    ro = rollout.make_rollout(key, ctrl)
    dtype = jnp.zeros(()).dtype
    arms = rollout.nominal_setup(cfg.arm, 1, cfg.budget, dtype, cfg.primitive)
    q0 = jnp.deg2rad(jnp.asarray([cfg.start_deg], dtype))
    key = jax.random.split(jax.random.key(cfg.seed), 1)
    carry = ro.start(arms, q0, key)
    start_pose = np.asarray(carry.pose[0])
    fresh = jax.tree.map(np.asarray, carry.stats)  # a host copy: run_chunk donates its carry
    segments = []
    for target in target_poses(cfg):
        targets = target[None]
        carry = carry._replace(stats=fresh, cstate=ro.retarget(arms, carry.cstate))
        traces = []
        while True:
            carry, trace, _ = ro.run_chunk(arms, targets, carry)
            traces.append([np.asarray(x)[:, 0] for x in trace])
            if bool(rollout.finished(carry.stats, cfg.budget)[0]):
                break
        st = jax.tree.map(lambda x: int(x[0]), carry.stats)
        n = st.steps
        dist, tau, pose, qpos = (np.concatenate(x)[:n + 1] for x in zip(*traces))
        pos_err, ori_err = results.errors(carry.pose[:1], targets)
        segments.append(dict(
            target=np.asarray(target), reached=st.done_step >= 0 and not st.nan, steps=n,
            control_steps=st.control_steps, dist=dist, tau=tau[:n], pose=pose[:n], qpos=qpos[:n],
            pos_err_mm=float(1000 * pos_err[0]), ori_err_deg=float(np.rad2deg(ori_err[0])),
        ))
    return dict(start_pose=start_pose, q_start=np.asarray(q0[0]), segments=segments)


def metrics(r: dict) -> dict:
    """Per-target steps and final errors."""
    return dict(
        all_reached=all(s["reached"] for s in r["segments"]),
        targets=[dict(target=i + 1, reached=bool(s["reached"]), steps=s["steps"],
                      control_steps=s["control_steps"], pos_err_mm=s["pos_err_mm"],
                      ori_err_deg=s["ori_err_deg"]) for i, s in enumerate(r["segments"])],
    )


def arrays(r: dict) -> dict:
    """Flat arrays for the run directory's npz."""
    out = dict(start_pose=r["start_pose"], q_start=r["q_start"])
    for i, s in enumerate(r["segments"]):
        for k in ("target", "dist", "tau", "pose", "qpos"):
            out[f"t{i + 1}_{k}"] = s[k]
    return out


def study(cfg_or_path: Any, controller: "str | Registered | None" = None, out: str | Path | None = None,
          overwrite: bool = False) -> Result:
    """The polygon experiment as a study: ``metrics`` (per target: reached, steps, errors) and ``arrays``;
    with ``out``, a run directory with the config, metrics, arrays and Figs. 3–6."""
    xla_flags.apply_if_unstarted()
    cfg = load(cfg_or_path, PolygonConfig)
    path = rundir.create(out, "polygon", overwrite) if out is not None else None
    r = run(cfg, controller)
    m, a = metrics(r), arrays(r)
    if path is not None:
        from kmfdq.output import plots  # matplotlib only when figures are written

        plots.polygon_figures(r, path)
        rundir.save(path, cfg, m, a)
    return Result(cfg, m, a, path)
