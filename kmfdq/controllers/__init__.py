"""The controllers: the contract every controller fulfils (``contract``), the task's hold rule (``task``),
KMF-DQ and its ablation (``kmf_dq``), the Broyden and model-based baselines, and the registry.

``from kmfdq.controllers import Controller, Decision, register_controller`` loads only what it names:
the registry and the settings import no JAX.
"""

import importlib

__all__ = ["Controller", "Decision", "Family", "Actuation", "register_controller", "Settings"]

_WHERE = {"Controller": "contract", "Decision": "contract", "Family": "contract", "Actuation": "contract",
          "register_controller": "registry", "Settings": "registry"}


def __getattr__(name: str):
    if name in _WHERE:
        return getattr(importlib.import_module(f"kmfdq.controllers.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'kmfdq.controllers' has no attribute {name!r}")
