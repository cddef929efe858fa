"""A serial arm from a MuJoCo model file (MJCF or URDF): read with MuJoCo, returned as plain numpy data.

``arm: {model: robot.xml, site: ee}`` (``kmfdq.sim.arm.Arm``) reads the file here, once per file
version (:func:`read`): the hinge chain, its joints' ranges, damping, armature and friction, each link's
mass and each joint's torque limit, and where per-trial factors act (:class:`Chain`). No JAX: a config
with a model loads and fails before any JAX work. :func:`compiled` then builds the MuJoCo model the
simulator runs (``kmfdq.sim.mjx_arm.build``): the file as written, with

* its actuators replaced by one torque motor per joint (ctrl = torque, |ctrl| ≤ the arm's limit);
* contacts, equality constraints and sensors off, the arm's gravity, time step and Euler integration;
* only the end effector's site ("ee", or a site added at the named body's origin), so it is site 0;
* mesh and texture files that are missing left out (their geoms too), with a notice.

Link i is the bodies whose nearest jointed ancestor (themselves included) carries joint i. A trial's
factor on link i scales the positions of the bodies that link i carries (body i+1 among them) and of
the end effector when link i carries it, and the centres of mass of link i's bodies; a mass factor
scales link i's bodies' masses and inertias together (:func:`link_fields`).
"""

from __future__ import annotations

import functools
import os
import warnings
from pathlib import Path
from typing import NamedTuple

import numpy as np

from kmfdq.errors import ConfigError, Notice

__all__ = ["Info", "Chain", "read", "compiled", "chain", "link_fields", "digest", "ModelNotice", "EE_SITE"]

EE_SITE = "ee"
N_HINGES = (2, 12)


class ModelNotice(Notice):
    """What loading a model file changed: missing meshes left out, servos replaced by torque motors."""


class Info(NamedTuple):
    """What an arm's fields take from its model file (per joint, in the file's joint order)."""

    joints: tuple[str, ...]
    link_masses: tuple[float, ...]  # kg, the sum over each link's bodies
    torque_limit: tuple[float | None, ...]  # N·m; None: no force range to read (``why`` says so)
    why: tuple[str, ...]
    joint_range_deg: tuple[tuple[float, float], ...]  # [-180, 180] for an unlimited joint
    damping: tuple[float, ...]
    armature: tuple[float, ...]
    friction: tuple[float, ...]
    notices: tuple[str, ...]  # what the loader changed, one line each


class Chain(NamedTuple):
    """The compiled arm's numbers that per-trial factors act on (numpy, float64) and where they act.

    Factor index 0 is 1 (bodies before the first joint), index i the factor of link i (1..n).
    """

    body_pos: np.ndarray  # (nbody, 3)
    body_ipos: np.ndarray
    body_iquat: np.ndarray  # (nbody, 4)
    body_mass: np.ndarray  # (nbody,)
    body_inertia: np.ndarray  # (nbody, 3)
    site_pos: np.ndarray  # (3,) the end effector's position in its body, the file's part (scaled)
    tool: np.ndarray  # (3,) the arm's tool in that body (not scaled)
    pos_link: np.ndarray  # (nbody,) int: the factor on body_pos (the parent's link)
    own_link: np.ndarray  # (nbody,) int: the factor on body_ipos and the mass factor (the body's link)
    site_link: int  # the factor on site_pos
    subtree: np.ndarray  # (nbody, nbody): 1 where body k is in body j's subtree
    link_masses: np.ndarray  # (n,) the compiled model's link masses
    joint_body: np.ndarray  # (n,) int: the body of each joint
    joint_axis: np.ndarray  # (n, 3) in that body
    joint_pos: np.ndarray  # (n, 3) in that body


def _fail(problem: str):
    raise ConfigError(f"model: {problem}")


def _one_line(e: Exception) -> str:
    return " ".join(str(e).split()).removeprefix("Error: ")


