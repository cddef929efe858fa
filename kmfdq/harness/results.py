"""A study's per-trial arrays and their summary metrics: reached, steps, errors, failure reasons."""

from __future__ import annotations

import enum

import jax
import numpy as np

from kmfdq.algebra import dq, quat

REST_S = 1.0
"""Seconds a reached pose is left at the controller's final holding torque (brake on) to show it holds
(``kmfdq.harness.rollout`` rests the arm)."""


class Reason(enum.IntEnum):
    """How a trial ended, as stored per trial in the arrays (``reason``)."""

    SUCCESS = 0  # the controller held within σ of the target
    BUDGET = 1  # the control budget (or the trace's horizon) ran out first
    NAN = 2  # the simulation or the controller produced a non-finite pose
    OFF_TARGET = 3  # the controller held where the true pose is not within σ (it saw a noisy pose within σ)


REASONS = tuple(r.name.lower() for r in Reason)

# The arrays the harness writes itself; a controller's summary entries may not reuse these names.
HARNESS_ARRAYS = ("q_start", "q_target", "link_scale", "link_masses", "target", "final_pose", "steps",
                  "control_steps", "done_step", "done_control_step", "reached", "reason", "pos_err_m",
                  "ori_err_rad", "final_dist", "dist_trace", "tau_trace", "pose_trace", "qpos_trace",
                  "lane_steps", "event_at", "explored_after", "after_link_scale", "after_mass_scale",
                  "after_joint_offset_rad", "after_tool", "after_tool_quat", "rest_pose", "rest_drift", "rest_dist")


TRACES = ("dist_trace", "tau_trace", "pose_trace", "qpos_trace")
"""The per-primitive arrays (trials, horizon, ...)."""


def split(r: dict, sizes: list[int], horizons: list[int]) -> list[dict]:
    """The arrays of studies run side by side (``sweep.run_cells``): trials in blocks of ``sizes``, each
    study's traces cut to its own horizon; a scalar (``lane_steps``) is shared."""
    out, at = [], 0
    for m, h in zip(sizes, horizons):
        cut = lambda k, v: v[:, :h] if k in TRACES else v
        out.append({k: v if v.ndim == 0 else cut(k, v[at:at + m]) for k, v in r.items()})
        at += m
    return out


ROWS = 16
"""Rows per call of the harness's op-by-op arithmetic on per-trial arrays (:func:`rowwise`)."""


def rowwise(f, *xs, rows: int = ROWS):
    """``f`` over the leading axis of pytrees of arrays (numpy or JAX, typed PRNG keys too) in calls of
    exactly ``rows`` rows, the last padded with copies of its last row; the results as numpy arrays. An
    op-by-op ``f`` then compiles its operations for one shape, not once more for every trial count (a
    grid's cells together), and a vmapped program rounds a row alike whatever the rows around it."""
    b = jax.tree.leaves(xs)[0].shape[0]
    if b == 0:
        return jax.tree.map(np.asarray, f(*xs))
    outs = []
    for i in range(0, b, rows):
        at = np.minimum(np.arange(i, i + rows), b - 1)
        outs.append(f(*jax.tree.map(lambda x: x[at], xs)))
    return jax.tree.map(lambda *y: np.concatenate([np.asarray(v) for v in y])[:b], *outs)


def distances(a, b) -> np.ndarray:
    """DQdist between poses (op by op, as :func:`rowwise`)."""
    return rowwise(dq.dist, a, b)


def errors(pose, target) -> tuple[np.ndarray, np.ndarray]:
    """Final position error (m) and orientation error (rad) between poses."""
    return rowwise(_errors, pose, target)


def _errors(pose, target):
    pos = np.linalg.norm(np.asarray(dq.translation(pose) - dq.translation(target)), axis=-1)
    ori = np.asarray(quat.angle(quat.mul(quat.conj(dq.rotation(pose)), dq.rotation(target))))
    return pos, ori


def collect(trials, targets, stats, pose, final_dist, traces, summary: dict, lane_steps: int, after,
            rested=None) -> dict:
    """The run's per-trial numpy arrays (see ``HARNESS_ARRAYS``) plus the controller's summary entries.

    Every argument holds the same n trials: the draws, target poses, the rollout's ``Stats``, final
    poses and their distance to the targets, the traces ``(dist, tau, pose, qpos)`` (n, horizon, ...)
    the controller's ``summary`` (name → (n,)), and ``after``, each trial's ``arm.Change`` after its last event.
    ``rested`` (under gravity): the poses after the rest of ``REST_S`` at the holding torque.
    """
    clash = sorted(set(summary) & set(HARNESS_ARRAYS))
    if clash:
        raise ValueError(f"controller summary entries {clash} clash with the harness's own arrays")
    st = {k: np.asarray(v) for k, v in stats._asdict().items()}
    pose, target = np.asarray(pose), np.asarray(targets)
    pos_err, ori_err = errors(pose, target)
    reached = st["done_step"] >= 0
    reason = np.where(reached, Reason.SUCCESS, np.where(st["nan"], Reason.NAN,
                                                        np.where(st["held"], Reason.OFF_TARGET, Reason.BUDGET)))
    dist, tau, poses, qpos = traces
    return dict(
        q_start=np.asarray(trials.q_start), q_target=np.asarray(trials.q_target),
        link_scale=np.asarray(trials.link_scale), link_masses=np.asarray(trials.link_masses),
        target=target, final_pose=pose,
        steps=st["steps"], control_steps=st["control_steps"],
        done_step=st["done_step"], done_control_step=st["done_control_step"],
        reached=reached, reason=reason.astype(np.int64),
        pos_err_m=pos_err, ori_err_rad=ori_err,
        final_dist=final_dist,
        dist_trace=dist, tau_trace=tau, pose_trace=poses, qpos_trace=qpos,
        lane_steps=np.asarray(lane_steps),  # primitives stepped by all lanes, empty ones included
        event_at=np.asarray(trials.event_at), explored_after=st["explored_after"],
        after_link_scale=np.asarray(trials.link_scale) * after.link_scale,
        after_mass_scale=np.asarray(after.mass_scale), after_joint_offset_rad=np.asarray(after.joint_offset),
        after_tool=np.asarray(after.tool), after_tool_quat=np.asarray(after.tool_quat),
        **({} if rested is None else dict(rest_pose=np.asarray(rested), rest_drift=distances(pose, rested),
                                          rest_dist=distances(rested, target))),
        **{k: np.asarray(v) for k, v in summary.items()},
    )


