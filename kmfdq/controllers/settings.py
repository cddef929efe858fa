"""The controller layer's config sections: the task every controller is given (``task:``), KMF-DQ's
settings (``controller:``) and the baselines' (``baselines:``). Plain frozen dataclasses; no JAX."""

from __future__ import annotations

import dataclasses
import math

from kmfdq.errors import check as _check
from kmfdq.settings import traced


@dataclasses.dataclass(frozen=True)
class TaskConfig:
    """The task, the same for every controller: reach the target within σ on DQdist (eq. 10) and hold.

    The harness judges success by it and hands it to every controller (``Settings.task``); a controller
    holds after ``confirm`` looks in a row within σ (``kmfdq.controllers.task.hold``)."""

    sigma: float = traced(0.01)  # termination accuracy on DQdist
    confirm: int = traced(1)  # hold after this many looks in a row within σ (a look: zero torque); >1 for a noisy
                              # camera

    def validate(self, key: str) -> None:
        _check(self.sigma > 0, f"{key}.sigma", "a termination accuracy σ > 0")
        _check(self.confirm >= 1, f"{key}.confirm", "≥ 1 looks within σ before holding")


STANDALONE_BUDGET = 100
"""The control budget a controller built outside a study sizes its memory for (the paper's)."""

MEMORY_QUANTUM = 32
"""A derived memory is rounded up to a multiple of this: the memory's size shapes the compiled programs, so
studies with nearby budgets then share one."""


def memory_for(primitives: int) -> int:
    """The derived ``controller.memory``: room for ``primitives`` entries, rounded up to ``MEMORY_QUANTUM``."""
    return MEMORY_QUANTUM * math.ceil(primitives / MEMORY_QUANTUM)


FORGET = ("none", "surprise")
"""Memory policies of KMF-DQ (``ControllerConfig.forget``)."""

FRICTION = ("none", "learned")
"""Friction schemes of KMF-DQ (``ControllerConfig.friction``): none, or a per-joint dead band learned from
the waves sent and the poses they reached (``kmfdq.controllers.friction``)."""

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
    step_cap: float = 0.1
    final_cap: float = 0.03
    memory: int | None = None  # None: room for every primitive of a trial (``memory_for``)
    initial_explore: int | None = None  # None: 2·(n + 1)
    explore_scale: float = traced(0.1)  # the first exploratory torques: uniform in ±scale·(each joint's torque limit)
    explore_size: float = traced(0.1)  # > 0: the scale adapts until exploratory moves are about this DQdist;
                                       # 0: explore_scale throughout
    kick_scale: float = traced(0.5)  # re-explorations at this fraction of the exploration's scale
    reexplore_count: int = traced(2)
    reexplore_max: int = traced(40)
    surprise_ratio: float = traced(2.0)
    surprise_min: float = traced(0.005)
    forget: str = "surprise"  # after a surprise, older entries are neighbours only when fresh ones run short;
                              # "none": never
    holding: str = "none"  # "learned": a holding torque learned from the drift its look phases show (under gravity)
    probe: float = traced(0.1)  # the holding scheme's probe: + this fraction of each joint's torque limit
    probes: int | None = None  # ... joints probed in each primitive's look (a drift-matrix column each); None: n
    friction: str = "none"  # "learned": each joint's dead band learned and added to the waves (joint friction)
    friction_step: float = traced(0.25)  # ... the dead-band search's relative step per primitive
    friction_window: int | None = None  # ... observations (nearest) the error is fitted on; None: 4·n
    regression: RegressionConfig = RegressionConfig()

    def for_joints(self, n: int, budget: int = STANDALONE_BUDGET) -> "ControllerConfig":
        """These settings for an n-joint arm and a control budget: k, initial_explore, probes and memory
        filled in where left to be derived."""
        k = n + 1 if self.k is None else self.k
        explore = 2 * (n + 1) if self.initial_explore is None else self.initial_explore
        probes = n if self.probes is None else self.probes
        window = 4 * n if self.friction_window is None else self.friction_window
        _check(probes <= n, "controller.probes", f"at most the arm's {n} joints, got {probes}")
        memory = memory_for(explore + budget + self.reexplore_max) if self.memory is None else self.memory
        _check(window <= memory, "controller.friction_window", f"at most controller.memory ({memory}), got {window}")
        return dataclasses.replace(self, k=k, initial_explore=explore, probes=probes, memory=memory,
                                   friction_window=window)

    def validate(self, key: str) -> None:
        _check(self.k is None or self.k >= 1, f"{key}.k", "k ≥ 1 nearest neighbours, or null for n + 1")
        _check(self.memory is None or self.memory >= 1, f"{key}.memory",
               "a memory size ≥ 1, or null for room for a trial")
        _check(self.step_cap > 0, f"{key}.step_cap", "a ScLERP step cap > 0")
        _check(0 <= self.final_cap <= self.step_cap, f"{key}.final_cap", "a last-step cap in [0, step_cap]")
        _check(self.initial_explore is None or self.initial_explore >= 0, f"{key}.initial_explore",
               "a count ≥ 0, or null for 2·(n + 1)")
        if self.k is not None:
            if self.memory is not None:
                _check(self.k <= self.memory, f"{key}.k", f"k ≤ controller.memory ({self.memory})")
            if self.initial_explore is not None:
                _check(self.initial_explore >= self.k, f"{key}.initial_explore",
                       f"at least k = {self.k} initial exploratory primitives, so k neighbours exist")
        if self.initial_explore is not None and self.memory is not None:
            _check(self.initial_explore <= self.memory, f"{key}.initial_explore", "no more than controller.memory")
        _check(0 < self.explore_scale <= 1, f"{key}.explore_scale", "a fraction of the torque limit in (0, 1]")
        _check(self.reexplore_count >= 0, f"{key}.reexplore_count", "a count ≥ 0")
        _check(self.reexplore_max >= 0, f"{key}.reexplore_max", "a count ≥ 0")
        _check(self.surprise_ratio > 0, f"{key}.surprise_ratio", "a ratio > 0")
        _check(self.surprise_min >= 0, f"{key}.surprise_min", "a distance ≥ 0")
        _check(self.forget in FORGET, f"{key}.forget", f"one of {list(FORGET)}, got {self.forget!r}")
        _check(self.friction in FRICTION, f"{key}.friction", f"one of {list(FRICTION)}, got {self.friction!r}")
        _check(0 < self.friction_step <= 1, f"{key}.friction_step", "a relative step in (0, 1]")
        _check(self.friction_window is None or self.friction_window >= 2, f"{key}.friction_window",
               "a count ≥ 2, or null for 4·n")
        _check(self.holding in HOLDING, f"{key}.holding", f"one of {list(HOLDING)}, got {self.holding!r}")
        _check(0 < self.probe <= 1, f"{key}.probe", "a fraction of the torque limit in (0, 1]")
        _check(self.probes is None or self.probes >= 1, f"{key}.probes", "a count of joints ≥ 1, or null for n")
        self.regression.validate(f"{key}.regression")


