"""YAML → validated, frozen config objects (``kmfdq.config.schema``).

:func:`load` rejects unknown keys, wrong types and impossible values with a :class:`ConfigError` that
names the dotted key and what was expected, before any JAX work starts. A key that was renamed
(``schema.DEPRECATED``) is moved to its new place with a one-line warning.
"""

from __future__ import annotations

import dataclasses
import math
import re
import types
import typing
import warnings
from pathlib import Path
from typing import Any

import yaml

from kmfdq.config.schema import DEPRECATED, SweepConfig, _join
from kmfdq.errors import ConfigError, check as _check

__all__ = ["from_dict", "load", "coerce", "read", "parse", "to_dict", "migrate", "KeyRenamed"]


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader, with YAML 1.2's floats: ``1e-3`` is a number (YAML 1.1 wants ``1.0e-3`` and
    reads ``1e-3`` as a string, which a config's number check would then refuse)."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?(?:[eE][-+]?[0-9]+)?|\.[0-9_]+(?:[eE][-+]?[0-9]+)?"
               r"|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$"),
    list("-+0123456789."))


def parse(text) -> Any:
    """YAML text (or a stream) as data, with :class:`_Loader`'s floats."""
    return yaml.load(text, Loader=_Loader)


class KeyRenamed(FutureWarning):
    """A config key that was renamed (``schema.DEPRECATED``): it still works; the warning names its new key."""


def renamed(key: str) -> str:
    """The dotted key's current name (itself unless it is deprecated), with a warning when it is not."""
    new = DEPRECATED.get(key)
    if new is None:
        return key
    warnings.warn(f"{key} is deprecated: use {new}", KeyRenamed, stacklevel=3)
    return new


def migrate(data: Any) -> Any:
    """A config mapping with every deprecated key moved to its new place (a copy where anything moved);
    a key given under both names is a ConfigError."""
    if not isinstance(data, dict):
        return data
    moved = None
    for old, new in DEPRECATED.items():
        section, _, name = old.partition(".")
        sec = data.get(section)
        if isinstance(sec, dict) and name in sec:
            moved = moved or {k: (dict(v) if isinstance(v, dict) else v) for k, v in data.items()}
            value = moved[section].pop(name)
            renamed(old)
            nsec, _, nname = new.partition(".")
            target = moved.setdefault(nsec, {})
            _check(isinstance(target, dict) and nname not in target, new, f"one value (also given as {old})")
            target[nname] = value
    return data if moved is None else moved


def _convert(tp: Any, value: Any, key: str) -> Any:
    """``value`` checked against the annotation ``tp`` (recursively), or a ConfigError."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        _check(isinstance(value, dict), key, f"a mapping of {tp.__name__} fields")
        return _build(tp, value, key)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        if len(inner) > 1:  # a number or a list of numbers: the list branch for lists
            listy = [a for a in inner if typing.get_origin(a) is tuple]
            inner = listy if isinstance(value, (list, tuple)) and listy else [a for a in inner if a not in listy]
        return _convert(inner[0], value, key)
    if origin is tuple:
        (inner, _) = typing.get_args(tp)
        _check(isinstance(value, (list, tuple)), key, f"a list of {getattr(inner, '__name__', inner)}")
        return tuple(_convert(inner, v, f"{key}[{i}]") for i, v in enumerate(value))
    if tp is bool:
        _check(isinstance(value, bool), key, "true or false")
        return value
    if tp is int:
        _check(isinstance(value, int) and not isinstance(value, bool), key, "an integer")
        return value
    if tp is float:
        _check(isinstance(value, (int, float)) and not isinstance(value, bool), key, "a number")
        _check(math.isfinite(value), key, "a finite number")
        return float(value)
    if tp is str:
        _check(isinstance(value, str), key, "a string")
        return value
    raise TypeError(f"unsupported config annotation {tp!r} at {key}")


def _build(cls: type, data: dict, key: str) -> Any:
    hints = typing.get_type_hints(cls)
    fields = {f.name for f in dataclasses.fields(cls)}
    for name in data:
        if name not in fields:
            raise ConfigError(f"{_join(key, str(name))}: unknown key; expected one of {sorted(fields)}")
    kwargs = {name: _convert(hints[name], v, _join(key, name)) for name, v in data.items()}
    missing = [f.name for f in dataclasses.fields(cls)
               if f.name not in kwargs and f.default is dataclasses.MISSING
               and f.default_factory is dataclasses.MISSING]
    if missing:
        raise ConfigError(f"{_join(key, missing[0])}: missing; expected a value")
    try:
        return cls(**kwargs)
    except ConfigError as e:  # a section that validates itself names its keys relative to itself
        raise ConfigError(_join(key, str(e))) from None


def from_dict(cls: type, data: dict) -> Any:
    """A validated ``cls`` (SweepConfig or PolygonConfig) from plain data."""
    _check(isinstance(data, dict), "config", "a mapping at the top level")
    cfg = _build(cls, migrate(data), "")
    cfg.validate("")
    return cfg


def load(path: str | Path, cls: type = SweepConfig) -> Any:
    """Read and validate a YAML config file; a file that cannot be read or parsed is a ConfigError naming it."""
    return from_dict(cls, read(path))


def coerce(cfg_or_path: Any, cls: type = SweepConfig) -> Any:
    """A validated config from a path, a plain dict, or a config object of ``cls`` (returned as it is)."""
    if isinstance(cfg_or_path, cls):
        return cfg_or_path
    if isinstance(cfg_or_path, dict):
        return from_dict(cls, cfg_or_path)
    if isinstance(cfg_or_path, (str, Path)):
        return load(cfg_or_path, cls)
    raise TypeError(f"expected a config path, dict or {cls.__name__}, got {type(cfg_or_path).__name__}")


def read(path: str | Path) -> dict:
    """A YAML config file's mapping, not yet validated (a file that cannot be read or parsed: ConfigError)."""
    try:
        with open(path) as f:
            data = parse(f)
    except FileNotFoundError:
        raise ConfigError(f"config file {path}: no such file") from None
    except IsADirectoryError:
        raise ConfigError(f"config file {path}: is a directory, expected a YAML file") from None
    except OSError as e:
        raise ConfigError(f"config file {path}: cannot be read ({e.strerror or e})") from None
    except yaml.YAMLError as e:
        where = getattr(e, "problem_mark", None)
        at = f" at line {where.line + 1}, column {where.column + 1}" if where is not None else ""
        raise ConfigError(f"config file {path}: not valid YAML{at} ({getattr(e, 'problem', None) or e})") from None
    return {} if data is None else data


def to_dict(cfg: Any) -> dict:
    """Plain data (lists, not tuples) for writing the config back as YAML."""

    def plain(v: Any) -> Any:
        if dataclasses.is_dataclass(v):
            return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, tuple):
            return [plain(x) for x in v]
        return v

    return plain(cfg)
