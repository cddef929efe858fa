"""Controllers by name: the values of the controller contract that a study can run.

``build(name, cfg)`` makes the named controller from a study config, with its settings as constants;
``family(name, cfg)`` makes it as a :class:`~kmfdq.controllers.kmf_dq.Family` of its numeric settings
(``config.TRACED``), which the harness passes as traced per-trial values. Both are cached on the
config sections they depend on (the family on those sections less the traced settings), so studies
that differ in other settings share one value and hence one compiled program. ``model_based`` is the one controller
that knows the arm: it gets the *nominal* arm of the config, never a trial's actual one.
"""

from __future__ import annotations

import dataclasses
import functools

from kmfdq.controllers.broyden import broyden
from kmfdq import config
from kmfdq.config import CONTROLLERS, BaselinesConfig, ControllerConfig, Primitive
from kmfdq.controllers.kmf_dq import Controller, Family, kmf_linear, kmfdq
from kmfdq.sim.arm import Arm


def build(name: str, cfg) -> Controller:
    """The controller ``name`` (one of ``config.CONTROLLERS``) with the settings of a study config."""
    _known(name)
    return _build(name, cfg.controller, cfg.baselines, cfg.arm, cfg.primitive)


def family(name: str, cfg) -> Family:
    """The controller ``name`` as a function of the traced settings (``config.TRACED``) of its sections;
    ``knobs(family, cfg)`` are their values in ``cfg``."""
    _known(name)
    key = config.program_key(cfg, name)
    return _family(name, key.controller, key.baselines, key.arm, key.primitive)


def knobs(fam: Family, cfg) -> dict:
    """{dotted key: value in ``cfg``} of the family's traced settings."""
    return {k: config.get(cfg, k) for k in fam.knobs}


def _known(name: str) -> None:
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; expected one of {list(CONTROLLERS)}")


@functools.lru_cache(maxsize=32)
def _family(name: str, ctrl: ControllerConfig, baselines: BaselinesConfig, arm: Arm, prim: Primitive) -> Family:
    names = tuple(k for k in config.TRACED if k.split(".")[0] in ("controller", "baselines"))

    def make(values: dict) -> Controller:
        sections = config.replace(_Sections(ctrl, baselines), values)
        return _make(name, sections.controller, sections.baselines, arm, prim)

    ident = repr((name, ctrl, baselines, arm, prim))  # what the built programs depend on, as constants
    return Family(make, names, ident)


@dataclasses.dataclass(frozen=True)
class _Sections:
    """The config sections a controller reads, for ``config.replace`` by dotted key."""

    controller: ControllerConfig
    baselines: BaselinesConfig


@functools.lru_cache(maxsize=32)
def _build(name: str, ctrl: ControllerConfig, baselines: BaselinesConfig, arm: Arm, prim: Primitive) -> Controller:
    return _make(name, ctrl, baselines, arm, prim)


def _make(name: str, ctrl: ControllerConfig, baselines: BaselinesConfig, arm: Arm, prim: Primitive) -> Controller:
    # A model-free controller is told the joint count and the torque limits (what the motors accept), no more.
    n, tau = arm.n, arm.torque_limit
    if name == "kmfdq":
        return kmfdq(ctrl, n, tau)
    if name == "kmf_linear":
        return kmf_linear(ctrl, n, tau)
    if name == "broyden":
        return broyden(ctrl, baselines.broyden, n, tau)
    if name == "model_based":
        from kmfdq.controllers.model_based import model_based  # the simulator, only when the model-based one is asked for

        return model_based(ctrl, baselines.model_based, arm, prim)
    raise AssertionError(name)  # config.CONTROLLERS lists a name this module does not build
