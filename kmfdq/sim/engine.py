"""MuJoCo and MJX, imported once, without MJX's console noise and without its mesh libraries.

``mujoco.mjx`` prints "Failed to import warp" and "Failed to import mujoco_warp" at import on every
machine without NVIDIA Warp (every CPU host). Warp is an optional GPU backend we do not use, so those
two lines are dropped; anything else printed during the import is passed through.

MJX's mesh module also imports trimesh and ``scipy.spatial`` at import, for convex-mesh collisions
that none of our arms has; they took a third of the import. Here they are imported on first use
instead: while MJX imports, both are placeholders (the mesh module only names ``trimesh.Trimesh``
in a signature at import), and afterwards its two names point at lazily loaded modules, which load
the real libraries the first time a mesh is converted. Import ``mjx`` from here, never from
``mujoco`` directly.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import sys
import types

import mujoco

__all__ = ["mujoco", "mjx"]

_NOISE = ("Failed to import warp:", "Failed to import mujoco_warp:")
_DEFERRED = {"trimesh": "trimesh", "spatial": "scipy.spatial"}  # mjx._src.mesh's name → module


def _lazy(spec) -> types.ModuleType:
    """The module of ``spec`` (a ``find_spec`` result), imported on its first attribute access."""
    spec.loader = importlib.util.LazyLoader(spec.loader)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


@contextlib.contextmanager
def _deferred_mesh_imports():
    """While MJX imports, trimesh and ``scipy.spatial`` are placeholders; then lazy modules in its mesh module."""
    if "mujoco.mjx" in sys.modules or any(m in sys.modules for m in _DEFERRED.values()):
        yield  # already imported: MJX finds them as it always did
        return
    specs = {name: importlib.util.find_spec(module) for name, module in _DEFERRED.items()}
    if None in specs.values():
        yield  # not installed: MJX imports them as it always did (and fails as it did)
        return
    placeholders = {name: types.ModuleType(module) for name, module in _DEFERRED.items()}
    placeholders["trimesh"].Trimesh = type("Trimesh", (), {})  # named in a signature while mesh.py runs
    sys.modules.update({p.__name__: p for p in placeholders.values()})
    try:
        yield
    finally:
        for p in placeholders.values():
            if sys.modules.get(p.__name__) is p:
                del sys.modules[p.__name__]
    mesh = sys.modules.get("mujoco.mjx._src.mesh")
    if mesh is not None:
        for name, p in placeholders.items():
            if getattr(mesh, name, None) is p:
                setattr(mesh, name, _lazy(specs[name]))


_printed = io.StringIO()
with contextlib.redirect_stdout(_printed), _deferred_mesh_imports():
    from mujoco import mjx
for _line in _printed.getvalue().splitlines(keepends=True):
    if not _line.startswith(_NOISE):
        sys.stdout.write(_line)
del _printed
