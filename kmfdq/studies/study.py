"""The Python entry point: config → study → metrics, arrays, and (optionally) a run directory.

    import kmfdq
    result = kmfdq.run("configs/robustness.yaml", out="runs/robustness")
    result.metrics["success_rate"], result.arrays["done_step"]

``run`` takes a config (a path, a dict or a :class:`~kmfdq.config.SweepConfig`) and a controller
(a name of ``config.CONTROLLERS``, any :class:`~kmfdq.controllers.kmf_dq.Controller`, or None for
KMF-DQ). ``compare`` runs several controllers on identical trials; ``adaptation`` does so in each
of several scenarios (events, a noisy camera); ``grid`` runs a grid's cells. The CLIs in
``experiments/`` are thin wrappers over these functions.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import signal
import threading
from pathlib import Path
from typing import Any

from kmfdq.harness import checkpoint, processes, results, sweep
from kmfdq import config
from kmfdq.output import provenance, report, rundir
from kmfdq.studies import grids as grid_  # (study.grid is the function)
from kmfdq.config import AdaptationConfig, CompareConfig, SweepConfig
from kmfdq.controllers.kmf_dq import Controller
from kmfdq.errors import check


@dataclasses.dataclass(frozen=True)
class Result:
    """One study's outcome: ``metrics`` (the metrics.json dict), ``arrays`` (the arrays.npz contents)."""

    config: SweepConfig
    metrics: dict
    arrays: dict
    path: Path | None = None  # the run directory, when one was written


def load(cfg_or_path: Any, cls: type = SweepConfig):
    """A validated config from a path, a plain dict, or a config object (returned as it is)."""
    if isinstance(cfg_or_path, cls):
        return cfg_or_path
    if isinstance(cfg_or_path, dict):
        return config.from_dict(cls, cfg_or_path)
    if isinstance(cfg_or_path, (str, Path)):
        return config.load(cfg_or_path, cls)
    raise TypeError(f"expected a config path, dict or {cls.__name__}, got {type(cfg_or_path).__name__}")


def run(cfg_or_path: Any, controller: str | Controller | None = None, out: str | Path | None = None,
        progress: bool = True, overwrite: bool = False, resume: bool = False) -> Result | dict[str, Result]:
    """Runs one study; writes a run directory (config, metrics, arrays, success figure) when ``out`` is given.

    A config with a ``grid:`` section runs as :func:`grid` and returns its cells' results by cell id.

    The config is validated and the run directory claimed before any JAX work, so a bad config or an
    existing run directory (without ``overwrite``) stops at once. With ``out``, the state between
    chunks is checkpointed there every ``run.checkpoint_s`` seconds and on SIGINT (which then raises
    :class:`~kmfdq.harness.sweep.Interrupted`); ``resume=True`` continues a run directory's checkpoint and
    ends with the arrays an uninterrupted run would have. The checkpoint is removed once the run is complete.

    Under ``jax.distributed`` (:mod:`kmfdq.harness.processes`) every process runs its own block of the trials on
    its own devices. Process 0 gathers the arrays, writes the run directory and returns the whole
    study; another process returns its own block's arrays with empty metrics. Several processes do
    not checkpoint.
    """
    if isinstance(cfg_or_path, (dict, str, Path)):
        cfg_or_path = _mapping(cfg_or_path)  # a file is read once
        if grid_.is_grid(cfg_or_path):
            if resume:
                raise config.ConfigError(grid_.NO_RESUME)
            return grid(cfg_or_path, None, controller, out, progress, overwrite)
    cfg = load(cfg_or_path)
    procs, me = processes.count(), processes.index()
    if procs > 1:
        check(cfg.trials.n >= procs, "trials.n", f"at least one trial per process ({procs} processes)")
        check(not resume, "--resume", "one process (a study on several processes does not checkpoint)")
    writes = out is not None and me == 0
    path = rundir.claim(out, "robustness", overwrite, resume) if writes else None
    if controller is None or isinstance(controller, str):
        name = ctrl = controller or "kmfdq"  # by name: its numeric settings traced (registry.family)
    else:
        name, ctrl = "custom", controller
    saver = None
    if path is not None and procs == 1:
        saver = sweep.Saver(path / checkpoint.NAME, checkpoint.meta(cfg, name, sweep.device_count()),
                            cfg.run.checkpoint_s, resume)
    age = provenance.process_age_s()
    first, size = processes.block(cfg.trials.n, procs, me)
    mine = dataclasses.replace(cfg, trials=dataclasses.replace(cfg.trials, n=size))
    with provenance.timing() as timed, _stop_on_sigint(saver):
        local = sweep.run(mine, progress=report.Progress() if progress else None, controller=ctrl, saver=saver,
                          first=first)
        arrays = processes.gather(local)
    if arrays is None:  # process 0 has the study; this one's block went there
        return Result(cfg, {}, local, None)
    extra = {"resumed_at_primitive": saver.resumed["meta"]["t"]} if resume else {}
    result = _finish(cfg, name, arrays, timed, age, path, procs, extra)
    if path is not None:
        (path / checkpoint.NAME).unlink(missing_ok=True)
    return result


