"""The study configs, composed from the layers' own sections: what a YAML config file may hold.

Every section is a frozen dataclass: the simulation layer's (``arm``, ``primitive``, ``events``,
``observation``) and the controller layer's (``task``, ``controller``, ``baselines``) live with their
layers; this module adds the harness's (``trials``, ``run``) and the studies' (compare, adaptation,
polygon). ``kmfdq.config.loader`` reads and validates them. No JAX here.
"""

from __future__ import annotations

import dataclasses
import re

from kmfdq.controllers import registry
from kmfdq.controllers.settings import (BaselinesConfig, BroydenConfig, ControllerConfig, ModelBasedConfig,
                                        RegressionConfig, TaskConfig)
from kmfdq.errors import ConfigError, check as _check
from kmfdq.settings import traced_keys
from kmfdq.sim.arm import Arm
from kmfdq.sim.settings import CHANGE_KINDS, Event, ObservationConfig, Primitive

__all__ = ["TrialsConfig", "RunConfig", "SweepConfig", "CompareConfig", "Scenario", "AdaptationConfig",
           "PoseTarget", "PolygonConfig", "TRACED", "PHYSICS", "DEPRECATED", "TaskConfig", "ControllerConfig",
           "RegressionConfig", "BaselinesConfig", "BroydenConfig", "ModelBasedConfig", "Arm", "Primitive",
           "Event", "ObservationConfig", "CHANGE_KINDS"]


