"""The installed versions of kmfdq and the libraries its results depend on: part of a result's
provenance (``kmfdq.output.provenance``) and of what names a stored program (``kmfdq._runtime.stored``)."""

from __future__ import annotations

import importlib.metadata

PACKAGES = ("kmfdq", "jax", "jaxlib", "mujoco", "mujoco-mjx", "optax", "numpy")


def versions() -> dict[str, str | None]:
    """Installed versions of kmfdq and the libraries its results depend on (None: not installed)."""
    out = {}
    for name in PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out
