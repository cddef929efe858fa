"""YAML → validated, frozen config objects.

Every section is a frozen dataclass. :func:`load` rejects unknown keys, wrong types and impossible
values with a :class:`ConfigError` that names the dotted key and what was expected, before any
JAX work starts.
"""

from __future__ import annotations

import dataclasses
import math
import re
import types
import typing
from pathlib import Path
from typing import Any

import yaml

from kmfdq.errors import ConfigError, check as _check, finite
from kmfdq.sim.arm import Arm


CONTROLLERS = ("kmfdq", "broyden", "kmf_linear", "model_based")
"""The controllers a study can run by name (``kmfdq.controllers.registry`` builds them)."""


@dataclasses.dataclass(frozen=True)
class Primitive:
    """The square-wave actuation primitive (eq. 18) and the settling brake after it; hashable, a jit
    static argument of ``kmfdq.sim.primitives.execute``. ``look``: the seconds of each braked look phase that
    follows the brake for a controller that watches the arm settle (``holding: learned``)."""

    duration: float = 0.3
    brake: float = 0.1
    brake_damping: float = 50.0
    look: float = 0.1

    def __post_init__(self):
        for name, zero_ok, what in (("duration", False, "a square-wave duration > 0 s"),
                                    ("brake", True, "a brake time ≥ 0 s"),
                                    ("brake_damping", True, "a brake damping ≥ 0 N·m·s/rad"),
                                    ("look", False, "a look phase > 0 s")):
            v = getattr(self, name)
            _check(finite(v) and (v > 0 or (zero_ok and v == 0)), name, f"{what}, got {v!r}")
            object.__setattr__(self, name, float(v))


FORGET = ("none", "surprise")
"""Memory policies of KMF-DQ (``ControllerConfig.forget``)."""

HOLDING = ("none", "learned")
"""Holding-torque schemes of KMF-DQ (``ControllerConfig.holding``): none, or learned from drift (gravity)."""


@dataclasses.dataclass(frozen=True)
class RegressionConfig:
    """DQreg solver settings (eqs. 16–17)."""

    max_iter: int = 100
    tol: float | None = None  # relative decrease counted as no progress; None: 4·eps of the dtype

    def validate(self, key: str) -> None:
        _check(self.max_iter >= 1, f"{key}.max_iter", "an iteration cap ≥ 1")
        _check(self.tol is None or self.tol > 0, f"{key}.tol", "a tolerance > 0, or null for 4·eps of the dtype")


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    """The KMF-DQ controller (Section 4, Fig. 1)."""

    k: int | None = None  # None: n + 1 for an n-joint arm
    sigma: float = 0.01
    confirm: int = 1  # hold after this many looks in a row within σ (a look: zero torque); >1 for a noisy camera
    step_cap: float = 0.1
    final_cap: float = 0.03
    memory: int = 256
    initial_explore: int | None = None  # None: 2·(n + 1)
    explore_scale: float = 0.1  # exploratory torques uniform in ±scale·(each joint's torque limit)
    reexplore_count: int = 2
    reexplore_max: int = 40
    surprise_ratio: float = 2.0
    surprise_min: float = 0.005
    forget: str = "surprise"  # after a surprise, older entries are neighbours only when fresh ones run short; "none": never
    holding: str = "none"  # "learned": a holding torque learned from the drift its look phases show (under gravity)
    probe: float = 0.1  # the holding scheme's probe: + this fraction of each joint's torque limit
    probes: int | None = None  # ... joints probed in each primitive's look (a drift-matrix column each); None: n
    regression: RegressionConfig = RegressionConfig()

    def for_joints(self, n: int) -> "ControllerConfig":
        """These settings for an n-joint arm: k, initial_explore and probes filled in where left to the arm."""
        k = n + 1 if self.k is None else self.k
        explore = 2 * (n + 1) if self.initial_explore is None else self.initial_explore
        probes = n if self.probes is None else self.probes
        _check(probes <= n, "controller.probes", f"at most the arm's {n} joints, got {probes}")
        return dataclasses.replace(self, k=k, initial_explore=explore, probes=probes)

    def validate(self, key: str) -> None:
        _check(self.k is None or self.k >= 1, f"{key}.k", "k ≥ 1 nearest neighbours, or null for n + 1")
        _check(self.memory >= 1, f"{key}.memory", "a memory size ≥ 1")
        _check(self.sigma > 0, f"{key}.sigma", "a termination accuracy σ > 0")
        _check(self.confirm >= 1, f"{key}.confirm", "≥ 1 looks within σ before holding")
        _check(self.step_cap > 0, f"{key}.step_cap", "a ScLERP step cap > 0")
        _check(0 <= self.final_cap <= self.step_cap, f"{key}.final_cap", "a last-step cap in [0, step_cap]")
        _check(self.initial_explore is None or self.initial_explore >= 0, f"{key}.initial_explore",
               "a count ≥ 0, or null for 2·(n + 1)")
        if self.k is not None:
            _check(self.k <= self.memory, f"{key}.k", f"k ≤ controller.memory ({self.memory})")
            if self.initial_explore is not None:
                _check(self.initial_explore >= self.k, f"{key}.initial_explore",
                       f"at least k = {self.k} initial exploratory primitives, so k neighbours exist")
        if self.initial_explore is not None:
            _check(self.initial_explore <= self.memory, f"{key}.initial_explore", "no more than controller.memory")
        _check(0 < self.explore_scale <= 1, f"{key}.explore_scale", "a fraction of the torque limit in (0, 1]")
        _check(self.reexplore_count >= 0, f"{key}.reexplore_count", "a count ≥ 0")
        _check(self.reexplore_max >= 0, f"{key}.reexplore_max", "a count ≥ 0")
        _check(self.surprise_ratio > 0, f"{key}.surprise_ratio", "a ratio > 0")
        _check(self.surprise_min >= 0, f"{key}.surprise_min", "a distance ≥ 0")
        _check(self.forget in FORGET, f"{key}.forget", f"one of {list(FORGET)}, got {self.forget!r}")
        _check(self.holding in HOLDING, f"{key}.holding", f"one of {list(HOLDING)}, got {self.holding!r}")
        _check(0 < self.probe <= 1, f"{key}.probe", "a fraction of the torque limit in (0, 1]")
        _check(self.probes is None or self.probes >= 1, f"{key}.probes", "a count of joints ≥ 1, or null for n")
        self.regression.validate(f"{key}.regression")