def digest(path: str) -> str:
    """A hash of the model file's bytes (what names its compiled programs beside its path)."""
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def _stamp(path: str) -> tuple:
    p = Path(path)
    if not p.is_file():
        _fail(f"no such file {path}" if not p.exists() else f"{path} is not a file")
    st = p.stat()
    return str(p.resolve()), st.st_mtime_ns, st.st_size


def _missing_files(spec, mujoco) -> tuple[list, list]:
    """The meshes and textures whose files are not on disk."""
    root = Path(spec.modelfiledir or ".")

    def where(sub: str, file: str) -> Path:
        name = os.path.basename(file) if spec.strippath else file
        return root / (sub or "") / name

    meshes = [m for m in spec.meshes if m.file and not where(spec.meshdir, m.file).is_file()]
    textures = [t for t in spec.textures if t.file and not where(spec.texturedir, t.file).is_file()]
    return meshes, textures


@functools.lru_cache(maxsize=32)
def _spec_of(stamp: tuple, site: str):
    """The file's spec, ready to compile: missing files out, sensors, keyframes and other sites out,
    the end effector as the one site; and the notices (a fresh copy per call: specs are mutable)."""
    import mujoco

    path = stamp[0]
    try:
        spec = mujoco.MjSpec.from_file(path)
    except Exception as e:  # noqa: BLE001 - MuJoCo's parse errors are ValueErrors of many texts
        _fail(f"{path} cannot be read: {_one_line(e)}")
    notices = []
    meshes, textures = _missing_files(spec, mujoco)
    if meshes or textures:
        gone = {m.name for m in meshes}
        for g in list(spec.geoms):
            if g.type == mujoco.mjtGeom.mjGEOM_MESH and g.meshname in gone:
                spec.delete(g)
        for m in meshes:
            spec.delete(m)
        names = {t.name for t in textures}
        for mat in spec.materials:
            mat.textures = ["" if t in names else t for t in mat.textures]
        for t in textures:
            spec.delete(t)
        first = (meshes or textures)[0].file
        notices.append(f"{len(meshes)} mesh and {len(textures)} texture files of {path} not found "
                       f"(e.g. {first}): loaded without them")
    for el in list(spec.sensors) + list(spec.keys):
        spec.delete(el)
    sites = {s.name: s for s in spec.sites}
    if site in sites:
        for s in spec.sites:
            if s.name != site:
                spec.delete(s)
    else:
        body = spec.body(site) if site else None
        if body is None:
            _fail(f"{path} has no site or body named {site!r} (the end effector)")
        for s in list(spec.sites):
            spec.delete(s)
        body.add_site(name=EE_SITE, pos=[0, 0, 0], quat=[1, 0, 0, 0])
    return spec, tuple(notices)


def _compile(spec, path: str):
    try:
        return spec.compile()
    except Exception as e:  # noqa: BLE001
        _fail(f"{path} does not compile: {_one_line(e)}")


