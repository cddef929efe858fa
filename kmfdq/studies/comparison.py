"""Several controllers on identical trials (``compare``), and in each of several scenarios of kinematic
changes or camera noise (``adaptation``): each study a :func:`kmfdq.studies.study.run`.

With ``resume=True`` an interrupted comparison or adaptation study continues in its output directory: a
study whose run directory is complete is read back, the one that was cut off resumes from its checkpoint
and the missing ones run, so that a kill costs at most the chunks since the last checkpoint.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from kmfdq._runtime import xla_flags
from kmfdq.config import AdaptationConfig, CompareConfig, SweepConfig
from kmfdq.errors import RunDirError
from kmfdq.harness import checkpoint, sweep
from kmfdq.output import report, rundir
from kmfdq.studies.study import Result, load, run


def compare(cfg_or_path: Any, out: str | Path | None = None, progress: bool = True,
            overwrite: bool = False, resume: bool = False) -> dict[str, Result]:
    """Runs each controller of a :class:`~kmfdq.config.CompareConfig` on the same trials.

    Same seed, so the same starts, targets, arms and controller keys for every controller. With
    ``out``: ``out/<controller>/`` run directories, ``compare.json`` (controller → metrics),
    ``compare.md`` (a table) and ``compare.png`` (fraction reached vs primitives spent). ``resume``
    continues an unfinished ``out`` made by the same config (module docstring).
    """
    xla_flags.apply_if_unstarted()
    cfg = load(cfg_or_path, CompareConfig)
    study = cfg.study()
    for name in cfg.controllers:  # before the output directory: a study too large leaves nothing behind
        sweep.check_memory([study], name)
    path = _claim(cfg, out, "compare", overwrite, resume)
    runs = {}
    for name in cfg.controllers:
        runs[name] = _study(study, name, None if path is None else path / name, progress, resume, name)
    if path is not None:
        from kmfdq.output import plots

        metrics = {k: r.metrics for k, r in runs.items()}
        plots.compare_curves(study.trials.budget, {k: r.arrays for k, r in runs.items()}, path / "compare.png")
        rundir.write_atomic(path / "compare.md", report.compare_table(metrics) + "\n")
        rundir.write_atomic(path / "compare.json",
                            json.dumps(metrics, indent=2) + "\n")  # last: the comparison is complete
    return runs


def adaptation(cfg_or_path: Any, out: str | Path | None = None, progress: bool = True,
               overwrite: bool = False, resume: bool = False) -> dict[str, dict[str, Result]]:
    """Runs every controller of an :class:`~kmfdq.config.AdaptationConfig` in every scenario, on identical trials.

    With ``out``: ``out/<scenario>/<controller>/`` run directories, ``adaptation.json`` (scenario →
    controller → metrics), ``adaptation.md`` (a table) and ``adaptation.png`` (distance to target vs
    primitive per scenario, median and quartiles per controller, the change marked). ``resume``
    continues an unfinished ``out`` made by the same config (module docstring).
    """
    xla_flags.apply_if_unstarted()
    cfg = load(cfg_or_path, AdaptationConfig)
    for sc in cfg.scenarios:  # before the output directory: a study too large leaves nothing behind
        for name in cfg.controllers:
            sweep.check_memory([cfg.study(sc)], name)
    path = _claim(cfg, out, "adaptation", overwrite, resume)
    runs: dict[str, dict[str, Result]] = {}
    for sc in cfg.scenarios:
        study_cfg = cfg.study(sc)
        runs[sc.name] = {}
        for name in cfg.controllers:
            sub = None if path is None else path / sc.name / name
            runs[sc.name][name] = _study(study_cfg, name, sub, progress, resume, f"{sc.name} / {name}")
    if path is not None:
        from kmfdq.output import plots

        metrics = {s: {c: r.metrics for c, r in rs.items()} for s, rs in runs.items()}
        plots.adaptation_curves(cfg, {s: {c: r.arrays for c, r in rs.items()} for s, rs in runs.items()},
                                path / "adaptation.png")
        rundir.write_atomic(path / "adaptation.md", report.adaptation_table(metrics) + "\n")
        rundir.write_atomic(path / "adaptation.json", json.dumps(metrics, indent=2) + "\n")  # last: complete
    return runs


def _claim(cfg: CompareConfig, out: str | Path | None, kind: str, overwrite: bool, resume: bool) -> Path | None:
    """The output directory, with the config stored first: a resume is checked against it before any study."""
    if out is None:
        if resume:
            raise RunDirError("--resume needs the output directory to resume (--out)")
        return None
    path = rundir.claim_group(out, kind, f"{kind}.json", overwrite, resume)
    stored = path / "config.yaml"
    if resume and stored.is_file():
        checkpoint.check_same_config(rundir.read_config(stored), cfg, str(stored))
    else:
        rundir.write_atomic(stored, rundir.config_yaml(cfg))
    return path


def _study(cfg: SweepConfig, name: str, sub: Path | None, progress: bool, resume: bool, label: str) -> Result:
    """One controller's study in ``sub``: run, or with ``resume`` read back (complete), resumed (a checkpoint) or
    run afresh (missing, or cut off before its first checkpoint)."""
    if not resume or sub is None:
        if progress:
            print(f"{label}:", flush=True)
        return run(cfg, name, sub, progress)
    if (sub / "metrics.json").is_file():
        stored, metrics, arrays = rundir.read(sub)
        checkpoint.check_same_config(stored, cfg, str(sub / "config.yaml"))
        if metrics.get("controller") != name:
            raise RunDirError(f"run directory {sub}: holds controller {metrics.get('controller')!r}, not {name!r}")
        if progress:
            print(f"{label}: complete, read from {sub}", flush=True)
        return Result(cfg, metrics, arrays, sub)
    if (sub / checkpoint.NAME).is_file():
        if progress:
            print(f"{label}: resuming {sub}", flush=True)
        return run(cfg, name, sub, progress, resume=True)
    if progress:
        print(f"{label}:", flush=True)
    return run(cfg, name, sub, progress, overwrite=True)  # nothing there to keep: no metrics, no checkpoint