@dataclasses.dataclass(frozen=True)
class BroydenConfig:
    """The Broyden-Jacobian baseline (``kmfdq.controllers.broyden``); it shares σ, sub-goals and the initial
    exploration with ``controller``."""

    damping: float = 1e-3  # damped pseudo-inverse of Ĵ: λ² = damping · tr(ĴᵀĴ) / n

    def validate(self, key: str) -> None:
        _check(self.damping >= 0, f"{key}.damping", "a relative damping ≥ 0")


@dataclasses.dataclass(frozen=True)
class ModelBasedConfig:
    """The model-based baseline (``kmfdq.controllers.model_based``): IK and dynamics on the nominal arm (``arm``)."""

    ik_iters: int = 20  # damped Gauss-Newton iterations of the pose IK per step (warm-started)
    ik_starts: int = 16  # joint-space IK starts of the first pose and of every target (best kept)
    shoot: int = 2  # corrections of the planned torque per step by a simulated primitive on the nominal arm

    def validate(self, key: str) -> None:
        _check(self.ik_iters >= 1, f"{key}.ik_iters", "≥ 1 IK iterations")
        _check(self.ik_starts >= 1, f"{key}.ik_starts", "≥ 1 IK starts")
        _check(self.shoot >= 0, f"{key}.shoot", "≥ 0 corrections")


@dataclasses.dataclass(frozen=True)
class BaselinesConfig:
    """Settings of the baseline controllers that ``controller`` (KMF-DQ's section) does not hold."""

    broyden: BroydenConfig = BroydenConfig()
    model_based: ModelBasedConfig = ModelBasedConfig()

    def validate(self, key: str) -> None:
        self.broyden.validate(f"{key}.broyden")
        self.model_based.validate(f"{key}.model_based")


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


CHANGE_KINDS = ("link_scale", "mass_scale", "joint_offset_deg", "tool")
"""What an event can change; ``tool_euler_deg`` goes with ``tool``."""