def _finish(cfg: SweepConfig, name: str, arrays: dict, timed: dict, age, path: Path | None, procs: int = 1,
            extra: dict | None = None) -> Result:
    """A study's metrics (with provenance) from its arrays, and its run directory when ``path`` is given."""
    m = {"controller": name, **results.metrics(cfg.trials.budget, arrays, cfg.controller.sigma),
         "wall_s": timed["wall_s"], "devices": sweep.device_count() * procs, "processes": procs,
         "provenance": provenance.collect(rundir.config_yaml(cfg), timed, age)}
    m["provenance"].update(extra or {})
    if path is not None:
        from kmfdq.output import plots  # matplotlib only when figures are written

        plots.success_curve(cfg, arrays, path / "success.png")
        rundir.save(path, cfg, m, arrays)
    return Result(cfg, m, arrays, path)


@contextlib.contextmanager
def _stop_on_sigint(saver):
    """While a checkpointed study runs, the first Ctrl-C asks it to checkpoint and stop at the next chunk; a second one stops at once."""
    if saver is None or threading.current_thread() is not threading.main_thread():
        yield
        return

    def ask(signum, frame):
        saver.stop = True
        signal.signal(signal.SIGINT, previous)
        print("\ninterrupted: checkpointing at the end of this chunk (Ctrl-C again to stop at once)", flush=True)

    previous = signal.signal(signal.SIGINT, ask)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def grid(cfg_or_path: Any, sets: list[str] | None = None, controller: str | Controller | None = None,
         out: str | Path | None = None, progress: bool = True, overwrite: bool = False) -> dict[str, Result]:
    """Runs every cell of a grid config (``kmfdq.studies.grids``: a ``grid:`` section and/or ``--set`` axes).

    Every cell's config is validated before any work. Cells that differ only in traced settings
    (``config.TRACED``), trials or seed share one compiled program and run as one rollout, their trials
    side by side in the same lane batches (``sweep.run_cells``); each cell's trials are those it runs
    alone (up to float32 round-off from the lane positions they get). A cell's ``provenance.time`` is
    its rollout's, and ``provenance.rollout`` lists the cells that shared it. With ``out``:
    ``out/cells/<cell id>/`` run directories, ``grid.json`` (cell id → settings and metrics),
    ``grid.md`` (a table) and ``grid.png``.
    """
    data = _mapping(cfg_or_path)
    cells = grid_.cells(data, sets)
    path = rundir.create(out, "grid", overwrite) if out is not None else None
    name = controller if isinstance(controller, str) else "kmfdq" if controller is None else "custom"
    groups: dict = {}
    for cell in cells:
        groups.setdefault(config.program_key(cell.config, name), []).append(cell)
    runs, rows = {}, {}
    for g, group in enumerate(groups.values()):
        ids = [c.id for c in group]
        if progress:
            print(f"rollout {g + 1}/{len(groups)}: {len(ids)} cell(s), {', '.join(ids)}", flush=True)
        age = provenance.process_age_s()
        with provenance.timing() as timed:
            arrays = sweep.run_cells([c.config for c in group], controller, report.Progress() if progress else None)
        for cell, a in zip(group, arrays):
            where = None if path is None else rundir.create(path / "cells" / cell.id, "robustness")
            runs[cell.id] = _finish(cell.config, name, a, timed, age, where, extra={"rollout": ids})
    for cell in cells:  # in the grid's order
        rows[cell.id] = {"settings": cell.settings, "metrics": runs[cell.id].metrics}
    if path is not None:
        from kmfdq.output import plots

        plots.grid_figure(rows, path / "grid.png")
        rundir.write_atomic(path / "grid.md", report.grid_table(rows) + "\n")
        rundir.write_atomic(path / "grid.json", json.dumps(rows, indent=2) + "\n")  # last: the grid is complete
    return runs


