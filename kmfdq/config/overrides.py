"""Dotted keys (``controller.k``) on config objects and mappings, and ``--set`` overrides.

``--set KEY=VALUE`` sets one setting, ``--set KEY=V1,V2,...`` makes an axis of a grid
(``kmfdq.studies.grids``); values are YAML, and ``KEY=null`` restores a setting's derived default.
"""

from __future__ import annotations

import copy
import dataclasses
import typing
from typing import Any

from kmfdq.config.loader import parse, renamed
from kmfdq.config.schema import SweepConfig
from kmfdq.errors import check

__all__ = ["get", "is_int", "replace", "parse_sets", "with_overrides", "check_key", "set_in"]


def get(cfg: Any, key: str) -> Any:
    """The value of a dotted key (``controller.sigma``) of a config object."""
    for name in key.split("."):
        cfg = getattr(cfg, name)
    return cfg


def is_int(key: str) -> bool:
    """Whether a dotted key of the study config holds an integer (``controller.confirm``)."""
    default = get(SweepConfig(), key)
    return isinstance(default, int) and not isinstance(default, bool)


def replace(cfg: Any, values: dict) -> Any:
    """A copy of a config object with each dotted key set; no validation (values may be traced arrays)."""
    for key, value in values.items():
        head, _, rest = key.partition(".")
        value = replace(getattr(cfg, head), {rest: value}) if rest else value
        cfg = dataclasses.replace(cfg, **{head: value})
    return cfg


def parse_sets(sets: list[str]) -> tuple[dict, dict]:
    """``--set key=v`` (an override) and ``--set key=v1,v2,...`` (an axis) → (overrides, axes); values are YAML."""
    overrides, axes = {}, {}
    for s in sets:
        key, eq, text = s.partition("=")
        check(bool(eq) and bool(key.strip()), f"--set {s}", "KEY=VALUE or KEY=V1,V2,...")
        values = [parse(v) for v in _split(text)]
        check(len(values) > 0, f"--set {key}", "at least one value (null: the derived default)")
        key = renamed(key.strip())
        (axes if len(values) > 1 else overrides)[key] = values if len(values) > 1 else values[0]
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
        check_key(key)
        set_in(data, key, value)
    return data


def check_key(key: str) -> None:
    """Raises unless the dotted key names a field of the study config."""
    cls: Any = SweepConfig
    parts = key.split(".")
    for i, name in enumerate(parts):
        fields = {f.name: f for f in dataclasses.fields(cls)} if dataclasses.is_dataclass(cls) else {}
        section = ".".join(parts[:i]) or "top level"
        check(name in fields, key, f"a setting of the config ({section} has {sorted(fields) or 'no sub-settings'})")
        hint = typing.get_type_hints(cls)[name]
        cls = next((a for a in typing.get_args(hint) if dataclasses.is_dataclass(a)), hint)


def set_in(data: dict, key: str, value) -> None:
    *path, last = key.split(".")
    for p in path:
        data = data.setdefault(p, {})
        check(isinstance(data, dict), key, "a section to set inside")
    data[last] = value
