"""The ``kmfdq`` command (also ``python -m kmfdq``): a study, a comparison, an adaptation study or the
polygon experiment from a YAML config.

    kmfdq run configs/robustness.yaml --out runs/robustness
    kmfdq run configs/robustness.yaml --set controller.k=6 --controller broyden
    kmfdq run configs/robustness.yaml --set controller.step_cap=0.05,0.1,0.2     (a grid)
    kmfdq compare configs/compare.yaml --out runs/compare
    kmfdq adapt configs/adaptation.yaml --out runs/adaptation
    kmfdq polygon configs/polygon.yaml --out runs/polygon

A mistake in the input (a config value, a missing file, an ``--out`` that cannot be written) stops before
any work with one line naming it and exit status 2. The XLA CPU flags (``--host-devices N``, the
code-generation flag) are set here, before JAX starts (``kmfdq._runtime.xla_flags``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

from kmfdq.cli import common

PROG = "kmfdq"


def _study_args(p: argparse.ArgumentParser, kind: str, host_devices: bool = True, sets: bool = True) -> None:
    p.add_argument("config", nargs="?", help="the YAML config file")
    p.add_argument("--config", dest="config_opt", metavar="CONFIG", help=argparse.SUPPRESS)
    p.add_argument("--out", default=None, help=f"the {kind} (default: runs/<name>-<timestamp>); never replaced "
                                               "silently")
    p.add_argument("--overwrite", action="store_true", help=f"replace an existing {kind}")
    if sets:
        p.add_argument("--set", action="append", default=[], metavar="KEY=V[,V...]",
                       help="set a dotted config key (controller.k=6; KEY=null: its derived default); several "
                            "values make a grid axis (kmfdq run only)")
    if host_devices:
        p.add_argument("--host-devices", type=int, default=None, help=common.HOST_DEVICES_HELP)


def parser() -> argparse.ArgumentParser:
    """The ``kmfdq`` argument parser, with one subparser per subcommand."""
    from kmfdq.controllers import registry

    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0],
                                 epilog="'kmfdq COMMAND --help' says more about each command.")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND", required=True)
    run = sub.add_parser("run", help="one study (a config with a grid: section, or --set K=V1,V2: a grid)",
                         description="Runs one study of a config: trials in one batched rollout, metrics, arrays "
                                     "and a figure in a run directory. A grid: section or a --set with several "
                                     "values runs one study per cell.")
    _study_args(run, "run directory")
    run.add_argument("--resume", action="store_true", help="continue the checkpoint of an interrupted run in --out")
    run.add_argument("--controller", default=registry.DEFAULT, choices=registry.names(),
                     help=f"the controller (default {registry.DEFAULT})")
    run.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                     help="jax.distributed: process 0's address; with --num-processes and --process-id")
    run.add_argument("--num-processes", type=int, default=None, help="jax.distributed: processes in the group")
    run.add_argument("--process-id", type=int, default=None, help="jax.distributed: this process's index (0 writes)")
    for name, what in (("compare", "every listed controller on identical trials"),
                       ("adapt", "every controller in every scenario (kinematic changes, a noisy camera)")):
        p = sub.add_parser(name, help=what, description=f"Runs {what}: a run directory per study, a table, a "
                                                         "figure.")
        _study_args(p, "output directory")
        p.add_argument("--resume", action="store_true",
                       help="continue an interrupted run in --out: complete studies are read back, the one cut off "
                            "resumes from its checkpoint, the missing ones run")
    poly = sub.add_parser("polygon", help="the polygon experiment (Table 2, Figs. 3-6)",
                          description="Reaches the config's target poses in turn, the controller's memory kept.")
    _study_args(poly, "run directory", host_devices=False, sets=False)
    poly.add_argument("--controller", default=registry.DEFAULT, choices=registry.names(),
                      help=f"the controller (default {registry.DEFAULT})")
    return ap


def _config(ap: argparse.ArgumentParser, args) -> str:
    if args.config and args.config_opt:
        ap.error("give the config once (CONFIG or --config)")
    path = args.config or args.config_opt
    if not path:
        ap.error("a config file is required (e.g. configs/robustness.yaml)")
    return path


def _mapping(args):
    """(the config file's mapping, it with the ``--set`` overrides, the ``--set`` axes), each validated
    before any JAX work."""
    from kmfdq.config import overrides, read
    from kmfdq.errors import check

    raw = read(args.config)
    check(isinstance(raw, dict), "config", "a mapping at the top level")
    values, axes = overrides.parse_sets(args.set)
    return raw, overrides.with_overrides(raw, values), axes


def cmd_run(args) -> dict:
    from kmfdq._runtime import compile_cache
    from kmfdq.config import ConfigError, SweepConfig, from_dict
    from kmfdq.controllers import registry
    from kmfdq.errors import UsageError, check
    from kmfdq.harness import prefetch, processes
    from kmfdq.output import rundir

    group = (args.coordinator, args.num_processes, args.process_id)
    if any(v is not None for v in group) and None in group:
        raise UsageError("--coordinator, --num-processes and --process-id go together")
    raw, data, axes = _mapping(args)
    spec = registry.get(args.controller)
    if "grid" in data or axes:  # every cell validated before any JAX work (grids.grid)
        from kmfdq.studies import grids

        if args.resume:
            raise ConfigError(grids.NO_RESUME)
        check(args.coordinator is None, "--coordinator", "one study (a grid runs its cells in one process)")
        compile_cache.enable()
        out = Path(args.out or rundir.default("grid"))
        runs = grids.grid(raw, args.set, spec, out=out, overwrite=args.overwrite)
        print((out / "grid.md").read_text(), end="")
        print(f"{len(runs)} cells; output: {out}")
        return json.loads((out / "grid.json").read_text())
    cfg = from_dict(SweepConfig, data)
    if args.coordinator is not None:
        check(args.num_processes >= 1 and 0 <= args.process_id < args.num_processes, "--process-id",
              f"an index in [0, {args.num_processes}) of ≥ 1 processes")
        processes.initialize(args.coordinator, args.num_processes, args.process_id)
    compile_cache.enable()
    prefetch.start(cfg, spec)  # the compiled programs load while the simulator is imported
    from kmfdq.harness import sweep
    from kmfdq.output import report
    from kmfdq.studies import study

    out = args.out or rundir.default("robustness")
    try:
        r = study.run(cfg, spec, out=out, overwrite=args.overwrite, resume=args.resume)
    except sweep.Interrupted as e:
        sets = "".join(f" --set {s}" for s in args.set)
        print(f"stopped at primitive {e.t}; to continue: {PROG} run {args.config}{sets} "
              f"--controller {args.controller} --out {out} --resume", file=sys.stderr)
        raise SystemExit(130) from None
    if processes.index() != 0:
        print(f"process {processes.index()}: {len(r.arrays['reached'])} trials sent to process 0")
        return r.metrics
    print(report.table(r.metrics))
    print(f"wall time {r.metrics['wall_s']:.1f} s (compile included) on {r.metrics['devices']} device(s) "
          f"in {r.metrics['processes']} process(es); run directory: {r.path}")
    return r.metrics


def _comparison(args, kind: str) -> dict:
    from kmfdq._runtime import compile_cache
    from kmfdq.config import AdaptationConfig, CompareConfig, from_dict
    from kmfdq.errors import check
    from kmfdq.harness import sweep
    from kmfdq.output import report, rundir
    from kmfdq.studies import comparison

    _, data, axes = _mapping(args)
    check(not axes, "--set", f"one value per setting ({PROG} {args.command} runs no grid)")
    cls = CompareConfig if kind == "compare" else AdaptationConfig
    cfg = from_dict(cls, data)  # validated before any JAX work
    out = Path(args.out or rundir.default(kind))
    compile_cache.enable()
    t0 = time.perf_counter()
    run = comparison.compare if kind == "compare" else comparison.adaptation
    try:  # the output directory claimed before any work
        runs = run(cfg, out=out, overwrite=args.overwrite, resume=args.resume)
    except sweep.Interrupted as e:
        sets = "".join(f" --set {s}" for s in args.set)
        print(f"stopped at primitive {e.t} of {Path(e.path).parent}; to continue: {PROG} {args.command} "
              f"{args.config}{sets} --out {out} --resume", file=sys.stderr)
        raise SystemExit(130) from None
    if kind == "compare":
        metrics = {k: r.metrics for k, r in runs.items()}
        print(report.compare_table(metrics))
        count = f"{len(runs)} controllers"
    else:
        metrics = {s: {c: r.metrics for c, r in rs.items()} for s, rs in runs.items()}
        print(report.adaptation_table(metrics))
        count = f"{len(runs)} scenarios × {len(cfg.controllers)} controllers"
    print(f"wall time {time.perf_counter() - t0:.1f} s for {count} (compile included); output: {out}")
    return metrics


def cmd_polygon(args) -> dict:
    from kmfdq._runtime import compile_cache
    from kmfdq.output import rundir
    from kmfdq.studies import polygon

    compile_cache.enable()
    r = polygon.study(args.config, args.controller, out=args.out or rundir.default("polygon"),
                      overwrite=args.overwrite)
    m = r.metrics
    print(f"{'target':>6} {'reached':>7} {'steps':>5} {'control':>7} {'pos err mm':>10} {'ori err deg':>11}")
    for t in m["targets"]:
        print(f"{t['target']:>6} {str(t['reached']):>7} {t['steps']:>5} {t['control_steps']:>7} "
              f"{t['pos_err_mm']:>10.3f} {t['ori_err_deg']:>11.4f}")
    print(f"run directory: {r.path}")
    return m


COMMANDS = {"run": cmd_run, "compare": lambda a: _comparison(a, "compare"),
            "adapt": lambda a: _comparison(a, "adaptation"), "polygon": cmd_polygon}


def _one_line_warnings() -> None:
    """Renamed config keys and the library's notices (``kmfdq.errors.Notice``: a model file's servos
    replaced, its missing meshes left out) warn in one line, as the errors are reported."""
    from kmfdq.config.loader import KeyRenamed
    from kmfdq.errors import Notice

    previous = warnings.showwarning
    if getattr(previous, "one_line", False):
        return

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, (KeyRenamed, Notice)):
            print(f"{PROG}: warning: {message}", file=sys.stderr)
        else:
            previous(message, category, filename, lineno, file, line)

    show.one_line = True
    warnings.showwarning = show


def main(argv: list[str] | None = None) -> dict:
    """Runs the command line ``argv`` (default: the process's); returns what the command measured."""
    argv = sys.argv[1:] if argv is None else list(argv)
    from kmfdq._runtime import xla_flags

    xla_flags.apply(argv)  # before JAX starts: the device count and the code-generation flag
    _one_line_warnings()
    ap = parser()
    args = ap.parse_args(argv)
    args.config = _config(ap, args)
    return COMMANDS[args.command](args)


def entry() -> None:
    """The console script: :func:`main`, a user's mistake as one line and exit 2, a fast exit."""
    common.run(main, argv0=PROG)
