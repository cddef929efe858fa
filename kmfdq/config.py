"""YAML → validated, frozen config objects.

Every section is a frozen dataclass. :func:`load` rejects unknown keys, wrong types and impossible
values with a :class:`ConfigError` that names the dotted key and what was expected, before any
JAX work starts.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from pathlib import Path
from typing import Any

import yaml


CONTROLLERS = ("kmfdq", "broyden", "kmf_linear", "model_based")
"""The controllers a study can run by name (``kmfdq.registry`` builds them)."""


class ConfigError(ValueError):
    """A config value is unknown, mistyped or impossible; the message names the key."""


def _check(cond: bool, key: str, expected: str) -> None:
    if not cond:
        raise ConfigError(f"{key}: expected {expected}")


@dataclasses.dataclass(frozen=True)
class ArmConfig:
    """The simulated arm (Table 1) and how instances in a batch may differ."""

    link_lengths: tuple[float, ...] = (0.5, 0.5, 0.5)
    link_masses: tuple[float, ...] = (1.0, 1.0, 1.0)
    damping: float = 0.05
    torque_limit: float = 10.0
    gravity: bool = False
    timestep: float = 0.002
    # Per-trial relative spread of link lengths / masses: each trial's arm gets
    # l·(1 + u), u ~ U(−spread, spread). The controller is never told.
    link_length_spread: float = 0.0
    link_mass_spread: float = 0.0

    def validate(self, key: str) -> None:
        _check(len(self.link_lengths) == 3, f"{key}.link_lengths", "3 link lengths (the paper's 3-DOF arm)")
        _check(all(v > 0 for v in self.link_lengths), f"{key}.link_lengths", "positive lengths in m")
        _check(len(self.link_masses) == len(self.link_lengths), f"{key}.link_masses", "one mass per link")
        _check(all(v > 0 for v in self.link_masses), f"{key}.link_masses", "positive masses in kg")
        _check(self.damping >= 0, f"{key}.damping", "a damping ≥ 0 N·m·s/rad")
        _check(self.torque_limit > 0, f"{key}.torque_limit", "a torque limit > 0 N·m")
        _check(0 < self.timestep <= 0.05, f"{key}.timestep", "a timestep in (0, 0.05] s")
        _check(0 <= self.link_length_spread < 1, f"{key}.link_length_spread", "a relative spread in [0, 1)")
        _check(0 <= self.link_mass_spread < 1, f"{key}.link_mass_spread", "a relative spread in [0, 1)")


@dataclasses.dataclass(frozen=True)
class PrimitiveConfig:
    """The square-wave actuation primitive (eq. 18) and the settling brake after it."""

    duration: float = 0.3
    brake: float = 0.1
    brake_damping: float = 50.0

    def validate(self, key: str) -> None:
        _check(self.duration > 0, f"{key}.duration", "a square-wave duration > 0 s")
        _check(self.brake >= 0, f"{key}.brake", "a brake time ≥ 0 s")
        _check(self.brake_damping >= 0, f"{key}.brake_damping", "a brake damping ≥ 0 N·m·s/rad")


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

    k: int = 4
    sigma: float = 0.01
    step_cap: float = 0.1
    final_cap: float = 0.03
    memory: int = 256
    initial_explore: int = 8
    explore_torque: float = 1.0
    reexplore_count: int = 2
    reexplore_max: int = 40
    surprise_ratio: float = 2.0
    surprise_min: float = 0.005
    regression: RegressionConfig = RegressionConfig()

    def validate(self, key: str) -> None:
        _check(self.k >= 1, f"{key}.k", "k ≥ 1 nearest neighbours")
        _check(self.memory >= 1, f"{key}.memory", "a memory size ≥ 1")
        _check(self.k <= self.memory, f"{key}.k", f"k ≤ controller.memory ({self.memory})")
        _check(self.sigma > 0, f"{key}.sigma", "a termination accuracy σ > 0")
        _check(self.step_cap > 0, f"{key}.step_cap", "a ScLERP step cap > 0")
        _check(0 <= self.final_cap <= self.step_cap, f"{key}.final_cap", "a last-step cap in [0, step_cap]")
        _check(self.initial_explore >= self.k, f"{key}.initial_explore",
               f"at least k = {self.k} initial exploratory primitives, so k neighbours exist")
        _check(self.initial_explore <= self.memory, f"{key}.initial_explore", "no more than controller.memory")
        _check(self.explore_torque > 0, f"{key}.explore_torque", "an exploration torque > 0 N·m")
        _check(self.reexplore_count >= 0, f"{key}.reexplore_count", "a count ≥ 0")
        _check(self.reexplore_max >= 0, f"{key}.reexplore_max", "a count ≥ 0")
        _check(self.surprise_ratio > 0, f"{key}.surprise_ratio", "a ratio > 0")
        _check(self.surprise_min >= 0, f"{key}.surprise_min", "a distance ≥ 0")
        self.regression.validate(f"{key}.regression")


@dataclasses.dataclass(frozen=True)
class BroydenConfig:
    """The Broyden-Jacobian baseline (``kmfdq.broyden``); it shares σ, sub-goals and the initial
    exploration with ``controller``."""

    damping: float = 1e-3  # damped pseudo-inverse of Ĵ: λ² = damping · tr(ĴᵀĴ) / n

    def validate(self, key: str) -> None:
        _check(self.damping >= 0, f"{key}.damping", "a relative damping ≥ 0")


@dataclasses.dataclass(frozen=True)
class ModelBasedConfig:
    """The model-based baseline (``kmfdq.model_based``): IK and dynamics on the nominal arm (``arm``)."""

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
    and turned into poses by forward kinematics in the harness. With ``target_offset_deg`` set,
    a target is instead the start plus a uniform offset in ±offset per joint.
    """

    n: int = 100
    budget: int = 100
    start_low_deg: tuple[float, ...] = (-180.0, -150.0, -150.0)
    start_high_deg: tuple[float, ...] = (180.0, 150.0, 150.0)
    target_low_deg: tuple[float, ...] = (-180.0, -150.0, -150.0)
    target_high_deg: tuple[float, ...] = (180.0, 150.0, 150.0)
    target_offset_deg: float | None = None

    def validate(self, key: str) -> None:
        _check(self.n >= 1, f"{key}.n", "at least 1 trial")
        _check(self.budget >= 1, f"{key}.budget", "a step budget ≥ 1")
        for name in ("start", "target"):
            lo, hi = getattr(self, f"{name}_low_deg"), getattr(self, f"{name}_high_deg")
            _check(len(lo) == 3, f"{key}.{name}_low_deg", "3 joint bounds in degrees")
            _check(len(hi) == 3, f"{key}.{name}_high_deg", "3 joint bounds in degrees")
            _check(all(a <= b for a, b in zip(lo, hi)), f"{key}.{name}_high_deg", f"bounds ≥ {name}_low_deg")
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

    def validate(self, key: str) -> None:
        _check(self.chunk >= 1, f"{key}.chunk", "a chunk of ≥ 1 steps")
        _check(self.lanes >= 1, f"{key}.lanes", "≥ 1 trials per lane batch")