@dataclasses.dataclass(frozen=True)
class TrialsConfig:
    """How many trials, their step budget, and how starts and reachable targets are sampled.

    Starts and targets are joint configurations drawn uniformly per joint in [low, high] degrees
    (null: the arm's ``joint_range_deg``) and turned into poses by forward kinematics in the harness.
    With ``target_offset_deg`` set, a target is instead the start plus a uniform offset in ±offset per
    joint (clipped to the joint ranges when the arm enforces them).
    """

    n: int = 100
    budget: int = 100
    start_low_deg: tuple[float, ...] | None = None
    start_high_deg: tuple[float, ...] | None = None
    target_low_deg: tuple[float, ...] | None = None
    target_high_deg: tuple[float, ...] | None = None
    target_offset_deg: float | None = None

    def bounds(self, arm: Arm) -> dict[str, tuple[float, ...]]:
        """The four bounds (degrees, n each), the arm's joint ranges where left null."""
        lo, hi = zip(*arm.joint_range_deg)
        default = dict(start_low_deg=lo, start_high_deg=hi, target_low_deg=lo, target_high_deg=hi)
        return {k: v if getattr(self, k) is None else getattr(self, k) for k, v in default.items()}

    def validate(self, key: str, arm: Arm = Arm()) -> None:
        _check(self.n >= 1, f"{key}.n", "at least 1 trial")
        _check(self.budget >= 1, f"{key}.budget", "a step budget ≥ 1")
        b = self.bounds(arm)
        for name in b:
            _check(len(b[name]) == arm.n, f"{key}.{name}", f"{arm.n} joint bounds in degrees (one per joint)")
        for name in ("start", "target"):
            lo, hi = b[f"{name}_low_deg"], b[f"{name}_high_deg"]
            _check(all(a <= c for a, c in zip(lo, hi)), f"{key}.{name}_high_deg", f"bounds ≥ {name}_low_deg")
            if arm.joint_limits:
                inside = all(r[0] <= a and c <= r[1] for a, c, r in zip(lo, hi, arm.joint_range_deg))
                _check(inside, f"{key}.{name}_low_deg", "bounds within arm.joint_range_deg (joint limits are on)")
        if self.target_offset_deg is not None:
            _check(self.target_offset_deg > 0, f"{key}.target_offset_deg", "an offset > 0 degrees or null")


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Execution: how many trials each device steps together (``lanes``), for how many primitives (``chunk``).

    Between chunks the trials still running are packed into batches of ``lanes``: a smaller
    batch wastes less on finished trials, a larger one spreads the per-step overhead wider (on a
    GPU, thousands). Results are bit-for-bit the same for one ``lanes`` whatever the trial count;
    another ``lanes`` (or device count) compiles another program, whose float round-off the
    closed loop can amplify into different trajectories.
    """

    chunk: int = 10
    lanes: int = 16
    checkpoint_s: float = 30.0  # a run directory's checkpoint at most this often (0: every chunk); no effect on results

    def validate(self, key: str) -> None:
        _check(self.chunk >= 1, f"{key}.chunk", "a chunk of ≥ 1 steps")
        _check(self.lanes >= 1, f"{key}.lanes", "≥ 1 trials per lane batch")
        _check(self.checkpoint_s >= 0, f"{key}.checkpoint_s", "seconds ≥ 0 between checkpoints")


@dataclasses.dataclass(frozen=True)
class SweepConfig:
    """The robustness sweep (Section 5): ``configs/robustness.yaml``."""

    seed: int = 0
    trials: TrialsConfig = TrialsConfig()
    arm: Arm = Arm()
    primitive: Primitive = Primitive()
    task: TaskConfig = TaskConfig()
    controller: ControllerConfig = ControllerConfig()
    baselines: BaselinesConfig = BaselinesConfig()
    run: RunConfig = RunConfig()
    events: tuple[Event, ...] = ()
    observation: ObservationConfig = ObservationConfig()

    def __post_init__(self):  # the derived settings: k, initial_explore and probes from n, memory from the budget
        object.__setattr__(self, "controller", self.controller.for_joints(self.arm.n, self.trials.budget))

    def validate(self, key: str = "") -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "trials":
                v.validate(_join(key, f.name), self.arm)
            elif f.name == "events":
                for i, e in enumerate(v):
                    e.validate(_join(key, f"events[{i}]"), self.arm.n)
            elif hasattr(v, "validate"):
                v.validate(_join(key, f.name))
        c = self.controller
        _check(c.memory >= c.initial_explore + self.trials.budget + c.reexplore_max,
               _join(key, "controller.memory"),
               f"room for every primitive of a trial: ≥ initial_explore + trials.budget + reexplore_max "
               f"= {c.initial_explore + self.trials.budget + c.reexplore_max}")


@dataclasses.dataclass(frozen=True)
class CompareConfig(SweepConfig):
    """A comparison (``configs/compare.yaml``): one study per listed controller, on identical trials."""

    controllers: tuple[str, ...] = registry.BUILTIN

    def validate(self, key: str = "") -> None:
        super().validate(key)
        k = _join(key, "controllers")
        known = list(registry.names())
        _check(len(self.controllers) >= 1, k, f"at least one of {known}")
        for i, name in enumerate(self.controllers):
            _check(name in known, f"{k}[{i}]", f"a registered controller, one of {known}, got {name!r}")
        _check(len(set(self.controllers)) == len(self.controllers), k, "each controller at most once")

    def study(self) -> SweepConfig:
        """The study of one controller: this config without the controller list."""
        return SweepConfig(**{f.name: getattr(self, f.name) for f in dataclasses.fields(SweepConfig)})


@dataclasses.dataclass(frozen=True)
class Scenario:
    """One scenario of an adaptation study: the events and camera its studies run with, and settings of
    its own (``KEY=VALUE`` with a dotted key, as ``--set`` takes them)."""

    name: str
    events: tuple[Event, ...] = ()
    observation: ObservationConfig = ObservationConfig()
    set: tuple[str, ...] = ()


@dataclasses.dataclass(frozen=True)
class AdaptationConfig(CompareConfig):
    """An adaptation study (``configs/adaptation.yaml``): every scenario × every listed controller, each
    a study of this config with the scenario's events and camera, on identical trials."""

    scenarios: tuple[Scenario, ...] = ()

    def validate(self, key: str = "") -> None:
        super().validate(key)
        _check(not self.events and not self.observation.noisy, _join(key, "events"),
               "no events or camera noise at the top level of an adaptation config: give them per scenario")
        k = _join(key, "scenarios")
        _check(len(self.scenarios) >= 1, k, "at least one scenario")
        names = [sc.name for sc in self.scenarios]
        for i, sc in enumerate(self.scenarios):
            _check(re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._-]*", sc.name) is not None, f"{k}[{i}].name",
                   f"a name of letters, digits, '.', '-' and '_' (a directory name), got {sc.name!r}")
            _check(sc.name not in names[:i], f"{k}[{i}].name", f"a name used once, got {sc.name!r} again")
            for j, e in enumerate(sc.events):
                e.validate(f"{k}[{i}].events[{j}]", self.arm.n)
            sc.observation.validate(f"{k}[{i}].observation")
            try:
                self.study(sc)
            except ConfigError as e:
                raise ConfigError(f"{k}[{i}].set: {e}") from None

    def study(self, scenario: Scenario | None = None) -> SweepConfig:
        """The study of one controller in ``scenario`` (none: this config without its lists)."""
        base = super().study()
        if scenario is None:
            return base
        base = dataclasses.replace(base, events=scenario.events, observation=scenario.observation)
        if not scenario.set:
            return base
        from kmfdq.config import loader, overrides  # (they build on this module)

        values, axes = overrides.parse_sets(list(scenario.set))
        _check(not axes, ", ".join(axes), "one value per setting (a scenario is not a grid)")
        return loader.from_dict(SweepConfig, overrides.with_overrides(loader.to_dict(base), values))