@functools.lru_cache(maxsize=32)
def _read(stamp: tuple, site: str) -> tuple[Info, object]:
    import mujoco

    spec, notices = _spec_of(stamp, site)
    path = stamp[0]
    m = _compile(spec.copy() if hasattr(spec, "copy") else spec, path)
    name = lambda obj, i: mujoco.mj_id2name(m, obj, i) or f"#{i}"  # noqa: E731
    jnt_name = lambda j: name(mujoco.mjtObj.mjOBJ_JOINT, j)  # noqa: E731
    body_name = lambda b: name(mujoco.mjtObj.mjOBJ_BODY, b)  # noqa: E731

    def act_name(a: int) -> str:
        own = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, a)
        if own:
            return repr(own)
        on = int(m.actuator_trnid[a, 0])
        return f"#{a}" + (f" (on {jnt_name(on)!r})" if int(m.actuator_trntype[a]) == int(mujoco.mjtTrn.mjTRN_JOINT)
                          and 0 <= on < m.njnt else "")
    kinds = {int(mujoco.mjtJoint.mjJNT_FREE): "free", int(mujoco.mjtJoint.mjJNT_BALL): "ball",
             int(mujoco.mjtJoint.mjJNT_SLIDE): "slide"}
    for j in range(m.njnt):
        if int(m.jnt_type[j]) in kinds:
            _fail(f"joint {jnt_name(j)!r} is a {kinds[int(m.jnt_type[j])]} joint: expected a serial chain of "
                  "hinge joints only")
    lo, hi = N_HINGES
    if not lo <= m.njnt <= hi:
        _fail(f"{m.njnt} hinge joints: expected {lo} to {hi} in a serial chain")
    if m.ntendon or m.neq:
        _fail(f"{'tendons' if m.ntendon else 'equality constraints'}: expected a serial chain of hinge joints "
              "without them")
    joint_body = m.jnt_bodyid.copy()
    for b in np.unique(joint_body):
        if np.sum(joint_body == b) > 1:
            _fail(f"body {body_name(b)!r} has {np.sum(joint_body == b)} joints: expected one hinge per body")
    # link of each body: the index (1..n) of its nearest jointed ancestor, itself included; 0 for none
    link_of_body = {int(b): i + 1 for i, b in enumerate(joint_body)}
    own = np.zeros(m.nbody, int)
    for b in range(1, m.nbody):  # parents come first
        own[b] = link_of_body.get(b, own[m.body_parentid[b]])
    for i, b in enumerate(joint_body):
        want = i  # the joint before it: 0 for the first
        got = own[m.body_parentid[b]]
        if got != want:
            follows = f"follows joint {jnt_name(got - 1)!r}" if got else "has no joint before it"
            expected = f"joint {jnt_name(want - 1)!r}" if want else "no joint"
            _fail(f"not a serial chain: body {body_name(b)!r} (joint {jnt_name(i)!r}) {follows}, expected "
                  f"{expected} before it (a branch, or joints out of order)")
    n = m.njnt
    site_body = int(m.site_bodyid[0])
    if own[site_body] != n:
        _fail(f"the end effector {site!r} is on body {body_name(site_body)!r}, not on the last link "
              f"(carried by joint {jnt_name(n - 1)!r})")
    masses = np.array([m.body_mass[own == i + 1].sum() for i in range(n)])
    ranges = []
    for j in range(n):
        limited = bool(m.jnt_limited[j])
        ranges.append(tuple(float(v) for v in np.rad2deg(m.jnt_range[j])) if limited else (-180.0, 180.0))
    limits, why, servos = [], [], []
    for j in range(n):
        acts = [a for a in range(m.nu) if int(m.actuator_trntype[a]) == int(mujoco.mjtTrn.mjTRN_JOINT)
                and int(m.actuator_trnid[a, 0]) == j]
        lim, reason = None, f"joint {jnt_name(j)!r} has no actuator with a force or control range"
        if m.jnt_actfrclimited[j]:
            lim = _symmetric(m.jnt_actfrcrange[j])
        for a in acts:
            motor = (int(m.actuator_gaintype[a]) == int(mujoco.mjtGain.mjGAIN_FIXED)
                     and int(m.actuator_biastype[a]) == int(mujoco.mjtBias.mjBIAS_NONE)
                     and int(m.actuator_dyntype[a]) == int(mujoco.mjtDyn.mjDYN_NONE))
            if not motor:
                servos.append(act_name(a))
            gear = abs(float(m.actuator_gear[a, 0]))
            if lim is None and m.actuator_forcelimited[a]:
                lim = gear * _symmetric(m.actuator_forcerange[a])
            elif lim is None and motor and m.actuator_ctrllimited[a]:
                lim = gear * abs(float(m.actuator_gainprm[a, 0])) * _symmetric(m.actuator_ctrlrange[a])
            if lim is None and acts:
                reason = (f"joint {jnt_name(j)!r}: its actuator {act_name(a)} has no "
                          "force range (forcerange) to take a torque limit from")
        if lim is not None and not lim > 0:
            lim, reason = None, f"joint {jnt_name(j)!r}: its force range does not include 0 on both sides"
        limits.append(lim)
        why.append(reason)
    others = [act_name(a) for a in range(m.nu)
              if not (int(m.actuator_trntype[a]) == int(mujoco.mjtTrn.mjTRN_JOINT) and m.actuator_trnid[a, 0] < n)]
    if servos:
        notices = notices + (f"actuators {', '.join(servos)} of {path} are not torque motors: replaced by torque "
                             "motors with their force ranges",)
    if others:
        notices = notices + (f"actuators {', '.join(others)} of {path} act on no joint: left out",)
    info = Info(tuple(jnt_name(j) for j in range(n)), tuple(float(v) for v in masses), tuple(limits), tuple(why),
                tuple(ranges), tuple(float(v) for v in m.dof_damping), tuple(float(v) for v in m.dof_armature),
                tuple(float(v) for v in m.dof_frictionloss), notices)
    return info, own


