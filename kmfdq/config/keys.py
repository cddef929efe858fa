"""What names a study's compiled programs: :class:`ProgramKey`, the one key type for them.

The same frozen value is the in-process cache key of a study's programs (``harness.rollout.make_rollout``),
the key of their files on disk (``_runtime.stored``, through :meth:`ProgramKey.text`) and the key by
which a grid groups cells into one rollout. A new setting that shapes programs therefore only has to
be a field of the config: it reaches the key by itself, unless it is marked traced
(``kmfdq.settings.traced``), in which case the programs take it per trial and the key holds its default.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from kmfdq.config.overrides import get, replace
from kmfdq.config.schema import PHYSICS, TRACED, SweepConfig
from kmfdq.controllers.registry import Registered, Settings
from kmfdq.errors import ConfigError
from kmfdq.sim.arm import Arm
from kmfdq.sim.settings import Event, ObservationConfig, Primitive

__all__ = ["ProgramKey", "traced", "knobs"]


def traced(controller: "Registered | None") -> tuple[str, ...]:
    """The traced settings of a study of ``controller``: all of them (``schema.TRACED``), but the arm's and
    the brake's for a controller that knows the arm, whose programs are built on the nominal arm."""
    knows_arm = controller is not None and controller.knows_arm
    return tuple(k for k in TRACED if k not in PHYSICS) if knows_arm else TRACED


def knobs() -> tuple[str, ...]:
    """The traced settings a controller's factory reads (its sections' share of ``schema.TRACED``), in
    the order the programs receive them."""
    return tuple(k for k in TRACED if k.split(".")[0] in ("task", "controller", "baselines"))


@dataclasses.dataclass(frozen=True)
class ProgramKey:
    """Every setting a study's compiled programs depend on as constants.

    ``controller`` is the registered name ("" for a controller given as a value, whose programs are not
    stored); ``settings`` the sections its factory reads, traced ones at their defaults and the arm's
    traced numbers at its preset's (for a controller that does not know the arm); ``events`` with their
    primitives at 0 (each trial's are traced draws). Equal keys: one set of programs.
    """

    controller: str
    settings: Settings
    chunk: int
    lanes: int
    events: tuple[Event, ...] = ()
    observation: ObservationConfig = ObservationConfig()
    devices: int | None = None

    @staticmethod
    def of(cfg: SweepConfig, controller: "Registered | Any | None" = None, devices: int | None = None) -> "ProgramKey":
        """The key of a study of ``cfg`` with ``controller`` (a Registered entry; anything else: a
        controller given as a value, which knows nothing of the arm)."""
        spec = controller if isinstance(controller, Registered) else None
        keys = traced(spec)
        default = SweepConfig(arm=cfg.arm)
        reset = {k: get(default, k) for k in keys if not k.startswith("arm.")}
        arm_keys = [k for k in keys if k.startswith("arm.")]
        if arm_keys:
            try:  # the preset's (or model file's) own numbers; an arm of one's own (a DH table without a
                # preset) keeps its
                preset = Arm(preset=cfg.arm.preset, dh=cfg.arm.dh, convention=cfg.arm.convention,
                             model=cfg.arm.model, site=cfg.arm.site)
                reset.update({k: get(SweepConfig(arm=preset), k) for k in arm_keys})
            except ConfigError:
                pass
        c = replace(cfg, reset)
        return ProgramKey(spec.name if spec is not None else "", Settings.of(c), c.run.chunk, c.run.lanes,
                          tuple(dataclasses.replace(e, at=0) for e in c.events), c.observation, devices)

    @property
    def arm(self) -> Arm:
        return self.settings.arm

    @property
    def primitive(self) -> Primitive:
        return self.settings.primitive

    def text(self) -> str:
        """The key as text, for the names of stored program files; an arm from a model file adds a hash of
        the file, whose content its path does not name."""
        if self.arm.model is None:
            return repr(self)
        from kmfdq.sim import model_file

        return f"{self!r} model sha256 {model_file.digest(self.arm.model)}"
