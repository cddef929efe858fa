"""kmfdq: kinematic-model-free pose control with dual quaternions, in JAX and MJX.

``kmfdq.run(config)`` runs a study (see :mod:`kmfdq.studies.study`); ``kmfdq.dq`` and ``kmfdq.quat`` are
the jittable DQ ops. Submodules load on first use, so ``import kmfdq`` starts no JAX backend and
``kmfdq._runtime.xla_flags`` can still set XLA's flags before it starts; ``import kmfdq`` sets the CPU
code-generation flag (``host_devices.cpu_codegen``), which takes effect if JAX's backend has not
started yet: import kmfdq before running JAX code.
"""

from __future__ import annotations

import importlib

from kmfdq._runtime import xla_flags as _host_devices

_host_devices.cpu_codegen()

__all__ = ["dq", "quat", "run", "compare", "adaptation", "Result"]
__version__ = "0.1.0"

_FROM_STUDY = ("run", "compare", "adaptation", "Result")


def __getattr__(name: str):
    if name in _FROM_STUDY:
        return getattr(importlib.import_module("kmfdq.studies.study"), name)
    if name in ("dq", "quat"):
        return importlib.import_module(f"kmfdq.algebra.{name}")
    raise AttributeError(f"module 'kmfdq' has no attribute {name!r}")
