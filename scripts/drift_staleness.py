"""How fast the look phases' drift matrix goes stale as the arm moves (docs/gravity.md).

    python scripts/drift_staleness.py --config configs/gravity_ur5e.yaml --poses 12
    python scripts/drift_staleness.py --config configs/arms/panda.yaml --set primitive.brake_damping=500

A diagnostic in C MuJoCo, the poses read as the controller reads them (no compiled program, no
controller): at random joint angles of the config's arm, under gravity with the brake on, it measures
the drift matrix D as the learned scheme does (one look phase at the gravity torque, then one per joint
at +probe·limit, each creep in the scheme's coordinates) and asks what a look's correction
h ← h − D⁺·y does to a hold error when D was measured ``delta`` radians of joint travel away (a random
direction). It prints, over the poses, the spectral radius and the 2-norm of the error's one-step map
I − D(q)⁺·D(q + delta), in fractions of each joint's limit: below 1 a correction shrinks every error; the
norm is the most it can grow one. It also prints what of the gravity torque a look cannot see: the part
(I − D⁺·D)·G that a correction from a zero hold leaves, largest over the joints in fractions of their
limits. On an arm of more than six joints D has a null space (the arm's self-motion, which leaves the
end effector where it is), and a hold error in it is never corrected by the looks at one brake. There it
also prints the hold error that three of the scheme's corrections at one pose leave, starting from a
zero hold, with and without the look phase at the brake scaled per joint
(``kmf_dq.self_motion_brakes``).
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from kmfdq.cli import common as cli


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="configs/gravity_ur5e.yaml", help="YAML study config (its arm, brake, look)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="set a dotted config key")
    ap.add_argument("--poses", type=int, default=12, help="random joint angles tried (default 12)")
    ap.add_argument("--deltas", default="0,0.05,0.1,0.2", help="joint travel between measuring and using D (rad)")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    import mujoco

    from kmfdq.sim import mjx_arm
    from kmfdq import config
    from kmfdq.controllers import kmf_dq
    from kmfdq.algebra import dq, regression
    from kmfdq.studies import grids

    overrides, axes = grids.parse_sets(args.set)
    if axes:
        ap.error("--set takes one value per key here")
    cfg = config.from_dict(config.SweepConfig, grids.with_overrides(config.read(args.config), overrides))
    desc = dataclasses.replace(cfg.arm, gravity=True)
    m = mujoco.MjModel.from_xml_string(mjx_arm.mjcf(desc))
    d = mujoco.MjData(m)
    lim = m.actuator_ctrlrange[:, 1].copy()
    n = m.nu
    steps = max(1, round(cfg.primitive.look / m.opt.timestep))

    def creep(q, hold, brake=1.0):
        """The end effector's creep (6,) over one look phase, each joint's brake ``brake`` times the config's,
        in the coordinates the scheme corrects with: ``regression.tangent`` of eq. 9's displacement, as
        ``kmf_dq._watch`` computes it."""
        m.dof_damping[:] = cfg.primitive.brake_damping * np.asarray(brake)
        d.qpos[:], d.qvel[:] = q, 0
        mujoco.mj_forward(m, d)
        before = np.asarray(mjx_arm.observe(d))  # read now: d is stepped next
        d.ctrl[:] = np.clip(hold, -lim, lim)
        for _ in range(steps):
            mujoco.mj_step(m, d)
        mujoco.mj_forward(m, d)
        return np.asarray(regression.tangent(dq.rel(before, mjx_arm.observe(d))), np.float64)

    def drift(q, hold):
        """D (6, n) at q as the scheme measures it, by probes on ``hold``, and the creep at the hold (6,)."""
        base = creep(q, hold)
        p = cfg.controller.probe * lim
        return np.stack([(creep(q, hold + p[j] * np.eye(n)[j]) - base) / p[j] for j in range(n)], 1), base

    r = kmf_dq.self_motion_brakes(n)

    def corrected(q, g, scaled: bool, times: int = 3) -> float:
        """The hold error left by ``times`` of the scheme's corrections at q from a zero hold, largest over
        the joints in fractions of their limits; ``scaled``: with the look phase at the brakes r."""
        h = np.zeros(n)
        for _ in range(times):
            dm, y0 = drift(q, h)
            a, b = (np.vstack([dm, dm / r]), np.concatenate([y0, creep(q, h, r)])) if scaled else (dm, y0)
            h = h - np.linalg.lstsq(a, b, rcond=None)[0]
        return float(np.max(np.abs(h - g) / lim))

    rng = np.random.default_rng(args.seed)
    bounds = cfg.trials.bounds(cfg.arm)  # the poses the study's targets are drawn from
    lo, hi = np.radians(bounds["target_low_deg"]), np.radians(bounds["target_high_deg"])
    s = np.diag(lim)
    deltas = [float(x) for x in args.deltas.split(",")]
    rows = {dl: [] for dl in deltas}
    unseen, left = [], []
    for _ in range(args.poses):
        q = rng.uniform(lo, hi)
        u = rng.uniform(-1, 1, n)
        g = mjx_arm.gravity_torque(m, d, q)
        d0, _ = drift(q, g)
        unseen.append(np.max(np.abs((np.eye(n) - np.linalg.pinv(d0) @ d0) @ g) / lim))
        if r is not None:
            left.append((corrected(q, g, False), corrected(q, g, True)))
        for dl in deltas:
            d1 = drift(q + dl * u, mjx_arm.gravity_torque(m, d, q + dl * u))[0] if dl else d0
            e = np.linalg.inv(s) @ (np.eye(n) - np.linalg.pinv(d0) @ d1) @ s
            rows[dl].append((np.max(np.abs(np.linalg.eigvals(e))), np.linalg.norm(e, 2)))
    print(f"{desc.preset or 'arm'}: brake {cfg.primitive.brake_damping:g} N·m·s/rad, look phases of "
          f"{cfg.primitive.look:g} s, {args.poses} poses")
    print("joint travel (rad) | spectral radius median (max) | one-step gain median (max)")
    for dl, v in rows.items():
        v = np.asarray(v)
        print(f"{dl:18.2f} | {np.median(v[:, 0]):.2f} ({v[:, 0].max():.2f}) | "
              f"{np.median(v[:, 1]):.2f} ({v[:, 1].max():.2f})")
    print(f"gravity torque the looks cannot see, (I − D⁺D)·G over the limits: median {np.median(unseen):.2%} "
          f"(max {np.max(unseen):.2%})")
    if left:
        v = np.asarray(left)
        print(f"hold error after three corrections from zero at one pose, over the limits: one brake "
              f"{np.median(v[:, 0]):.2%} ({v[:, 0].max():.2%}), with the scaled brake {np.median(v[:, 1]):.2%} "
              f"({v[:, 1].max():.2%}), median (max)")


if __name__ == "__main__":
    cli.run(main)