def _symmetric(r) -> float:
    """The torque limit of a range [lo, hi]: the smaller side."""
    return float(min(-r[0], r[1]))


def read(path: str, site: str | None) -> Info:
    """The arm's numbers in the model file at ``path`` with the end effector ``site`` (a site's or a body's
    name); a file that cannot be read or is not a serial hinge chain is a one-line ConfigError on ``model``.
    The loader's notices are warned (:class:`ModelNotice`) once per file."""
    if not isinstance(path, str) or not path:
        _fail(f"a path to an MJCF or URDF file, got {path!r}")
    info, _ = _read(_stamp(path), site or "")
    for line in info.notices:
        warnings.warn(f"arm.model: {line}", ModelNotice, stacklevel=3)
    return info


def _site_tool(site_quat, tool) -> np.ndarray:
    """The tool (in the end effector's frame) in the site's body."""
    w, x, y, z = site_quat
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    return r @ np.asarray(tool, np.float64)


@functools.lru_cache(maxsize=32)
def _compiled(arm) -> tuple[object, Chain]:
    import mujoco

    stamp = _stamp(arm.model)
    spec, _ = _spec_of(stamp, arm.site or "")
    spec = spec.copy() if hasattr(spec, "copy") else spec
    info, own = _read(stamp, arm.site or "")
    n = arm.n
    for a in list(spec.actuators):
        spec.delete(a)
    degree = bool(spec.compiler.degree)
    joints = [spec.joint(name) for name in info.joints]
    for j, joint in enumerate(joints):
        lo, hi = arm.joint_range_deg[j]
        joint.range = [lo, hi] if degree else np.deg2rad([lo, hi])
        joint.limited = mujoco.mjtLimited.mjLIMITED_TRUE if arm.joint_limits else mujoco.mjtLimited.mjLIMITED_FALSE
        if np.ndim(joint.damping):  # (MuJoCo 4: the linear coefficient first)
            damping = np.array(joint.damping, np.float64)
            damping[0] = arm.damping[j]
            joint.damping = damping
        else:
            joint.damping = arm.damping[j]
        joint.armature = arm.armature[j]
        joint.frictionloss = arm.friction[j]
        lim = arm.torque_limit[j]
        spec.add_actuator(name=f"motor{j + 1}", target=info.joints[j], trntype=mujoco.mjtTrn.mjTRN_JOINT,
                          gaintype=mujoco.mjtGain.mjGAIN_FIXED, biastype=mujoco.mjtBias.mjBIAS_NONE,
                          dyntype=mujoco.mjtDyn.mjDYN_NONE, gainprm=[1] + [0] * 9, biasprm=[0] * 10,
                          gear=[1, 0, 0, 0, 0, 0], ctrllimited=mujoco.mjtLimited.mjLIMITED_TRUE,
                          ctrlrange=[-lim, lim], forcelimited=mujoco.mjtLimited.mjLIMITED_FALSE,
                          actlimited=mujoco.mjtLimited.mjLIMITED_FALSE)
    opt = spec.option
    opt.timestep = arm.timestep
    opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    opt.gravity = [0, 0, -9.81] if arm.gravity else [0, 0, 0]
    flags = mujoco.mjtDisableBit
    off = int(flags.mjDSBL_CONTACT) | int(flags.mjDSBL_EQUALITY)
    if not any(v > 0 for v in arm.friction):
        off |= int(flags.mjDSBL_FRICTIONLOSS)
    if not arm.joint_limits:
        off |= int(flags.mjDSBL_LIMIT)
    keep = int(flags.mjDSBL_CONTACT) | int(flags.mjDSBL_EQUALITY) | int(flags.mjDSBL_FRICTIONLOSS) | int(
        flags.mjDSBL_LIMIT)
    opt.disableflags = (int(opt.disableflags) & ~keep) | off
    m = _compile(spec, stamp[0])
    # the arm's link masses (the file's unless overridden): each link's bodies by one factor
    factor = np.concatenate([[1.0], np.asarray(arm.link_masses) / np.asarray(info.link_masses)])[own]
    m.body_mass[:] = m.body_mass * factor
    m.body_inertia[:] = m.body_inertia * factor[:, None]
    subtree = np.zeros((m.nbody, m.nbody))
    for b in range(m.nbody):
        a = b
        while True:
            subtree[a, b] = 1.0
            if a == 0:
                break
            a = int(m.body_parentid[a])
    m.body_subtreemass[:] = subtree @ m.body_mass
    file_site = m.site_pos[0].copy()
    tool = _site_tool(m.site_quat[0], arm.tool)
    m.site_pos[0] = file_site + tool
    mujoco.mj_setConst(m, mujoco.MjData(m))  # the constraints' scales of the arm's masses
    pos_link = np.concatenate([[0], own[m.body_parentid[1:]]])
    chain_ = Chain(m.body_pos.copy(), m.body_ipos.copy(), m.body_iquat.copy(), m.body_mass.copy(),
                   m.body_inertia.copy(), file_site, tool, pos_link, own.copy(), int(own[m.site_bodyid[0]]),
                   subtree, np.array([m.body_mass[own == i + 1].sum() for i in range(n)]), m.jnt_bodyid.copy(),
                   m.jnt_axis.copy(), m.jnt_pos.copy())
    return m, chain_


