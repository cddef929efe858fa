"""The errors a user's input raises: a bad config, config file or run directory, a study too large for the machine.

Each is a ``UsageError``, which the CLIs report as one line naming the problem, with exit status 2
(``kmfdq.cli.common``); library callers catch the specific type.
"""

from __future__ import annotations

import math


class UsageError(Exception):
    """Bad input from the user (a config, a file, a path), not a bug: the message says what and where."""


class ConfigError(UsageError, ValueError):
    """A config value is unknown, mistyped or impossible, or the config file cannot be read; the message names the key
    or file."""


class RunDirError(UsageError, OSError):
    """A run directory cannot be used: it exists and is not empty, it is a file, or it cannot be written."""


class ResourceError(UsageError, MemoryError):
    """A study needs more of the machine than there is (its memory): the message says what it would need and what
    there is."""


def finite(x) -> bool:
    """x is a finite int or float (not a bool): what a numeric config value must be."""
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def check(cond: bool, key: str, expected: str) -> None:
    """Raise ``ConfigError("key: expected ...")`` unless ``cond``."""
    if not cond:
        raise ConfigError(f"{key}: expected {expected}")


class Notice(UserWarning):
    """Something the library changed in what the user gave it and says so in one line (a warning the
    command line prints as ``kmfdq: warning: ...``), e.g. a model file's servos replaced by torque motors."""
