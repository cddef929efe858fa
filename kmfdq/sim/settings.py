"""The simulation layer's config sections: the primitive's timing (``primitive:``), kinematic changes
(``events:``) and the camera (``observation:``). Plain frozen dataclasses, validated on construction or
by ``validate``; no JAX, so a config loads and fails before any JAX work starts."""

from __future__ import annotations

import dataclasses

from kmfdq.errors import check as _check, finite
from kmfdq.settings import traced


@dataclasses.dataclass(frozen=True)
class Primitive:
    """The square-wave actuation primitive (eq. 18) and the settling brake after it; hashable, a jit
    static argument of ``primitives.execute``. The brake damps joint j by
    ``max(brake_damping, brake_rate·M_jj)`` (M_jj: the inertia it carries, armature included), so that
    the arm is at rest when it is observed. ``look``: the seconds of each look phase that follows the
    brake for a controller that watches the arm creep (``holding: learned``), at ``brake_damping``."""

    duration: float = 0.3
    brake: float = 0.1
    brake_damping: float = traced(50.0, physics=True)
    brake_rate: float = 300.0
    look: float = 0.1

    def __post_init__(self):
        for name, zero_ok, what in (("duration", False, "a square-wave duration > 0 s"),
                                    ("brake", True, "a brake time ≥ 0 s"),
                                    ("brake_damping", True, "a brake damping ≥ 0 N·m·s/rad"),
                                    ("brake_rate", True, "a brake rate ≥ 0 per s (damping per kg·m²)"),
                                    ("look", False, "a look phase > 0 s")):
            v = getattr(self, name)
            _check(finite(v) and (v > 0 or (zero_ok and v == 0)), name, f"{what}, got {v!r}")
            object.__setattr__(self, name, float(v))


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