@dataclasses.dataclass(frozen=True)
class SweepConfig:
    """The robustness sweep (Section 5): ``configs/robustness.yaml``."""

    seed: int = 0
    trials: TrialsConfig = TrialsConfig()
    arm: ArmConfig = ArmConfig()
    primitive: PrimitiveConfig = PrimitiveConfig()
    controller: ControllerConfig = ControllerConfig()
    baselines: BaselinesConfig = BaselinesConfig()
    run: RunConfig = RunConfig()

    def validate(self, key: str = "") -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if hasattr(v, "validate"):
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
    arm: ArmConfig = ArmConfig()
    primitive: PrimitiveConfig = PrimitiveConfig()
    controller: ControllerConfig = ControllerConfig()
    baselines: BaselinesConfig = BaselinesConfig()

    def validate(self, key: str = "") -> None:
        _check(len(self.start_deg) == 3, _join(key, "start_deg"), "3 joint angles in degrees")
        _check(len(self.targets) >= 1, _join(key, "targets"), "at least one target pose")
        _check(self.budget >= 1, _join(key, "budget"), "a step budget per target ≥ 1")
        for i, t in enumerate(self.targets):
            t.validate(_join(key, f"targets[{i}]"))
        for name in ("arm", "primitive", "controller", "baselines"):
            getattr(self, name).validate(_join(key, name))
        c = self.controller
        need = c.initial_explore + len(self.targets) * (self.budget + c.reexplore_max)
        _check(c.memory >= need, _join(key, "controller.memory"),
               f"room for every primitive of the run: ≥ initial_explore + targets·(budget + reexplore_max) = {need}")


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
        (inner,) = [a for a in args if a is not type(None)]
        return _convert(inner, value, key)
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
    return cls(**kwargs)


def from_dict(cls: type, data: dict) -> Any:
    """A validated ``cls`` (SweepConfig or PolygonConfig) from plain data."""
    _check(isinstance(data, dict), "config", "a mapping at the top level")
    cfg = _build(cls, data, "")
    cfg.validate("")
    return cfg


def load(path: str | Path, cls: type = SweepConfig) -> Any:
    """Read and validate a YAML config file."""
    with open(path) as f:
        data = yaml.safe_load(f)
    return from_dict(cls, {} if data is None else data)


def to_dict(cfg: Any) -> dict:
    """Plain data (lists, not tuples) for writing the config back as YAML."""

    def plain(v: Any) -> Any:
        if dataclasses.is_dataclass(v):
            return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, tuple):
            return [plain(x) for x in v]
        return v

    return plain(cfg)