@dataclasses.dataclass(frozen=True)
class Event:
    """A change to every trial's arm from primitive ``at`` on (0-based, exploration counted); the
    controller is not told.

    ``at`` is a primitive index or ``[lo, hi]`` (each trial draws one, uniform, inclusive). Each kind
    named replaces what an earlier event (in list order) set for it; the others stay as they were:
    ``link_scale`` (n factors on each DH row's lengths), ``mass_scale`` (n factors on the links'
    masses: a payload), ``joint_offset_deg`` (n degrees added to the joints' zeros: a bent joint),
    ``tool`` (a massless rigid extension of the end effector: m in the end-effector frame, turned by
    ``tool_euler_deg``, XYZ).
    """

    at: int | tuple[int, ...]
    link_scale: tuple[float, ...] | None = None
    mass_scale: tuple[float, ...] | None = None
    joint_offset_deg: tuple[float, ...] | None = None
    tool: tuple[float, ...] | None = None
    tool_euler_deg: tuple[float, ...] | None = None

    @property
    def at_range(self) -> tuple[int, int]:
        """(lo, hi), the primitives a trial's event may fall on (inclusive)."""
        return (self.at, self.at) if isinstance(self.at, int) else tuple(self.at)

    def validate(self, key: str, n: int) -> None:
        at = self.at
        if isinstance(at, int):
            _check(at >= 0, f"{key}.at", f"a primitive index ≥ 0, got {at}")
        else:
            _check(len(at) == 2 and 0 <= at[0] <= at[1], f"{key}.at",
                   f"a primitive index ≥ 0 or [lo, hi] with 0 ≤ lo ≤ hi, got {list(at)}")
        named = [k for k in CHANGE_KINDS + ("tool_euler_deg",) if getattr(self, k) is not None]
        _check(named, key, f"at least one change: {list(CHANGE_KINDS)} (tool_euler_deg with tool)")
        for name, size, ok, what in (("link_scale", n, lambda v: v > 0, "factors > 0"),
                                     ("mass_scale", n, lambda v: v > 0, "factors > 0"),
                                     ("joint_offset_deg", n, lambda v: True, "angles in degrees"),
                                     ("tool", 3, lambda v: True, "coordinates in m"),
                                     ("tool_euler_deg", 3, lambda v: True, "Euler XYZ angles in degrees")):
            v = getattr(self, name)
            if v is not None:
                _check(len(v) == size and all(ok(x) for x in v), f"{key}.{name}",
                       f"{size} {what}{'' if name.startswith('tool') else ' (one per joint)'}, got {list(v)}")


@dataclasses.dataclass(frozen=True)
class ObservationConfig:
    """The camera: Gaussian noise on every pose a controller sees (position per axis in mm, orientation
    as a rotation vector per axis in degrees). Success and errors are judged on the true pose."""

    noise_position_mm: float = 0.0
    noise_orientation_deg: float = 0.0

    @property
    def noisy(self) -> bool:
        return self.noise_position_mm > 0 or self.noise_orientation_deg > 0

    def validate(self, key: str) -> None:
        _check(self.noise_position_mm >= 0, f"{key}.noise_position_mm", "a standard deviation ≥ 0 mm")
        _check(self.noise_orientation_deg >= 0, f"{key}.noise_orientation_deg", "a standard deviation ≥ 0 degrees")


@dataclasses.dataclass(frozen=True)
class SweepConfig:
    """The robustness sweep (Section 5): ``configs/robustness.yaml``."""

    seed: int = 0
    trials: TrialsConfig = TrialsConfig()
    arm: Arm = Arm()
    primitive: Primitive = Primitive()
    controller: ControllerConfig = ControllerConfig()
    baselines: BaselinesConfig = BaselinesConfig()
    run: RunConfig = RunConfig()
    events: tuple[Event, ...] = ()
    observation: ObservationConfig = ObservationConfig()

    def __post_init__(self):
        object.__setattr__(self, "controller", self.controller.for_joints(self.arm.n))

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

    controllers: tuple[str, ...] = CONTROLLERS

    def validate(self, key: str = "") -> None:
        super().validate(key)
        k = _join(key, "controllers")
        _check(len(self.controllers) >= 1, k, f"at least one of {list(CONTROLLERS)}")
        for i, name in enumerate(self.controllers):
            _check(name in CONTROLLERS, f"{k}[{i}]", f"one of {list(CONTROLLERS)}, got {name!r}")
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
        from kmfdq.studies import grids  # (grid builds on this module)

        overrides, axes = grids.parse_sets(list(scenario.set))
        _check(not axes, ", ".join(axes), "one value per setting (a scenario is not a grid)")
        return from_dict(SweepConfig, grids.with_overrides(to_dict(base), overrides))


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
    controller: ControllerConfig = ControllerConfig()
    baselines: BaselinesConfig = BaselinesConfig()

    def __post_init__(self):
        object.__setattr__(self, "controller", self.controller.for_joints(self.arm.n))

    def validate(self, key: str = "") -> None:
        _check(len(self.start_deg) == self.arm.n, _join(key, "start_deg"),
               f"{self.arm.n} joint angles in degrees (one per joint)")
        _check(len(self.targets) >= 1, _join(key, "targets"), "at least one target pose")
        _check(self.budget >= 1, _join(key, "budget"), "a step budget per target ≥ 1")
        for i, t in enumerate(self.targets):
            t.validate(_join(key, f"targets[{i}]"))
        for name in ("controller", "baselines"):
            getattr(self, name).validate(_join(key, name))
        c = self.controller
        need = c.initial_explore + len(self.targets) * (self.budget + c.reexplore_max)
        _check(c.memory >= need, _join(key, "controller.memory"),
               f"room for every primitive of the run: ≥ initial_explore + targets·(budget + reexplore_max) = {need}")


