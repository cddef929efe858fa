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
(``config.TRACED``) run together as one rollout of one compiled program (``kmfdq.studies.study.grid``).
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
import re
import typing
from typing import Any

import yaml

from kmfdq import config
from kmfdq.config import SweepConfig
from kmfdq.errors import ConfigError, check

__all__ = ["Cell", "is_grid", "parse_sets", "with_overrides", "cells"]

MODES = ("product", "zip")
NO_RESUME = "grid: --resume continues one study, not a grid (resume a cell's run directory)"
_GRID_KEYS = {"mode", "max_cells", "axes"}


@dataclasses.dataclass(frozen=True)
class Cell:
    """One cell: its id (a folder name), the swept settings (dotted key → value) and its validated config."""

    id: str
    settings: dict
    config: SweepConfig


def is_grid(data: dict) -> bool:
    """Whether a config mapping has a ``grid:`` section."""
    return isinstance(data, dict) and "grid" in data


def parse_sets(sets: list[str]) -> tuple[dict, dict]:
    """``--set key=v`` (an override) and ``--set key=v1,v2,...`` (an axis) → (overrides, axes); values are YAML."""
    overrides, axes = {}, {}
    for s in sets:
        key, eq, text = s.partition("=")
        check(bool(eq) and bool(key.strip()), f"--set {s}", "KEY=VALUE or KEY=V1,V2,...")
        values = [yaml.safe_load(v) for v in _split(text)]
        check(len(values) > 0 and all(v is not None for v in values), f"--set {key}", "at least one value")
        (axes if len(values) > 1 else overrides)[key.strip()] = values if len(values) > 1 else values[0]
    return overrides, axes


def _split(text: str) -> list[str]:
    """Comma-separated values, commas inside [...] kept (``--set arm.tool=[0,0,0.1],[0,0,0.2]``)."""
    parts, depth, cur = [], 0, ""
    for ch in text:
        depth += (ch == "[") - (ch == "]")
        if ch == "," and depth == 0:
            parts.append(cur)
            cur = ""
        else:
            cur += ch
    return [p for p in parts + [cur] if p.strip()]


def with_overrides(data: dict, overrides: dict) -> dict:
    """A copy of the config mapping with each dotted key set (``--set key=value``)."""
    data = copy.deepcopy(data)
    for key, value in overrides.items():
        _check_key(key)
        _set(data, key, value)
    return data


def _check_key(key: str) -> None:
    """Raises unless the dotted key names a field of the study config."""
    cls: Any = SweepConfig
    parts = key.split(".")
    for i, name in enumerate(parts):
        fields = {f.name: f for f in dataclasses.fields(cls)} if dataclasses.is_dataclass(cls) else {}
        section = ".".join(parts[:i]) or "top level"
        check(name in fields, key, f"a setting of the config ({section} has {sorted(fields) or 'no sub-settings'})")
        hint = typing.get_type_hints(cls)[name]
        cls = next((a for a in typing.get_args(hint) if dataclasses.is_dataclass(a)), hint)


def _set(data: dict, key: str, value) -> None:
    *path, last = key.split(".")
    for p in path:
        data = data.setdefault(p, {})
        check(isinstance(data, dict), key, "a section to set inside")
    data[last] = value


def _label(key: str, value) -> str:
    text = ",".join(map(str, value)) if isinstance(value, (list, tuple)) else str(value)
    text = re.sub(r"[^A-Za-z0-9.,+-]+", "_", text)
    return f"{key.split('.')[-1]}={text}"


def cells(data: dict, sets: list[str] | None = None) -> list[Cell]:
    """The cells of a config mapping with a ``grid:`` section and/or ``--set`` axes, each config validated."""
    check(isinstance(data, dict), "config", "a mapping at the top level")
    spec = data.get("grid") or {}
    check(isinstance(spec, dict), "grid", "a mapping {mode, max_cells, axes}")
    unknown = set(spec) - _GRID_KEYS
    check(not unknown, f"grid.{sorted(unknown)[0] if unknown else ''}", f"one of {sorted(_GRID_KEYS)}")
    mode = spec.get("mode", "product")
    check(mode in MODES, "grid.mode", f"one of {list(MODES)}, got {mode!r}")
    max_cells = spec.get("max_cells", 100)
    check(isinstance(max_cells, int) and not isinstance(max_cells, bool) and max_cells >= 1, "grid.max_cells",
          "a cell count ≥ 1")
    axes = spec.get("axes", {})
    check(isinstance(axes, dict), "grid.axes", "a mapping of dotted keys to lists of values")
    overrides, set_axes = parse_sets(sets or [])
    axes = {**axes, **set_axes}
    data = with_overrides({k: v for k, v in data.items() if k != "grid"}, overrides)  # a copy
    check(bool(axes), "grid.axes", "at least one swept setting")
    for key, values in axes.items():
        _check_key(key)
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
            _set(cell_data, key, value)
        cid = f"{i:03d}-" + "-".join(_label(k, v) for k, v in settings.items())
        try:
            cfg = config.from_dict(SweepConfig, cell_data)
        except ConfigError as e:
            raise ConfigError(f"grid cell {cid}: {e}") from None
        out.append(Cell(cid, settings, cfg))
    return out
