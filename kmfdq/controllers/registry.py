"""Controllers by name: the one place a controller's name is resolved.

``register_controller(name, factory)`` makes a controller selectable by name everywhere a name is taken
(``kmfdq.run``, ``kmfdq.compare``, a config's ``controllers:`` list, ``kmfdq run --controller``); the
five built-in controllers are registered here the same way. An entry point resolves a name once
(:func:`resolve`) and passes the :class:`Registered` object down.

A factory takes :class:`Settings` (the task, the controller sections, the nominal arm and primitive)
and returns a :class:`~kmfdq.controllers.contract.Controller`. The harness calls it inside its compiled
programs with the traced settings (``kmfdq.settings.traced``) as per-trial arrays, so a factory must be
a pure function of its settings. A model-free controller is told the joint count and the torque limits
(what the motors accept), no more; ``knows_arm=True`` declares a model-based one, which is given the
*nominal* arm (never a trial's actual one) and whose programs take the arm's numbers as constants.

This module imports no JAX: the built-in controllers load when first built.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import TYPE_CHECKING, Any, Callable

from kmfdq.controllers.settings import BaselinesConfig, ControllerConfig, TaskConfig

if TYPE_CHECKING:  # (types only: the model-free controllers' modules import nothing of the simulation layer)
    from kmfdq.controllers.contract import Controller
    from kmfdq.sim.arm import Arm
    from kmfdq.sim.settings import Primitive

__all__ = ["Settings", "Registered", "register_controller", "get", "names", "resolve", "BUILTIN"]


@dataclasses.dataclass(frozen=True)
class Settings:
    """What a controller's factory is given: the study config's sections a controller may read."""

    task: TaskConfig
    controller: ControllerConfig
    baselines: BaselinesConfig
    arm: "Arm"  # the nominal arm: a model-free controller reads only ``n`` and ``torque_limit``
    primitive: "Primitive"

    @staticmethod
    def of(cfg: Any) -> "Settings":
        """The sections of a study config (any object with these attributes)."""
        return Settings(cfg.task, cfg.controller, cfg.baselines, cfg.arm, cfg.primitive)


@dataclasses.dataclass(frozen=True)
class Registered:
    """A registered controller: its name, its factory, whether it knows the arm, and whether it is one of
    kmfdq's own (whose code the stored programs' source hash covers, so its programs may be kept on disk;
    a user's factory is traced afresh in each process)."""

    name: str
    factory: Callable[[Settings], "Controller"] = dataclasses.field(repr=False)
    knows_arm: bool = False
    about: str = ""
    builtin: bool = False

    def build(self, cfg: Any) -> "Controller":
        """The controller with the settings of a study config (or of :class:`Settings`), as constants."""
        return _build(self, cfg if isinstance(cfg, Settings) else Settings.of(cfg))


_REGISTRY: dict[str, Registered] = {}


def register_controller(name: str, factory: Callable[[Settings], "Controller"], *, knows_arm: bool = False,
                        about: str = "", replace: bool = False) -> Registered:
    """Registers ``factory`` under ``name``; a name already taken is an error unless ``replace``."""
    return _register(Registered(name, factory, knows_arm, about), replace)


def _register(spec: Registered, replace: bool = False) -> Registered:
    if not isinstance(spec.name, str) or not spec.name.isidentifier():
        raise ValueError(f"a controller name is an identifier, got {spec.name!r}")
    if spec.name in _REGISTRY and not replace:
        raise ValueError(f"controller {spec.name!r} is registered already (replace=True to replace it)")
    _REGISTRY[spec.name] = spec
    return spec


def names() -> tuple[str, ...]:
    """The registered controllers' names, the built-in ones first."""
    return tuple(_REGISTRY)


def get(name: str) -> Registered:
    """The controller registered under ``name`` (ValueError naming the registered ones otherwise)."""
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown controller {name!r}; expected one of {list(_REGISTRY)}") from None


def resolve(controller: "str | Registered | Controller | None") -> "Registered | Controller":
    """What an entry point passes down: a name (None: ``kmfdq``) as its :class:`Registered` entry; a
    Registered entry or a Controller value as it is."""
    if controller is None:
        return get(DEFAULT)
    if isinstance(controller, str):
        return get(controller)
    return controller


@functools.lru_cache(maxsize=32)
def _build(spec: Registered, settings: Settings) -> "Controller":
    return spec.factory(settings)


def _kmfdq(s: Settings):
    from kmfdq.controllers.kmf_dq import kmfdq

    return kmfdq(s.controller, s.arm.n, s.arm.torque_limit, s.task)


def _kmf_linear(s: Settings):
    from kmfdq.controllers.kmf_dq import kmf_linear

    return kmf_linear(s.controller, s.arm.n, s.arm.torque_limit, s.task)


def _broyden(s: Settings):
    from kmfdq.controllers.broyden import broyden

    return broyden(s.controller, s.baselines.broyden, s.arm.n, s.arm.torque_limit, s.task)


def _model_based(s: Settings):
    from kmfdq.controllers.model_based import model_based  # the simulator, only when it is asked for

    return model_based(s.controller, s.baselines.model_based, s.arm, s.primitive, s.task)


def _calibrating(s: Settings):
    from kmfdq.controllers.calibrating import calibrating

    return calibrating(s.controller, s.baselines.model_based, s.baselines.calibrating, s.arm, s.primitive, s.task)


DEFAULT = "kmfdq"
"""The controller a study runs when none is named."""

_register(Registered("kmfdq", _kmfdq, about="KMF-DQ: k nearest displacements, DQLC/DQreg (the paper's method)",
                     builtin=True))
_register(Registered("broyden", _broyden, about="a global Jacobian from exploration, Broyden's secant updates",
                     builtin=True))
_register(Registered("kmf_linear", _kmf_linear, about="KMF-DQ with a least-squares local model (ablation)",
                     builtin=True))
_register(Registered("model_based", _model_based, knows_arm=True,
                     about="IK and inverse dynamics on the nominal arm (the declared exception)", builtin=True))
_register(Registered("calibrating", _calibrating, knows_arm=True,
                     about="model_based, its arm's link lengths refined online from the poses it sees",
                     builtin=True))

BUILTIN = names()
"""The built-in controllers' names (a comparison's default list)."""