PHYSICS = ("arm.link_masses", "arm.damping", "primitive.brake_damping")
"""The arm's and the brake's numbers the programs take per trial (``rollout.Physics`` and the drawn
masses), which no model-free controller is told; the model-based baseline knows the nominal arm, so for
it they stay constants (``traced``). The torque limits, which every controller is told, stay constants:
traced into the controller, they moved trajectories at float32 round-off (README, Grids)."""

TRACED = ("controller.sigma", "controller.confirm", "controller.explore_scale", "controller.reexplore_count",
          "controller.reexplore_max", "controller.surprise_ratio", "controller.surprise_min", "controller.probe",
          "baselines.broyden.damping") + PHYSICS
"""The numeric settings the compiled programs take as per-trial values rather than constants: studies
that differ only in them (and in ``trials`` and ``seed``, which never reach a program) share one compiled
program, and a grid's cells share lane batches. Settings that shape arrays or step counts (k, memory,
the joint count, the time step, the primitive's timing, ``run.lanes`` and ``run.chunk``) stay
compile-time constants, and so do the sub-goal caps ``controller.step_cap`` and ``final_cap``: traced,
they moved trajectories at float32 round-off (XLA compiled the step differently: the default study with
both traced, the two-device program with ``step_cap`` traced; README, Grids). So do an arm's DH lengths
(per trial they vary as ``arm.link_length_spread`` and events' ``link_scale``)."""


def traced(controller: str | None = None) -> tuple[str, ...]:
    """The ``TRACED`` settings of a study of ``controller`` (a name of ``CONTROLLERS``; None: KMF-DQ or a
    user's controller): all of them, but the arm's for the model-based baseline, whose programs are built
    on the nominal arm (``PHYSICS`` are then constants)."""
    return tuple(k for k in TRACED if k not in PHYSICS) if controller == "model_based" else TRACED


def get(cfg: Any, key: str) -> Any:
    """The value of a dotted key (``controller.sigma``) of a config object."""
    for name in key.split("."):
        cfg = getattr(cfg, name)
    return cfg


def is_int(key: str) -> bool:
    """Whether a dotted key of the study config holds an integer (``controller.confirm``)."""
    default = get(SweepConfig(), key)
    return isinstance(default, int) and not isinstance(default, bool)


def replace(cfg: Any, values: dict) -> Any:
    """A copy of a config object with each dotted key set; no validation (values may be traced arrays)."""
    for key, value in values.items():
        head, _, rest = key.partition(".")
        value = replace(getattr(cfg, head), {rest: value}) if rest else value
        cfg = dataclasses.replace(cfg, **{head: value})
    return cfg


def program_key(cfg: SweepConfig, controller: str | None = None) -> SweepConfig:
    """What decides a study's compiled programs: the config with the settings ``traced(controller)``, the
    trials, the seed, the checkpoint interval and the events' primitives (each trial's are traced draws)
    at their defaults; the arm's numbers are its preset's. Studies with equal keys run one program."""
    keys = traced(controller)
    default = SweepConfig(arm=cfg.arm)
    reset = {k: get(default, k) for k in keys if not k.startswith("arm.")}
    arm_keys = [k for k in keys if k.startswith("arm.")]
    if arm_keys:
        try:  # the preset's own numbers; an arm of one's own (a DH table without a preset) keeps its
            preset = Arm(preset=cfg.arm.preset, dh=cfg.arm.dh, convention=cfg.arm.convention)
            reset.update({k: get(SweepConfig(arm=preset), k) for k in arm_keys})
        except ConfigError:
            pass
    reset.update(seed=default.seed, trials=default.trials, **{"run.checkpoint_s": default.run.checkpoint_s})
    key = replace(cfg, reset)
    return dataclasses.replace(key, events=tuple(dataclasses.replace(e, at=0) for e in cfg.events))


