"""The one error a config raises, shared by the config sections of every module."""

from __future__ import annotations

import math


class ConfigError(ValueError):
    """A config value is unknown, mistyped or impossible; the message names the key."""


def finite(x) -> bool:
    """x is a finite int or float (not a bool): what a numeric config value must be."""
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def check(cond: bool, key: str, expected: str) -> None:
    """Raise ``ConfigError("key: expected ...")`` unless ``cond``."""
    if not cond:
        raise ConfigError(f"{key}: expected {expected}")
