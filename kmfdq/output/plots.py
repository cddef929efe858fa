"""Figures: the sweep's success curve, a grid's settings, and the polygon experiment's Figs. 3–6."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from kmfdq.algebra import dq  # noqa: E402


def _save(fig, path: Path) -> None:
    # constrained layout does tight_layout's job in about half its time (docs/performance.md): a grid
    # draws one figure per cell
    fig.set_layout_engine("constrained")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _reached_by(r: dict, key: str = "done_step") -> tuple[np.ndarray, np.ndarray]:
    """(primitives 0…horizon, fraction of trials that reached their target within each)."""
    x = np.arange(r["dist_trace"].shape[1] + 1)
    done_at = np.where(r["reached"], r[key], np.iinfo(np.int32).max)
    return x, (done_at[None, :] <= x[:, None]).mean(axis=1)


def success_curve(cfg, r: dict, path: Path) -> None:
    """Fraction of trials done vs. primitives spent, with the final position/orientation errors."""
    n, budget = r["reached"].size, cfg.trials.budget
    fig, ax = plt.subplots(1, 3, figsize=(14, 4))
    ax[0].step(*_reached_by(r), where="post", label="all primitives")
    ax[0].step(*_reached_by(r, "done_control_step"), where="post", label="control steps only")
    ax[0].axvline(budget, color="k", ls=":", lw=1, label=f"budget {budget}")
    ax[0].set(xlabel="primitives spent", ylabel="fraction of trials at target", ylim=(0, 1.02),
              title=f"{n} trials")
    ax[0].legend(loc="lower right")
    ok = r["reached"]
    ax[1].hist(1000 * r["pos_err_m"][ok], bins=20)
    ax[1].set(xlabel="final position error (mm)", ylabel="trials", title="successes")
    ax[2].hist(np.rad2deg(r["ori_err_rad"][ok]), bins=20)
    ax[2].set(xlabel="final orientation error (deg)", title="successes")
    _save(fig, path)


def compare_curves(budget: int, runs: dict[str, dict], path: Path) -> None:
    """Fraction of trials reached vs. primitives spent (exploration included), one curve per controller."""
    fig, ax = plt.subplots(figsize=(7, 4))
    for name, r in runs.items():
        ax.step(*_reached_by(r), where="post", label=name)
    ax.axvline(budget, color="k", ls=":", lw=1, label=f"budget {budget}")
    n = next(iter(runs.values()))["reached"].size
    ax.set(xlabel="primitives spent", ylabel="fraction of trials at target", ylim=(0, 1.02),
           title=f"{n} identical trials per controller")
    ax.legend(loc="lower right")
    _save(fig, path)


def adaptation_curves(cfg, runs: dict[str, dict[str, dict]], path: Path) -> None:
    """Per scenario: the true distance to target before each primitive, median and quartiles over
    trials per controller, with the scenario's events marked (a band where ``at`` is drawn)."""
    names = list(runs)
    cols = min(3, len(names))
    rows = -(-len(names) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 3.8 * rows), squeeze=False)
    scenarios = {sc.name: sc for sc in cfg.scenarios}
    for ax, name in zip(axes.flat, names):
        for ctrl, r in runs[name].items():
            d = r["dist_trace"]
            x = np.arange(d.shape[1])
            q1, med, q3 = np.percentile(d, [25, 50, 75], axis=0)
            line, = ax.semilogy(x, med, label=ctrl)
            ax.fill_between(x, q1, q3, color=line.get_color(), alpha=0.15, lw=0)
        for e in scenarios[name].events:
            lo, hi = e.at_range
            if lo == hi:
                ax.axvline(lo, color="k", ls="--", lw=1)
            else:
                ax.axvspan(lo, hi, color="k", alpha=0.1)
        ax.axhline(cfg.task.sigma, color="k", ls=":", lw=1)
        ax.set(title=name, xlabel="primitive", ylabel="DQdist to target (true pose)")
        ax.legend(loc="upper right", fontsize=8)
    for ax in list(axes.flat)[len(names):]:
        ax.set_visible(False)
    _save(fig, path)


def grid_figure(rows: dict[str, dict], path: Path) -> None:
    """Success rate and median primitives against each swept setting (one column per setting; cells
    that share a value of it are drawn side by side)."""
    keys = list(next(iter(rows.values()))["settings"])
    fig, ax = plt.subplots(2, len(keys), figsize=(4.5 * len(keys), 6), squeeze=False)
    for j, key in enumerate(keys):
        values = []
        for row in rows.values():
            v = row["settings"][key]
            values.append(v if isinstance(v, (int, float)) and not isinstance(v, bool) else str(v))
        numeric = all(isinstance(v, (int, float)) for v in values)
        x = values if numeric else [sorted(set(values), key=str).index(v) for v in values]
        m = [row["metrics"] for row in rows.values()]
        ax[0, j].plot(x, [100 * r["success_rate"] for r in m], "o")
        ax[1, j].plot(x, [r["steps_median"] if r["steps_median"] is not None else np.nan for r in m], "o")
        ax[0, j].set(ylabel="success %", title=key)
        ax[1, j].set(xlabel=key, ylabel="primitives, median")
        if not numeric:
            for a in ax[:, j]:
                a.set_xticks(range(len(set(values))), sorted(set(values), key=str))
    _save(fig, path)