def _join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name


def _convert(tp: Any, value: Any, key: str) -> Any:
    """``value`` checked against the annotation ``tp`` (recursively), or a ConfigError."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        _check(isinstance(value, dict), key, f"a mapping of {tp.__name__} fields")
        return _build(tp, value, key)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        if len(inner) > 1:  # a number or a list of numbers: the list branch for lists
            listy = [a for a in inner if typing.get_origin(a) is tuple]
            inner = listy if isinstance(value, (list, tuple)) and listy else [a for a in inner if a not in listy]
        return _convert(inner[0], value, key)
    if origin is tuple:
        (inner, _) = typing.get_args(tp)
        _check(isinstance(value, (list, tuple)), key, f"a list of {getattr(inner, '__name__', inner)}")
        return tuple(_convert(inner, v, f"{key}[{i}]") for i, v in enumerate(value))
    if tp is bool:
        _check(isinstance(value, bool), key, "true or false")
        return value
    if tp is int:
        _check(isinstance(value, int) and not isinstance(value, bool), key, "an integer")
        return value
    if tp is float:
        _check(isinstance(value, (int, float)) and not isinstance(value, bool), key, "a number")
        _check(math.isfinite(value), key, "a finite number")
        return float(value)
    if tp is str:
        _check(isinstance(value, str), key, "a string")
        return value
    raise TypeError(f"unsupported config annotation {tp!r} at {key}")


def _build(cls: type, data: dict, key: str) -> Any:
    hints = typing.get_type_hints(cls)
    fields = {f.name for f in dataclasses.fields(cls)}
    for name in data:
        if name not in fields:
            raise ConfigError(f"{_join(key, str(name))}: unknown key; expected one of {sorted(fields)}")
    kwargs = {name: _convert(hints[name], v, _join(key, name)) for name, v in data.items()}
    missing = [f.name for f in dataclasses.fields(cls)
               if f.name not in kwargs and f.default is dataclasses.MISSING
               and f.default_factory is dataclasses.MISSING]
    if missing:
        raise ConfigError(f"{_join(key, missing[0])}: missing; expected a value")
    try:
        return cls(**kwargs)
    except ConfigError as e:  # a section that validates itself names its keys relative to itself
        raise ConfigError(_join(key, str(e))) from None


def from_dict(cls: type, data: dict) -> Any:
    """A validated ``cls`` (SweepConfig or PolygonConfig) from plain data."""
    _check(isinstance(data, dict), "config", "a mapping at the top level")
    cfg = _build(cls, data, "")
    cfg.validate("")
    return cfg


def load(path: str | Path, cls: type = SweepConfig) -> Any:
    """Read and validate a YAML config file; a file that cannot be read or parsed is a ConfigError naming it."""
    return from_dict(cls, read(path))


def read(path: str | Path) -> dict:
    """A YAML config file's mapping, not yet validated (a file that cannot be read or parsed: ConfigError)."""
    try:
        with open(path) as f:
            data = yaml.safe_load(f)
    except FileNotFoundError:
        raise ConfigError(f"config file {path}: no such file") from None
    except IsADirectoryError:
        raise ConfigError(f"config file {path}: is a directory, expected a YAML file") from None
    except OSError as e:
        raise ConfigError(f"config file {path}: cannot be read ({e.strerror or e})") from None
    except yaml.YAMLError as e:
        where = getattr(e, "problem_mark", None)
        at = f" at line {where.line + 1}, column {where.column + 1}" if where is not None else ""
        raise ConfigError(f"config file {path}: not valid YAML{at} ({getattr(e, 'problem', None) or e})") from None
    return {} if data is None else data


def to_dict(cfg: Any) -> dict:
    """Plain data (lists, not tuples) for writing the config back as YAML."""

    def plain(v: Any) -> Any:
        if dataclasses.is_dataclass(v):
            return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, tuple):
            return [plain(x) for x in v]
        return v

    return plain(cfg)
