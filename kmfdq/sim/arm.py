"""A serial arm as data: a DH table with link masses, torque limits and joint properties; named presets.

One frozen type, :class:`Arm`, describes the arm to the simulator (``kmfdq.sim.mjx_arm``), the harness
and the model-based baseline. It is the config section ``arm:`` and is validated once, on
construction: fields left out come from the preset (``paper3`` when neither ``preset`` nor ``dh``
is given) and are then stored resolved, one value per joint, so a written-back config is explicit.
No JAX here: a config loads and fails before any JAX work starts.

Conventions: ``standard`` DH (Corke; the paper's arm) chains Rz(θ_i)·Tz(d_i)·Tx(a_i)·Rx(α_i),
``modified`` DH (Craig; as Franka publishes the Panda) chains Rx(α_i)·Tx(a_i)·Rz(θ_i)·Tz(d_i),
with θ_i = q_i + offset_i. The end effector is the last DH frame moved by ``tool`` (m, in that frame).

An arm may instead come from a MuJoCo model file (``model``, MJCF or URDF, with ``site`` the end
effector): its fields left out are then the file's, read by ``kmfdq.sim.model_file`` (MuJoCo, not JAX),
and it has no DH table (``dh``, ``convention`` and ``preset`` are null); ``tool`` is in the site's frame.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from kmfdq.errors import ConfigError, check, finite as _finite
from kmfdq.settings import traced

__all__ = ["DH", "Arm", "PRESETS", "CONVENTIONS", "N_JOINTS_RANGE", "LINK_RADIUS", "geometry", "scaled", "link_fields"]

N_JOINTS_RANGE = (2, 12)
"""Joint counts an arm may have (inclusive)."""

CONVENTIONS = ("standard", "modified")

LINK_RADIUS = 0.025
"""Radius of every link's solid cylinder (m); it enters the links' inertia about their own axis."""


@dataclasses.dataclass(frozen=True)
class DH:
    """One revolute joint's DH row: lengths in metres, angles in degrees."""

    a: float
    d: float
    alpha_deg: float
    offset_deg: float = 0.0

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            check(_finite(v), f.name, f"a finite number, got {v!r}")
            object.__setattr__(self, f.name, float(v))


_P3 = [DH(0.5, 0.0, 0.0), DH(0.5, 0.0, 90.0), DH(0.5, 0.0, 0.0)]
PRESETS: dict[str, dict] = {
    # The paper's arm (Tables 1-2): alpha recovered from Table 2's poses.
    "paper3": dict(convention="standard", dh=_P3, link_masses=[1.0, 1.0, 1.0], torque_limit=10.0,
                   joint_range_deg=[[-180, 180], [-150, 150], [-150, 150]], damping=0.05),
    # A 2-link planar arm (Kormushev et al. 2015's setting), 0.5 m links; poses stay in its plane.
    "planar2": dict(convention="standard", dh=[DH(0.5, 0.0, 0.0), DH(0.5, 0.0, 0.0)], link_masses=[1.0, 1.0],
                    torque_limit=10.0, joint_range_deg=[[-180, 180], [-150, 150]], damping=0.05),
    # Universal Robots UR5e: UR's published DH table, link masses and joint torque limits (size 3 / size 1
    # joints 150 / 28 N·m), ±360°; armature 0.1 kg·m² per joint as in MuJoCo Menagerie's ur5e model.
    "ur5e": dict(convention="standard",
                 dh=[DH(0.0, 0.1625, 90.0), DH(-0.425, 0.0, 0.0), DH(-0.3922, 0.0, 0.0),
                     DH(0.0, 0.1333, 90.0), DH(0.0, 0.0997, -90.0), DH(0.0, 0.0996, 0.0)],
                 link_masses=[3.761, 8.058, 2.846, 1.37, 1.3, 0.365],
                 torque_limit=[150.0, 150.0, 150.0, 28.0, 28.0, 28.0],
                 joint_range_deg=[[-360, 360]] * 6, damping=0.05, armature=0.1),
    # Franka Emika Panda: Franka's modified DH table (flange 0.107 m as the tool), link masses as in
    # Menagerie's panda model, torque limits 87 / 12 N·m, joint ranges from Franka's datasheet.
    "panda": dict(convention="modified",
                  dh=[DH(0.0, 0.333, 0.0), DH(0.0, 0.0, -90.0), DH(0.0, 0.316, 90.0), DH(0.0825, 0.0, 90.0),
                      DH(-0.0825, 0.384, -90.0), DH(0.0, 0.0, 90.0), DH(0.088, 0.0, 90.0)],
                  link_masses=[4.970684, 0.646926, 3.228604, 3.587895, 1.225946, 1.666555, 0.735522],
                  torque_limit=[87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0],
                  joint_range_deg=[[math.degrees(lo), math.degrees(hi)] for lo, hi in (  # datasheet, rad
                      (-2.8973, 2.8973), (-1.7628, 1.7628), (-2.8973, 2.8973), (-3.0718, -0.0698),
                      (-2.8973, 2.8973), (-0.0175, 3.7525), (-2.8973, 2.8973))],
                  damping=0.05, armature=0.1, tool=[0.0, 0.0, 0.107]),
    # KUKA LBR iiwa 14 R820: KUKA's standard DH table (a = 0; d1 = 0.36, d3 = 0.42, d5 = 0.4 and the
    # flange d7 = 0.126), link masses as in Menagerie's iiwa14 model, KUKA's torque ratings and joint
    # ranges; armature 0.1 as on the other industrial presets (Menagerie's iiwa14 gives none).
    "iiwa14": dict(convention="standard",
                   dh=[DH(0.0, 0.36, -90.0), DH(0.0, 0.0, 90.0), DH(0.0, 0.42, 90.0), DH(0.0, 0.0, -90.0),
                       DH(0.0, 0.4, -90.0), DH(0.0, 0.0, 90.0), DH(0.0, 0.126, 0.0)],
                   link_masses=[5.76, 6.35, 3.5, 3.5, 3.5, 1.8, 1.2],
                   torque_limit=[320.0, 320.0, 176.0, 176.0, 110.0, 40.0, 40.0],
                   joint_range_deg=[[-170, 170], [-120, 120], [-170, 170], [-120, 120], [-170, 170], [-120, 120],
                                    [-175, 175]],
                   damping=0.05, armature=0.1),
}
"""Named arms; a preset plus overrides is a preset with those fields replaced."""
for _p in PRESETS.values():
    _p["dh"] = tuple(_p["dh"])

