"""One trial of a gravity study, primitive by primitive: the learned hold against MuJoCo's gravity torque.

    python scripts/hold_trace.py --config configs/gravity_ur5e.yaml --primitives 80 --trial 0

A diagnostic for the holding scheme (docs/gravity.md): it runs the study's first ``--trials`` trials
with chunks of one primitive and prints, for trial ``--trial``, each primitive's kind (a look: zero
wave; an exploratory or a control move), the distance to the target before it, the controller's hold
after it minus the torque that holds the arm still where it then is (MuJoCo's inverse dynamics: an
oracle the controller never sees) and the joints' travel. ``arm.gravity`` and ``controller.holding: learned``
are set for it; ``--set KEY=VALUE`` changes any other setting.
"""

from __future__ import annotations

import argparse

import numpy as np

from kmfdq.cli import common as cli


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="configs/gravity.yaml", help="YAML study config")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="set a dotted config key")
    ap.add_argument("--trials", type=int, default=4, help="trials stepped together (default 4)")
    ap.add_argument("--trial", type=int, default=0, help="the trial printed (default 0)")
    ap.add_argument("--primitives", type=int, default=60, help="primitives to step (default 60)")
    args = ap.parse_args(argv)
    if not 0 <= args.trial < args.trials:
        ap.error(f"--trial must lie in [0, {args.trials})")
    import jax.numpy as jnp
    import mujoco

    from kmfdq.sim import mjx_arm
    from kmfdq._runtime import compile_cache
    from kmfdq import config
    from kmfdq.studies import grids
    from kmfdq.controllers import registry
    from kmfdq.harness import rollout, sweep, trials

    sets = ["arm.gravity=true", "controller.holding=learned", f"trials.n={args.trials}", "run.chunk=1",
            f"run.lanes={args.trials}"] + args.set
    overrides, axes = grids.parse_sets(sets)
    if axes:
        ap.error("--set takes one value per key here")
    cfg = config.from_dict(config.SweepConfig, grids.with_overrides(config.read(args.config), overrides))
    compile_cache.enable()
    ro = sweep.programs(cfg, registry.get("kmfdq").build(cfg))
    d = trials.sample(cfg, jnp.arange(args.trials))
    setup = rollout.setup_of(d, cfg.trials.budget, cfg.task.sigma,
                             rollout.Physics.of(cfg.arm, cfg.primitive, args.trials))
    targets = ro.fk(setup, d.q_target)
    carry = ro.start(setup, d.q_start, d.key)
    model = mujoco.MjModel.from_xml_string(mjx_arm.mjcf(cfg.arm))
    data = mujoco.MjData(model)

    i = args.trial
    np.set_printoptions(precision=2, suppress=True, linewidth=160)
    for t in range(args.primitives):
        q = np.asarray(carry.data.qpos)[i]  # read before the step donates the carry
        carry, trace, _ = ro.run_chunk(setup, targets, carry)
        tau = np.asarray(trace.tau)[0, i]
        after = np.asarray(carry.data.qpos)[i]
        error = np.asarray(carry.cstate.holding.hold)[i] - mjx_arm.gravity_torque(model, data, after)
        kind = "look" if not tau.any() else "explore" if bool(np.asarray(carry.cstate.exploring)[i]) else "control"
        print(f"{t:4d} {kind:8s} dist {float(np.asarray(trace.dist)[0, i]):.3f}  hold − gravity {error}  "
              f"travel {after - q}")


if __name__ == "__main__":
    cli.run(main)
