"""One study: config → trials → metrics, arrays, and (optionally) a run directory.

    import kmfdq
    result = kmfdq.run("configs/robustness.yaml", out="runs/robustness")
    result.metrics["success_rate"], result.arrays["done_step"]

``run`` takes a config (a path, a dict or a :class:`~kmfdq.config.SweepConfig`) and a controller (a
registered name, a :class:`~kmfdq.controllers.registry.Registered` entry, any
:class:`~kmfdq.controllers.contract.Controller`, or None for KMF-DQ), resolved here once
(``registry.resolve``) and passed down as that object.
"""

from __future__ import annotations

import contextlib
import dataclasses
import signal
import threading
from pathlib import Path
from typing import Any

from kmfdq import config
from kmfdq._runtime import xla_flags
from kmfdq.config import SweepConfig
from kmfdq.controllers import registry
from kmfdq.controllers.contract import Controller
from kmfdq.controllers.registry import Registered
from kmfdq.errors import ConfigError, check
from kmfdq.harness import checkpoint, processes, results, sweep
from kmfdq.output import provenance, report, rundir


@dataclasses.dataclass(frozen=True)
class Result:
    """One study's outcome: ``metrics`` (the metrics.json dict), ``arrays`` (the arrays.npz contents)."""

    config: SweepConfig
    metrics: dict
    arrays: dict
    path: Path | None = None  # the run directory, when one was written


def load(cfg_or_path: Any, cls: type = SweepConfig):
    """A validated config from a path, a plain dict, or a config object (returned as it is)."""
    return config.coerce(cfg_or_path, cls)


def run(cfg_or_path: Any, controller: str | Registered | Controller | None = None, out: str | Path | None = None,
        progress: bool = True, overwrite: bool = False, resume: bool = False) -> Result | dict[str, Result]:
    """Runs one study; writes a run directory (config, metrics, arrays, success figure) when ``out`` is given.

    A config with a ``grid:`` section runs as :func:`grid` and returns its cells' results by cell id.

    The config is validated, its memory estimated (``sweep.check_memory``) and the run directory claimed
    before any heavy work, so a bad config, a study larger than the memory available or an existing run
    directory (without ``overwrite``) stops at once. With ``out``, the state between
    chunks is checkpointed there every ``run.checkpoint_s`` seconds and on SIGINT (which then raises
    :class:`~kmfdq.harness.sweep.Interrupted`); ``resume=True`` continues a run directory's checkpoint and
    ends with the arrays an uninterrupted run would have. The checkpoint is removed once the run is complete.

    Under ``jax.distributed`` (:mod:`kmfdq.harness.processes`) every process runs its own block of the trials on
    its own devices. Process 0 gathers the arrays, writes the run directory and returns the whole
    study; another process returns its own block's arrays with empty metrics. Several processes do
    not checkpoint.
    """
    xla_flags.apply_if_unstarted()
    if isinstance(cfg_or_path, (dict, str, Path)):
        cfg_or_path = _mapping(cfg_or_path)  # a file is read once
        if isinstance(cfg_or_path, dict) and "grid" in cfg_or_path:
            from kmfdq.studies import grids

            if resume:
                raise ConfigError(grids.NO_RESUME)
            return grids.grid(cfg_or_path, None, controller, out, progress, overwrite)
    cfg = load(cfg_or_path)
    ctrl = registry.resolve(controller)
    name = label(ctrl)
    procs, me = processes.count(), processes.index()
    if procs > 1:
        check(cfg.trials.n >= procs, "trials.n", f"at least one trial per process ({procs} processes)")
        check(not resume, "--resume", "one process (a study on several processes does not checkpoint)")
    first, size = processes.block(cfg.trials.n, procs, me)
    mine = dataclasses.replace(cfg, trials=dataclasses.replace(cfg.trials, n=size))
    sweep.check_memory([mine], ctrl)  # before the run directory: a study too large leaves nothing behind
    writes = out is not None and me == 0
    path = rundir.claim(out, "robustness", overwrite, resume) if writes else None
    saver = None
    if path is not None and procs == 1:
        saver = sweep.Saver(path / checkpoint.NAME, checkpoint.meta(cfg, name, sweep.device_count()),
                            cfg.run.checkpoint_s, resume)
    age = provenance.process_age_s()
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


def label(controller: Registered | Controller) -> str:
    """The name a study's metrics give its controller: the registered name, or ``custom``."""
    return controller.name if isinstance(controller, Registered) else "custom"


def _finish(cfg: SweepConfig, name: str, arrays: dict, timed: dict, age, path: Path | None, procs: int = 1,
            extra: dict | None = None) -> Result:
    """A study's metrics (with provenance) from its arrays, and its run directory when ``path`` is given."""
    m = {"controller": name, **results.metrics(cfg.trials.budget, arrays, cfg.task.sigma),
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
    """While a checkpointed study runs, the first Ctrl-C asks it to checkpoint and stop at the next chunk; a second one
    stops at once."""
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


def _mapping(cfg_or_path: Any) -> dict:
    """A config path or mapping as a plain mapping (for grids, whose cells are built from it)."""
    if isinstance(cfg_or_path, dict):
        return cfg_or_path
    return config.read(cfg_or_path)