_DEFAULTS = dict(convention="standard", damping=0.05, friction=0.0, armature=0.0, tool=[0.0, 0.0, 0.0])
"""What a field left out takes when the preset does not give it (a custom ``dh`` has no preset)."""


@dataclasses.dataclass(frozen=True)
class Arm:
    """A serial arm of n revolute joints and how the arms of a batch's trials may differ from it.

    ``None`` means "from the preset"; after construction every per-joint field is a tuple of n values.
    """

    preset: str | None = None
    convention: str | None = None
    dh: tuple[DH, ...] | None = None
    model: str | None = None  # an MJCF or URDF file of a serial hinge chain, in place of preset and dh
    site: str | None = None  # with model: the site (or body) that is the end effector
    link_masses: tuple[float, ...] | None = traced(None, physics=True)  # kg, one per link
    torque_limit: float | tuple[float, ...] | None = None  # N·m, |τ_j| ≤ limit_j
    joint_range_deg: tuple[tuple[float, ...], ...] | None = None  # [lo, hi] per joint
    joint_limits: bool | None = None  # enforce the ranges in the simulator; default: iff joint_range_deg is given
    damping: float | tuple[float, ...] | None = traced(None, physics=True)  # N·m·s/rad
    friction: float | tuple[float, ...] | None = None  # joint frictionloss, N·m
    armature: float | tuple[float, ...] | None = None  # rotor inertia, kg·m²
    tool: tuple[float, ...] | None = None  # the end effector in the last DH frame, m
    gravity: bool = False
    timestep: float = 0.002
    # Per-trial relative spread of link lengths (each DH row's a and d together) / masses: each
    # trial's arm gets x·(1 + u), u ~ U(−spread, spread). The controller is never told.
    link_length_spread: float = 0.0
    link_mass_spread: float = 0.0

    def __post_init__(self):
        set_ = lambda name, v: object.__setattr__(self, name, v)
        given_range = self.joint_range_deg is not None
        if self.model is not None:
            base, n = self._from_model()
        else:
            check(self.site is None, "site", "null without arm.model (a DH arm's end effector is its last frame)")
            preset = self.preset if self.preset is not None or self.dh is not None else "paper3"
            check(preset is None or preset in PRESETS, "preset", f"one of {list(PRESETS)}, got {preset!r}")
            set_("preset", preset)
            base = {**_DEFAULTS, **(PRESETS[preset] if preset else {})}
            if self.dh is None:
                set_("dh", base["dh"])
            check(isinstance(self.dh, (list, tuple)), "dh", "a list of rows {a, d, alpha_deg, offset_deg}")
            rows = tuple(_row(r, i) for i, r in enumerate(self.dh))
            lo, hi = N_JOINTS_RANGE
            check(lo <= len(rows) <= hi, "dh", f"{lo} to {hi} joint rows, got {len(rows)}")
            set_("dh", rows)
            n = len(rows)
            base.setdefault("joint_range_deg", [[-180.0, 180.0]] * n)
        for f in ("convention", "link_masses", "torque_limit", "joint_range_deg", "damping", "friction",
                  "armature", "tool"):
            if getattr(self, f) is None and f in base:
                set_(f, base[f])
            check(getattr(self, f) is not None or f == "convention", f, "a value (there is no preset to take it from)")
        if self.model is None:
            check(self.convention in CONVENTIONS, "convention",
                  f"one of {list(CONVENTIONS)}, got {self.convention!r}")
        set_("link_masses", _per_joint(self.link_masses, n, "link_masses", "masses > 0 kg", lambda v: v > 0,
                                       scalar=False))
        for name, what, ok in (("torque_limit", "limits > 0 N·m", lambda v: v > 0),
                               ("damping", "dampings ≥ 0 N·m·s/rad", lambda v: v >= 0),
                               ("friction", "frictions ≥ 0 N·m", lambda v: v >= 0),
                               ("armature", "armatures ≥ 0 kg·m²", lambda v: v >= 0)):
            set_(name, _per_joint(getattr(self, name), n, name, what, ok))
        ranges = self.joint_range_deg
        check(isinstance(ranges, (list, tuple)) and len(ranges) == n, "joint_range_deg",
              f"{n} [lo, hi] pairs, one per joint")
        out = []
        for i, r in enumerate(ranges):
            key = f"joint_range_deg[{i}]"
            check(isinstance(r, (list, tuple)) and len(r) == 2 and all(_finite(v) for v in r), key,
                  "a pair [lo, hi] of finite degrees")
            check(r[0] < r[1], key, f"lo < hi, got {list(r)}")
            out.append((float(r[0]), float(r[1])))
        set_("joint_range_deg", tuple(out))
        set_("joint_limits", given_range if self.joint_limits is None else self.joint_limits)
        check(isinstance(self.joint_limits, bool), "joint_limits", "true or false")
        tool = self.tool
        check(isinstance(tool, (list, tuple)) and len(tool) == 3 and all(_finite(v) for v in tool), "tool",
              "3 finite coordinates in m")
        set_("tool", tuple(float(v) for v in tool))
        check(isinstance(self.gravity, bool), "gravity", "true or false")
        check(_finite(self.timestep) and 0 < self.timestep <= 0.05, "timestep", "a timestep in (0, 0.05] s")
        set_("timestep", float(self.timestep))
        for name in ("link_length_spread", "link_mass_spread"):
            v = getattr(self, name)
            check(_finite(v) and 0 <= v < 1, name, "a relative spread in [0, 1)")
            set_(name, float(v))

    def _from_model(self) -> tuple[dict, int]:
        """The fields' values from the model file (``kmfdq.sim.model_file``, which imports MuJoCo, not JAX)."""
        check(isinstance(self.model, str) and self.model != "", "model", "a path to an MJCF or URDF file")
        for name in ("preset", "dh", "convention"):
            check(getattr(self, name) is None, name, "null with arm.model (the model file gives the arm)")
        check(isinstance(self.site, str) and self.site != "", "site",
              "the name of the model's site (or body) that is the end effector (required with arm.model)")
        from kmfdq.sim import model_file

        info = model_file.read(self.model, self.site)
        base = {k: v for k, v in _DEFAULTS.items() if k != "convention"}
        base.update(link_masses=info.link_masses, joint_range_deg=info.joint_range_deg,
                    damping=info.damping, friction=info.friction, armature=info.armature)
        missing = [why for lim, why in zip(info.torque_limit, info.why) if lim is None]
        if not missing:
            base["torque_limit"] = info.torque_limit
        elif self.torque_limit is None:
            raise ConfigError(f"model: {missing[0]}; give arm.torque_limit")
        return base, len(info.joints)

    @property
    def n(self) -> int:
        """The number of joints."""
        return len(self.dh) if self.dh is not None else len(self.link_masses)

    @property
    def range_rad(self) -> np.ndarray:
        """Joint ranges (n, 2) in radians."""
        return np.deg2rad(np.asarray(self.joint_range_deg, np.float64))