def _mapping(cfg_or_path: Any) -> dict:
    """A config path or mapping as a plain mapping (for grids, whose cells are built from it)."""
    if isinstance(cfg_or_path, dict):
        return cfg_or_path
    return config.read(cfg_or_path)


def compare(cfg_or_path: Any, out: str | Path | None = None, progress: bool = True,
            overwrite: bool = False) -> dict[str, Result]:
    """Runs each controller of a :class:`~kmfdq.config.CompareConfig` on the same trials.

    Same seed, so the same starts, targets, arms and controller keys for every controller. With
    ``out``: ``out/<controller>/`` run directories, ``compare.json`` (controller → metrics),
    ``compare.md`` (a table) and ``compare.png`` (fraction reached vs primitives spent).
    """
    cfg = load(cfg_or_path, CompareConfig)
    path = rundir.create(out, "compare", overwrite) if out is not None else None
    study = cfg.study()
    runs = {}
    for name in cfg.controllers:
        if progress:
            print(f"{name}:", flush=True)
        runs[name] = run(study, name, None if path is None else path / name, progress)
    if path is not None:
        from kmfdq.output import plots

        metrics = {k: r.metrics for k, r in runs.items()}
        plots.compare_curves(study.trials.budget, {k: r.arrays for k, r in runs.items()}, path / "compare.png")
        rundir.write_atomic(path / "config.yaml", rundir.config_yaml(cfg))
        rundir.write_atomic(path / "compare.md", report.compare_table(metrics) + "\n")
        rundir.write_atomic(path / "compare.json", json.dumps(metrics, indent=2) + "\n")  # last: the comparison is complete
    return runs


def adaptation(cfg_or_path: Any, out: str | Path | None = None, progress: bool = True,
               overwrite: bool = False) -> dict[str, dict[str, Result]]:
    """Runs every controller of an :class:`~kmfdq.config.AdaptationConfig` in every scenario, on identical trials.

    With ``out``: ``out/<scenario>/<controller>/`` run directories, ``adaptation.json`` (scenario →
    controller → metrics), ``adaptation.md`` (a table) and ``adaptation.png`` (distance to target vs
    primitive per scenario, median and quartiles per controller, the change marked).
    """
    cfg = load(cfg_or_path, AdaptationConfig)
    path = rundir.create(out, "adaptation", overwrite) if out is not None else None
    runs: dict[str, dict[str, Result]] = {}
    for sc in cfg.scenarios:
        study_cfg = cfg.study(sc)
        runs[sc.name] = {}
        for name in cfg.controllers:
            if progress:
                print(f"{sc.name} / {name}:", flush=True)
            runs[sc.name][name] = run(study_cfg, name, None if path is None else path / sc.name / name, progress)
    if path is not None:
        from kmfdq.output import plots

        metrics = {s: {c: r.metrics for c, r in rs.items()} for s, rs in runs.items()}
        plots.adaptation_curves(cfg, {s: {c: r.arrays for c, r in rs.items()} for s, rs in runs.items()},
                                path / "adaptation.png")
        rundir.write_atomic(path / "config.yaml", rundir.config_yaml(cfg))
        rundir.write_atomic(path / "adaptation.md", report.adaptation_table(metrics) + "\n")
        rundir.write_atomic(path / "adaptation.json", json.dumps(metrics, indent=2) + "\n")  # last: complete
    return runs
