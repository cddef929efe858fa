"""The one error a config raises, shared by the config sections of every module."""

from __future__ import annotations


class ConfigError(ValueError):
    """A config value is unknown, mistyped or impossible; the message names the key."""


def check(cond: bool, key: str, expected: str) -> None:
    """Raise ``ConfigError("key: expected ...")`` unless ``cond``."""
    if not cond:
        raise ConfigError(f"{key}: expected {expected}")