@dataclasses.dataclass(frozen=True)
class BroydenConfig:
    """The Broyden-Jacobian baseline (``kmfdq.controllers.broyden``); it shares the sub-goals and the initial
    exploration with ``controller``."""

    damping: float = traced(1e-3)  # damped pseudo-inverse of Ĵ: λ² = damping · tr(ĴᵀĴ) / n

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
class CalibratingConfig:
    """The calibrating model-based controller (``kmfdq.controllers.calibrating``): ``model_based`` whose arm
    parameters follow the poses it sees by recursive Gauss–Newton."""

    prior: float = traced(1e-3)  # information on the nominal arm before any primitive (A₀ = prior·I)
    forget: float = traced(0.02)  # A ← forget·A + JᵀJ each primitive (< 1: older primitives count less)
    damping: float = traced(1e-3)  # Levenberg–Marquardt damping of the θ step, relative to mean(diag A)
    step_max: float = traced(0.3)  # the longest θ step of one Gauss–Newton iteration
    ik_iters: int = 10  # IK iterations of the pose a primitive started from (warm-started)
    iterations: int = 3  # Gauss–Newton steps of the belief per primitive (re-linearised each)

    def validate(self, key: str) -> None:
        _check(self.prior > 0, f"{key}.prior", "> 0")
        _check(0 < self.forget <= 1, f"{key}.forget", "in (0, 1]")
        _check(self.damping >= 0, f"{key}.damping", "≥ 0")
        _check(self.step_max > 0, f"{key}.step_max", "> 0")
        _check(self.ik_iters >= 1, f"{key}.ik_iters", "≥ 1 IK iterations")
        _check(self.iterations >= 1, f"{key}.iterations", "≥ 1 steps")


@dataclasses.dataclass(frozen=True)
class BaselinesConfig:
    """Settings of the baseline controllers that ``controller`` (KMF-DQ's section) does not hold."""

    broyden: BroydenConfig = BroydenConfig()
    model_based: ModelBasedConfig = ModelBasedConfig()
    calibrating: CalibratingConfig = CalibratingConfig()

    def validate(self, key: str) -> None:
        self.broyden.validate(f"{key}.broyden")
        self.model_based.validate(f"{key}.model_based")
        self.calibrating.validate(f"{key}.calibrating")