def _position(pose) -> np.ndarray:
    return np.asarray(dq.translation(np.asarray(pose)))


def polygon_figures(r: dict, out: Path) -> None:
    """Figs. 3–6: trajectory with orthogonal views, primitives and joints for target 1, distances."""
    segs = r["segments"]
    path = np.concatenate([_position(r["start_pose"])[None]] + [_position(s["pose"]) for s in segs])
    targets = np.stack([_position(s["target"]) for s in segs])

    fig = plt.figure(figsize=(14, 4))  # Fig. 3
    ax = fig.add_subplot(1, 4, 1, projection="3d")
    ax.plot(*path.T, color="goldenrod", lw=1.5)
    ax.scatter(*targets.T, color="crimson", s=30)
    ax.set(xlabel="x (m)", ylabel="y (m)", zlabel="z (m)", title="end-effector trajectory")
    for j, (a, b, name) in enumerate([(0, 1, "top (x-y)"), (0, 2, "front (x-z)"), (1, 2, "side (y-z)")]):
        ax2 = fig.add_subplot(1, 4, j + 2)
        ax2.plot(path[:, a], path[:, b], color="goldenrod", lw=1.5)
        ax2.scatter(targets[:, a], targets[:, b], color="crimson", s=20, zorder=3)
        for i, t in enumerate(targets):
            ax2.annotate(str(i + 1), t[[a, b]], textcoords="offset points", xytext=(4, 4))
        ax2.set(xlabel="xyz"[a] + " (m)", ylabel="xyz"[b] + " (m)", title=name, aspect="equal")
    _save(fig, out / "fig3_trajectory.png")

    s = segs[0]
    fig, ax = plt.subplots(figsize=(7, 3.5))  # Fig. 4
    for j in range(s["tau"].shape[1]):
        ax.step(np.arange(len(s["tau"])), s["tau"][:, j], where="post", label=f"joint {j + 1}")
    ax.set(xlabel="step", ylabel="primitive magnitude τ_p (N·m)", title="primitives sent, target 1")
    ax.legend()
    _save(fig, out / "fig4_primitives.png")

    fig, ax = plt.subplots(figsize=(7, 3.5))  # Fig. 5
    q = np.concatenate([r["q_start"][None], s["qpos"]])
    for j in range(q.shape[1]):
        ax.plot(np.rad2deg(q[:, j]), label=f"joint {j + 1}")
    ax.set(xlabel="step", ylabel="joint position (deg)", title="joint positions, target 1 (simulator only)")
    ax.legend()
    _save(fig, out / "fig5_joints.png")

    fig, ax = plt.subplots(figsize=(7, 3.5))  # Fig. 6
    for i, s in enumerate(segs):
        ax.plot(s["dist"], label=f"target {i + 1}")
    ax.set(xlabel="step", ylabel="DQdist to target", title="pose distance (eq. 10)")
    ax.legend()
    _save(fig, out / "fig6_distance.png")


def sensitivity(results: dict, path: Path) -> None:
    """Bars of the median |∂DQdist/∂ln p| per arm parameter and joint (``kmfdq.diff.sensitivity``), one panel
    per arm, one colour per controller: ``results`` is {arm: {controller: sensitivity's dict}}."""
    arms = list(results)
    fig, axes = plt.subplots(1, len(arms), figsize=(6.5 * len(arms), 4), squeeze=False)
    for ax, arm in zip(axes[0], arms):
        per = results[arm]
        names = list(per)
        first = per[names[0]]
        labels = [(k, j) for k in first if k != "final" for j in range(len(first[k]["median_abs"]))]
        x = np.arange(len(labels))
        width = 0.8 / len(names)
        for i, name in enumerate(names):
            vals = [per[name][k]["median_abs"][j] / 100 for k, j in labels]  # per 1 % of the parameter
            ax.bar(x + (i - (len(names) - 1) / 2) * width, vals, width, label=name)
        short = {"arm.link_scale": "length", "arm.link_masses": "mass", "arm.damping": "damping",
                 "primitive.brake_damping": "brake"}
        ax.set_xticks(x, [f"{short.get(k, k)} {j + 1}" if len(first[k]["median_abs"]) > 1 else short.get(k, k)
                          for k, j in labels], rotation=60, ha="right")
        ax.set_yscale("log")
        ax.set(ylabel="median |Δ DQdist| per 1 % of the parameter", title=arm)
        ax.legend()
    _save(fig, path)