def _row(r, i: int) -> DH:
    """Row i of a DH table from a DH or a mapping, errors named dh[i].<key>."""
    if isinstance(r, DH):
        return r
    check(isinstance(r, dict), f"dh[{i}]", "a mapping {a, d, alpha_deg, offset_deg}")
    names = [f.name for f in dataclasses.fields(DH)]
    for k in r:
        check(k in names, f"dh[{i}].{k}", f"no such key; expected one of {names}")
    for k in names[:3]:
        check(k in r, f"dh[{i}].{k}", "a value (missing)")
    try:
        return DH(**r)
    except ConfigError as e:
        raise ConfigError(f"dh[{i}].{e}") from None


def _per_joint(value, n: int, key: str, what: str, ok, scalar: bool = True) -> tuple[float, ...]:
    """A number (when ``scalar``) or a list of n numbers, each finite and ``ok``, as a tuple of n floats."""
    if scalar and _finite(value):
        value = [value] * n
    expected = f"{'a number or ' if scalar else ''}a list of {n} {what} (one per joint)"
    check(isinstance(value, (list, tuple)) and len(value) == n, key, f"{expected}, got {value!r}")
    check(all(_finite(v) and ok(v) for v in value), key, f"{expected}, got {list(value)}")
    return tuple(float(v) for v in value)


