"""Controllers by name: the values of the controller contract that a study can run.

``build(name, cfg)`` makes the named controller from a study config and caches it on the config
sections it depends on, so studies that differ in other settings (trial count, seed, budget)
share one controller value and hence one compiled program. ``model_based`` is the one controller
that knows the arm: it gets the *nominal* arm of the config, never a trial's actual one.
"""

from __future__ import annotations

import functools

from kmfdq.broyden import broyden
from kmfdq.config import CONTROLLERS, BaselinesConfig, ControllerConfig, Primitive
from kmfdq.controller import Controller, kmf_linear, kmfdq
from kmfdq.robot import Arm


def build(name: str, cfg) -> Controller:
    """The controller ``name`` (one of ``config.CONTROLLERS``) with the settings of a study config."""
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; expected one of {list(CONTROLLERS)}")
    return _build(name, cfg.controller, cfg.baselines, cfg.arm, cfg.primitive)


@functools.lru_cache(maxsize=32)
def _build(name: str, ctrl: ControllerConfig, baselines: BaselinesConfig, arm: Arm, prim: Primitive) -> Controller:
    # A model-free controller is told the joint count and the torque limits (what the motors accept), no more.
    n, tau = arm.n, arm.torque_limit
    if name == "kmfdq":
        return kmfdq(ctrl, n, tau)
    if name == "kmf_linear":
        return kmf_linear(ctrl, n, tau)
    if name == "broyden":
        return broyden(ctrl, baselines.broyden, n, tau)
    if name == "model_based":
        from kmfdq.model_based import model_based  # the simulator, only when the model-based one is asked for

        return model_based(ctrl, baselines.model_based, arm, prim)
    raise AssertionError(name)  # config.CONTROLLERS lists a name this module does not build