def compiled(arm):
    """The MuJoCo model (``mujoco.MjModel``, a fresh copy) of an arm read from a model file."""
    import copy

    return copy.copy(_compiled(arm)[0])


def chain(arm) -> Chain:
    """Where an arm read from a model file takes per-trial factors (see the module's docstring)."""
    return _compiled(arm)[1]


def link_fields(c: Chain, link_scale, link_masses, xp=np) -> dict:
    """The model fields (``kmfdq.sim.arm.link_fields``' keys) of a loaded arm with per-link length factors
    and link masses (..., n), numpy or jax.numpy as ``xp``."""
    scale = xp.asarray(link_scale)
    dtype = scale.dtype
    lead = scale.shape[:-1]
    one = xp.ones(lead + (1,), dtype)
    s = xp.concatenate([one, scale], axis=-1)  # (..., n+1), factor 0 is 1
    mass = xp.concatenate([one, xp.asarray(link_masses, dtype) / xp.asarray(c.link_masses, dtype)], axis=-1)
    const = lambda v: xp.asarray(v, dtype)  # noqa: E731
    body_mass = const(c.body_mass) * mass[..., c.own_link]
    return dict(
        body_pos=const(c.body_pos) * s[..., c.pos_link][..., None],
        body_ipos=const(c.body_ipos) * s[..., c.own_link][..., None],
        body_iquat=xp.broadcast_to(const(c.body_iquat), lead + c.body_iquat.shape),
        body_mass=body_mass,
        body_subtreemass=body_mass @ const(c.subtree).T,
        body_inertia=const(c.body_inertia) * mass[..., c.own_link][..., None],
        site_pos=(const(c.site_pos) * s[..., c.site_link][..., None] + const(c.tool))[..., None, :],
    )