def _quat_rx(angle: float) -> np.ndarray:
    return np.array([math.cos(angle / 2), math.sin(angle / 2), 0.0, 0.0])


def _quat_rz(angle: float) -> np.ndarray:
    return np.array([math.cos(angle / 2), 0.0, 0.0, math.sin(angle / 2)])


def _qmul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    pw, pv, qw, qv = p[0], p[1:], q[0], q[1:]
    return np.concatenate([[pw * qw - pv @ qv], pw * qv + qw * pv + np.cross(pv, qv)])


def _rx_matrix(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def geometry(arm: Arm) -> dict:
    """Where MuJoCo's bodies sit, before per-trial scaling (numpy, float64).

    Body i (i = 1..n) carries joint i about its own z axis and is at the joint's zero when q_i = 0.
    ``row`` (n, 3) is each DH row's translation (a trial's factor for that row scales it): standard
    DH, row i goes from body i's origin to DH frame i's (body i+1's, or the end effector's);
    modified DH, row i places body i in body i-1 (row 1: in the world). ``body_quat`` (n, 4) is each
    body's fixed rotation in its parent, ``site_quat`` (4,) / ``tool`` (3,) the end effector's
    rotation and tool offset in body n.
    """
    if arm.model is not None:
        raise ValueError(f"{arm.model}: an arm from a model file has no DH geometry")
    a = np.array([r.a for r in arm.dh])
    d = np.array([r.d for r in arm.dh])
    alpha = [math.radians(r.alpha_deg) for r in arm.dh]
    offset = [math.radians(r.offset_deg) for r in arm.dh]
    n = arm.n
    if arm.convention == "standard":
        # body i = frame i-1 · Rz(θ_i); inside it Tz(d_i)·Tx(a_i) reaches frame i's origin, Rx(α_i) its axes.
        quats = [_quat_rz(offset[0])] + [_qmul(_quat_rx(alpha[i - 1]), _quat_rz(offset[i])) for i in range(1, n)]
        row = np.stack([a, np.zeros(n), d], axis=-1)
        site_rot, site_quat = _rx_matrix(alpha[-1]), _quat_rx(alpha[-1])
    else:
        # body i = frame i = frame i-1 · Rx(α_i)·Tx(a_i)·Tz(d_i)·Rz(θ_i): every row places its own body.
        quats = [_qmul(_quat_rx(alpha[i]), _quat_rz(offset[i])) for i in range(n)]
        row = np.stack([a, -d * np.sin(alpha), d * np.cos(alpha)], axis=-1)
        site_rot, site_quat = np.eye(3), np.array([1.0, 0.0, 0.0, 0.0])
    return dict(modified=arm.convention == "modified", row=row, body_quat=np.stack(quats), site_quat=site_quat,
                tool=site_rot @ np.asarray(arm.tool))


def scaled(arm: Arm, link_scale) -> Arm:
    """The arm with each DH row's lengths a and d multiplied by its factor (n,): a trial's actual arm."""
    if arm.model is not None:
        raise ValueError(f"{arm.model}: an arm from a model file has no DH rows to scale")
    rows = tuple(dataclasses.replace(r, a=r.a * float(s), d=r.d * float(s)) for r, s in zip(arm.dh, link_scale))
    return dataclasses.replace(arm, dh=rows)


def link_fields(arm: Arm, link_scale, link_masses, xp=np) -> dict:
    """MuJoCo model fields of the arm with per-row length factors and link masses (..., n): one source
    for the MJCF and for batched instances (numpy or jax.numpy as ``xp``).

    Returns body_pos (..., n+1, 3), body_ipos, body_iquat (..., n+1, 4), body_mass, body_subtreemass
    (..., n+1), body_inertia (..., n+1, 3) (body 0 is the world) and site_pos (..., 1, 3). Link i is a
    solid cylinder of radius LINK_RADIUS from its joint to the next joint (the last: to the end
    effector), its centre of mass at the middle, its principal x axis along it; a shorter link than
its diameter (modified DH puts some joints at one point) weighs in as that short a cylinder.
    """
    if arm.model is not None:  # a model file's arm: its own bodies, scaled (``kmfdq.sim.model_file``)
        from kmfdq.sim import model_file

        return model_file.link_fields(model_file.chain(arm), link_scale, link_masses, xp)
    g = geometry(arm)
    scale = xp.asarray(link_scale)
    masses = xp.asarray(link_masses)
    dtype = scale.dtype
    rows = scale[..., None] * xp.asarray(g["row"], dtype)  # (..., n, 3)
    lead = rows.shape[:-2]
    zero3 = xp.zeros(lead + (1, 3), dtype)
    chain = xp.concatenate([zero3, rows], axis=-2)  # (..., n+1, 3) origins in turn; modified DH: one later
    if g["modified"]:
        body_pos, end = chain[..., 1:, :], zero3[..., 0, :]
    else:
        body_pos, end = chain[..., :-1, :], rows[..., -1, :]
    site = end + xp.asarray(g["tool"], dtype)
    body_pos = xp.concatenate([zero3, body_pos], axis=-2)  # the world, then bodies 1..n
    link = xp.concatenate([body_pos[..., 2:, :], site[..., None, :]], axis=-2)  # (..., n, 3) each to the next
    length2 = xp.sum(link * link, axis=-1)
    some = length2 > 0  # a link of length 0 (joints at one point): its root never taken (finite gradients)
    safe = xp.where(some, xp.sqrt(xp.where(some, length2, 1.0)), 1.0)[..., None]  # (divided by a select, as before)
    x_axis = xp.asarray([1.0, 0.0, 0.0], dtype)
    u = xp.where(some[..., None], link / safe, x_axis)
    # principal frame: the shortest rotation taking x to u (π about z when u = −x)
    w = 1 + u[..., 0]
    q = xp.stack([w, xp.zeros_like(w), -u[..., 2], u[..., 1]], axis=-1)
    q2 = xp.sum(q * q, axis=-1)[..., None]
    turn = q2 > 1e-12  # the norm > 1e-6; its square root taken only there, so that gradients stay finite
    flip = xp.asarray([0.0, 0.0, 0.0, 1.0], dtype)
    iquat = xp.where(turn, q / xp.where(turn, xp.sqrt(xp.where(turn, q2, 1.0)), 1.0), flip)
    ident = xp.broadcast_to(xp.asarray([1.0, 0.0, 0.0, 0.0], dtype), lead + (1, 4))
    zero1 = xp.zeros(lead + (1,), dtype)
    r2 = LINK_RADIUS**2
    i_axial = masses * r2 / 2
    i_transverse = masses * (3 * r2 + xp.maximum(length2, 4 * r2)) / 12  # a link at least as long as wide
    inertia = xp.stack([i_axial, i_transverse, i_transverse], axis=-1)
    tail = xp.cumsum(masses[..., ::-1], axis=-1)[..., ::-1]  # mass of links i..n
    return dict(
        body_pos=body_pos,
        body_ipos=xp.concatenate([zero3, link / 2], axis=-2),
        body_iquat=xp.concatenate([ident, iquat], axis=-2),
        body_mass=xp.concatenate([zero1, masses], axis=-1),
        body_subtreemass=xp.concatenate([tail[..., :1], tail], axis=-1),
        body_inertia=xp.concatenate([zero3, inertia], axis=-2),
        site_pos=site[..., None, :],
    )

