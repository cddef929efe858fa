"""Parameter grids: a study config with a ``grid:`` section (or ``--set key=v1,v2``) as a list of cells.

    grid:
      mode: product            # product (default): every combination; zip: the i-th value of each axis
      max_cells: 100           # more cells than this stop with the count
      axes:
        controller.step_cap: [0.05, 0.1]
        controller.k: [3, 4, 6]

Each axis is a dotted key of the study config and a non-empty list of values. Every cell's config is
built and validated before any work, so an unknown key, an empty list, a value of the wrong type or
a ``zip`` of lists of different lengths stops at once with a ConfigError naming it. Each cell is an
ordinary study (its own run directory under ``cells/``); cells that differ only in traced settings
(``config.TRACED``) run together as one rollout of one compiled program (:func:`grid`).
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
import json
import re
from pathlib import Path
from typing import Any

from kmfdq._runtime import xla_flags
from kmfdq.config import SweepConfig, loader
from kmfdq.config.loader import renamed
from kmfdq.config.keys import ProgramKey
from kmfdq.config.overrides import check_key, parse_sets, set_in, with_overrides
from kmfdq.controllers import registry
from kmfdq.controllers.contract import Controller
from kmfdq.controllers.registry import Registered
from kmfdq.errors import ConfigError, check
from kmfdq.harness import sweep
from kmfdq.output import provenance, report, rundir
from kmfdq.studies.study import Result, _finish, _mapping, label

__all__ = ["Cell", "is_grid", "cells", "grid"]

MODES = ("product", "zip")
NO_RESUME = "grid: --resume continues one study, not a grid (resume a cell's run directory)"
GRID_KEYS = ("mode", "max_cells", "axes")
"""The keys of a config's ``grid:`` section."""


@dataclasses.dataclass(frozen=True)
class Cell:
    """One cell: its id (a folder name), the swept settings (dotted key → value) and its validated config."""

    id: str
    settings: dict
    config: SweepConfig


def is_grid(data: dict) -> bool:
    """Whether a config mapping has a ``grid:`` section."""
    return isinstance(data, dict) and "grid" in data


def _label(key: str, value) -> str:
    text = ",".join(map(str, value)) if isinstance(value, (list, tuple)) else str(value)
    text = re.sub(r"[^A-Za-z0-9.,+-]+", "_", text)
    return f"{key.split('.')[-1]}={text}"


def cells(data: dict, sets: list[str] | None = None) -> list[Cell]:
    """The cells of a config mapping with a ``grid:`` section and/or ``--set`` axes, each config validated."""
    check(isinstance(data, dict), "config", "a mapping at the top level")
    spec = data.get("grid") or {}
    check(isinstance(spec, dict), "grid", "a mapping {mode, max_cells, axes}")
    unknown = set(spec) - set(GRID_KEYS)
    check(not unknown, f"grid.{sorted(unknown)[0] if unknown else ''}", f"one of {sorted(GRID_KEYS)}")
    mode = spec.get("mode", "product")
    check(mode in MODES, "grid.mode", f"one of {list(MODES)}, got {mode!r}")
    max_cells = spec.get("max_cells", 100)
    check(isinstance(max_cells, int) and not isinstance(max_cells, bool) and max_cells >= 1, "grid.max_cells",
          "a cell count ≥ 1")
    axes = spec.get("axes", {})
    check(isinstance(axes, dict), "grid.axes", "a mapping of dotted keys to lists of values")
    overrides, set_axes = parse_sets(sets or [])
    axes = {**{renamed(k): v for k, v in axes.items()}, **set_axes}
    data = with_overrides({k: v for k, v in data.items() if k != "grid"}, overrides)  # a copy
    check(bool(axes), "grid.axes", "at least one swept setting")
    for key, values in axes.items():
        check_key(key)
        check(isinstance(values, list) and len(values) > 0, f"grid.axes.{key}", "a non-empty list of values")
    keys = list(axes)
    if mode == "zip":
        lengths = {k: len(v) for k, v in axes.items()}
        check(len(set(lengths.values())) == 1, "grid.axes", f"lists of one length for mode zip, got {lengths}")
        combos = list(zip(*axes.values()))
    else:
        combos = list(itertools.product(*axes.values()))
    if len(combos) > max_cells:
        raise ConfigError(f"grid: {len(combos)} cells exceed grid.max_cells ({max_cells}); "
                          f"set grid.max_cells: {len(combos)} to run them")
    out = []
    for i, combo in enumerate(combos):
        settings = dict(zip(keys, combo))
        cell_data = copy.deepcopy(data)
        for key, value in settings.items():
            set_in(cell_data, key, value)
        cid = f"{i:03d}-" + "-".join(_label(k, v) for k, v in settings.items())
        try:
            cfg = loader.from_dict(SweepConfig, cell_data)
        except ConfigError as e:
            raise ConfigError(f"grid cell {cid}: {e}") from None
        out.append(Cell(cid, settings, cfg))
    return out


def grid(cfg_or_path: Any, sets: list[str] | None = None, controller: str | Registered | Controller | None = None,
         out: str | Path | None = None, progress: bool = True, overwrite: bool = False) -> dict[str, Result]:
    """Runs every cell of a grid config (a ``grid:`` section and/or ``--set`` axes).

    Every cell's config is validated before any work. Cells that differ only in traced settings
    (``config.TRACED``), trials or seed share one compiled program and run as one rollout, their trials
    side by side in the same lane batches (``sweep.run_cells``); each cell's trials are those it runs
    alone (up to float32 round-off from the lane positions they get). A cell's ``provenance.time`` is
    its rollout's, and ``provenance.rollout`` lists the cells that shared it. With ``out``:
    ``out/cells/<cell id>/`` run directories, ``grid.json`` (cell id → settings and metrics),
    ``grid.md`` (a table) and ``grid.png``.
    """
    xla_flags.apply_if_unstarted()
    data = _mapping(cfg_or_path)
    all_cells = cells(data, sets)
    ctrl = registry.resolve(controller)
    name = label(ctrl)
    groups: dict = {}
    for cell in all_cells:
        groups.setdefault(ProgramKey.of(cell.config, ctrl), []).append(cell)
    for group in groups.values():  # a group's cells run side by side; checked before the output directory
        sweep.check_memory([c.config for c in group], ctrl)
    path = rundir.create(out, "grid", overwrite) if out is not None else None
    runs, rows = {}, {}
    for g, group in enumerate(groups.values()):
        ids = [c.id for c in group]
        if progress:
            print(f"rollout {g + 1}/{len(groups)}: {len(ids)} cell(s), {', '.join(ids)}", flush=True)
        age = provenance.process_age_s()
        with provenance.timing() as timed:
            arrays = sweep.run_cells([c.config for c in group], ctrl, report.Progress() if progress else None)
        for cell, a in zip(group, arrays):
            where = None if path is None else rundir.create(path / "cells" / cell.id, "robustness")
            runs[cell.id] = _finish(cell.config, name, a, timed, age, where, extra={"rollout": ids})
    for cell in all_cells:  # in the grid's order
        rows[cell.id] = {"settings": cell.settings, "metrics": runs[cell.id].metrics}
    if path is not None:
        from kmfdq.output import plots  # matplotlib only when figures are written

        plots.grid_figure(rows, path / "grid.png")
        rundir.write_atomic(path / "grid.md", report.grid_table(rows) + "\n")
        rundir.write_atomic(path / "grid.json", json.dumps(rows, indent=2) + "\n")  # last: the grid is complete
    return runs
