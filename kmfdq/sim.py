"""MuJoCo and MJX, imported once, without MJX's console noise.

``mujoco.mjx`` prints "Failed to import warp" and "Failed to import mujoco_warp" at import on every
machine without NVIDIA Warp (every CPU host). Warp is an optional GPU backend we do not use, so those
two lines are dropped; anything else printed during the import is passed through. Import ``mjx``
from here, never from ``mujoco`` directly.
"""

from __future__ import annotations

import contextlib
import io
import sys

import mujoco

__all__ = ["mujoco", "mjx"]

_NOISE = ("Failed to import warp:", "Failed to import mujoco_warp:")

_printed = io.StringIO()
with contextlib.redirect_stdout(_printed):
    from mujoco import mjx
for _line in _printed.getvalue().splitlines(keepends=True):
    if not _line.startswith(_NOISE):
        sys.stdout.write(_line)
del _printed