def metrics(budget: int, r: dict, sigma: float | None = None) -> dict:
    """Summary metrics of a run (success counts every primitive; the *_control_steps one only control).

    ``summary`` holds the mean over trials of each of the controller's summary entries. Under gravity
    (``rest_*`` arrays) ``rest`` says how the reached poses held through the rest (within ``sigma``).
    """
    ok = r["reached"] & (r["done_step"] <= budget)
    ok_ctrl = r["reached"] & (r["done_control_step"] <= budget)
    steps = r["done_step"][ok]
    med = lambda x: float(np.median(x)) if x.size else None
    p90 = lambda x: float(np.percentile(x, 90)) if x.size else None
    failures = {r_.name.lower(): int(np.sum(r["reason"] == r_)) for r_ in Reason if r_ != Reason.SUCCESS}
    # Reached, but only after spending more than the budget on primitives (exploration included).
    failures["over_budget_with_exploration"] = int(np.sum(r["reached"] & ~ok))
    return dict(
        trials=int(r["reached"].size),
        budget=budget,
        success_rate=float(ok.mean()),
        success_rate_control_steps=float(ok_ctrl.mean()),
        steps_median=med(steps),
        steps_p90=p90(steps),
        control_steps_median=med(r["done_control_step"][ok_ctrl]),
        pos_err_mm_median=med(1000 * r["pos_err_m"][ok]),
        ori_err_deg_median=med(np.rad2deg(r["ori_err_rad"][ok])),
        pos_err_mm_max=float(np.max(1000 * r["pos_err_m"][ok])) if ok.any() else None,
        ori_err_deg_max=float(np.rad2deg(np.max(r["ori_err_rad"][ok]))) if ok.any() else None,
        summary={k: float(np.mean(v)) for k, v in r.items() if k not in HARNESS_ARRAYS},
        failures=failures,
        **({"events": event_metrics(budget, r)} if r["event_at"].shape[-1] else {}),
        **({"rest": rest_metrics(ok, r, sigma)} if "rest_drift" in r else {}),
    )


def rest_metrics(ok: np.ndarray, r: dict, sigma: float) -> dict:
    """How the successful trials' poses held through the rest: still within σ, and their drift (DQdist,
    mm, degrees) from the pose at success to the pose after the rest."""
    pos, ori = errors(r["rest_pose"][ok], r["final_pose"][ok])
    drift = r["rest_drift"][ok]
    stat = lambda x, f: float(f(x)) if x.size else None
    held = ok & (r["rest_dist"] < sigma)
    return dict(
        seconds=REST_S,
        success_rate_held=float(held.mean()),
        held_of_reached=float(held.sum() / ok.sum()) if ok.any() else None,
        drift_median=stat(drift, np.median), drift_max=stat(drift, np.max),
        drift_mm_median=stat(1000 * pos, np.median), drift_mm_max=stat(1000 * pos, np.max),
        drift_deg_median=stat(np.rad2deg(ori), np.median), drift_deg_max=stat(np.rad2deg(ori), np.max),
    )


def event_metrics(budget: int, r: dict) -> dict:
    """How trials fared after their last event: among those that had not reached their target before
    it (a trial that holds at primitive s never runs the change at s), the fraction that reached it
    within the budget, the primitives from the change to success, the exploration it cost."""
    last = np.max(r["event_at"], axis=-1)
    before = r["reached"] & (r["done_step"] <= last)
    changed = ~before
    ok = r["reached"] & (r["done_step"] <= budget) & changed
    since = r["done_step"][ok] - last[ok]
    return dict(
        trials_changed=int(changed.sum()),
        reached_before_change=int(before.sum()),
        success_rate_after_change=float(ok.sum() / changed.sum()) if changed.any() else None,
        steps_from_change_median=float(np.median(since)) if since.size else None,
        steps_from_change_p90=float(np.percentile(since, 90)) if since.size else None,
        explored_after_change_mean=float(np.mean(r["explored_after"][changed])) if changed.any() else None,
    )
