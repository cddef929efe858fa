"""kmfdq: kinematic-model-free pose control with dual quaternions, in JAX and MJX.

The public surface: ``kmfdq.run`` (one study; a config with a ``grid:`` section runs its cells),
``kmfdq.compare``, ``kmfdq.adaptation``, ``kmfdq.grid``, ``kmfdq.polygon``, :class:`Result`;
``kmfdq.register_controller`` (a controller of your own, selectable by name everywhere a name is taken);
the contract types ``Controller`` and ``Decision``; the jittable ops ``kmfdq.dq`` and ``kmfdq.quat``; and
``kmfdq.diff`` (a study as a differentiable function).
Submodules load on first use, so ``import kmfdq`` starts no JAX backend and sets no XLA flag: the
``kmfdq`` command and ``kmfdq.run`` set the CPU code-generation flag before JAX's backend starts
(``kmfdq._runtime.xla_flags``; opt out with ``KMFDQ_XLA_FLAGS=0`` or a flag of your own in XLA_FLAGS).
"""

from __future__ import annotations

import importlib

__all__ = ["run", "compare", "adaptation", "grid", "polygon", "Result", "register_controller", "controller_names",
           "Controller", "Decision", "dq", "quat", "diff"]
__version__ = "0.1.0"

_WHERE = {
    "run": "kmfdq.studies.study", "Result": "kmfdq.studies.study",
    "compare": "kmfdq.studies.comparison", "adaptation": "kmfdq.studies.comparison",
    "grid": "kmfdq.studies.grids", "polygon": "kmfdq.studies.polygon",
    "register_controller": "kmfdq.controllers.registry", "Controller": "kmfdq.controllers.contract",
    "Decision": "kmfdq.controllers.contract",
}


def controller_names() -> tuple[str, ...]:
    """The registered controllers' names (``kmfdq.register_controller`` adds to them)."""
    from kmfdq.controllers import registry

    return registry.names()


def __getattr__(name: str):
    if name in _WHERE:
        return getattr(importlib.import_module(_WHERE[name]), name if name != "polygon" else "study")
    if name in ("dq", "quat"):
        return importlib.import_module(f"kmfdq.algebra.{name}")
    if name == "diff":
        return importlib.import_module("kmfdq.diff")
    raise AttributeError(f"module 'kmfdq' has no attribute {name!r}")