@dataclasses.dataclass(frozen=True)
class PoseTarget:
    """A target pose: position (m) and orientation as Euler XYZ angles (rad), as in Table 2."""

    position: tuple[float, ...]
    euler_xyz: tuple[float, ...]

    def validate(self, key: str) -> None:
        _check(len(self.position) == 3, f"{key}.position", "3 coordinates in m")
        _check(len(self.euler_xyz) == 3, f"{key}.euler_xyz", "3 Euler XYZ angles in rad")


@dataclasses.dataclass(frozen=True)
class PolygonConfig:
    """The polygon experiment (Table 2, Figs. 3–6): ``configs/polygon.yaml``."""

    seed: int = 0
    start_deg: tuple[float, ...] = (125.0, 0.0, -15.0)
    targets: tuple[PoseTarget, ...] = ()
    budget: int = 100
    arm: Arm = Arm()
    primitive: Primitive = Primitive()
    task: TaskConfig = TaskConfig()
    controller: ControllerConfig = ControllerConfig()
    baselines: BaselinesConfig = BaselinesConfig()

    def __post_init__(self):  # derived as a study's, the memory for every target in turn
        c = self.controller.for_joints(self.arm.n, 0)
        need = len(self.targets) * (self.budget + c.reexplore_max) - c.reexplore_max
        object.__setattr__(self, "controller", self.controller.for_joints(self.arm.n, need))

    def validate(self, key: str = "") -> None:
        _check(len(self.start_deg) == self.arm.n, _join(key, "start_deg"),
               f"{self.arm.n} joint angles in degrees (one per joint)")
        _check(len(self.targets) >= 1, _join(key, "targets"), "at least one target pose")
        _check(self.budget >= 1, _join(key, "budget"), "a step budget per target ≥ 1")
        for i, t in enumerate(self.targets):
            t.validate(_join(key, f"targets[{i}]"))
        for name in ("task", "controller", "baselines"):
            getattr(self, name).validate(_join(key, name))
        c = self.controller
        need = c.initial_explore + len(self.targets) * (self.budget + c.reexplore_max)
        _check(c.memory >= need, _join(key, "controller.memory"),
               f"room for every primitive of the run: ≥ initial_explore + targets·(budget + reexplore_max) = {need}")


def _join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name


TRACED = tuple(k for kind in ("setting", "physics") for k, v in traced_keys(SweepConfig) if v == kind)
"""The numeric settings the compiled programs take as per-trial values rather than constants, read from
the fields' marks (``kmfdq.settings.traced``): studies that differ only in them (and in ``trials`` and
``seed``, which never reach a program) share one compiled program, and a grid's cells share lane batches.
Settings that shape arrays or step counts (k, memory, the joint count, the time step, the primitive's
timing, ``run.lanes`` and ``run.chunk``) stay compile-time constants, and so do the sub-goal caps
``controller.step_cap`` and ``final_cap``: traced, they moved trajectories at float32 round-off (XLA
compiled the step differently). So do an arm's DH lengths (per trial they vary as
``arm.link_length_spread`` and events' ``link_scale``) and its torque limits."""

PHYSICS = tuple(k for k, v in traced_keys(SweepConfig) if v == "physics")
"""The arm's and the brake's traced numbers, which no model-free controller is told; for a controller
that knows the arm (``Registered.knows_arm``) they stay constants."""

DEPRECATED = {"controller.sigma": "task.sigma", "controller.confirm": "task.confirm"}
"""Old dotted keys and the keys that replaced them; an old key still works, with a warning."""
