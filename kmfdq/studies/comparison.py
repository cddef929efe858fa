"""Several controllers on identical trials (``compare``), and in each of several scenarios of kinematic
changes or camera noise (``adaptation``): each study a :func:`kmfdq.studies.study.run`."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from kmfdq.config import AdaptationConfig, CompareConfig
from kmfdq.harness import sweep
from kmfdq.output import report, rundir
from kmfdq.studies.study import Result, load, run


def compare(cfg_or_path: Any, out: str | Path | None = None, progress: bool = True,
            overwrite: bool = False) -> dict[str, Result]:
    """Runs each controller of a :class:`~kmfdq.config.CompareConfig` on the same trials.

    Same seed, so the same starts, targets, arms and controller keys for every controller. With
    ``out``: ``out/<controller>/`` run directories, ``compare.json`` (controller → metrics),
    ``compare.md`` (a table) and ``compare.png`` (fraction reached vs primitives spent).
    """
    cfg = load(cfg_or_path, CompareConfig)
    study = cfg.study()
    for name in cfg.controllers:  # before the output directory: a study too large leaves nothing behind
        sweep.check_memory([study], name)
    path = rundir.create(out, "compare", overwrite) if out is not None else None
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
        rundir.write_atomic(path / "compare.json",
                            json.dumps(metrics, indent=2) + "\n")  # last: the comparison is complete
    return runs


def adaptation(cfg_or_path: Any, out: str | Path | None = None, progress: bool = True,
               overwrite: bool = False) -> dict[str, dict[str, Result]]:
    """Runs every controller of an :class:`~kmfdq.config.AdaptationConfig` in every scenario, on identical trials.

    With ``out``: ``out/<scenario>/<controller>/`` run directories, ``adaptation.json`` (scenario →
    controller → metrics), ``adaptation.md`` (a table) and ``adaptation.png`` (distance to target vs
    primitive per scenario, median and quartiles per controller, the change marked).
    """
    cfg = load(cfg_or_path, AdaptationConfig)
    for sc in cfg.scenarios:  # before the output directory: a study too large leaves nothing behind
        for name in cfg.controllers:
            sweep.check_memory([cfg.study(sc)], name)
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
