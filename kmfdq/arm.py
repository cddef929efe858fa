"""The 3-link arm of the paper's Tables 1-2 as MJCF, on MJX: build, batch instances, reset, observe, FK.

Kinematics are standard DH (Corke): theta_i = q_i, d_i = 0, a_i = link length,
alpha = (0, +pi/2, 0), base at identity, end effector at DH frame 3, so
R_ee = Rz(q1 + q2) Rx(pi/2) Rz(q3).  MuJoCo body i sits at DH frame i-1 (its hinge is
that frame's z axis) and the "ee" site sits at DH frame 3, so the site pose is the DH
end-effector pose.  All functions are single-instance; batch with ``jax.vmap``.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from kmfdq import dq, quat

__all__ = [
    "ALPHA",
    "LINK_RADIUS",
    "INSTANCE_FIELDS",
    "ArmParams",
    "link_fields",
    "mjcf",
    "build",
    "instances",
    "reset",
    "observe",
    "fk",
    "dh_fk",
    "dh_fk_matrix",
]

ALPHA = (0.0, math.pi / 2, 0.0)
"""DH twist angles alpha_i of the three joints (recovered from Table 2)."""

LINK_RADIUS = 0.025
"""Capsule radius of every link (m); it enters the links' inertia about their own axis."""

INSTANCE_FIELDS = ("body_pos", "body_ipos", "body_mass", "body_subtreemass", "body_inertia", "site_pos")
"""Model array fields that differ between arms of different link lengths/masses (see ``instances``)."""

EE_SITE = "ee"


@dataclasses.dataclass(frozen=True)
class ArmParams:
    """Physical parameters of the arm (Table 1); hashable, so usable as a jit static argument."""

    link_lengths: tuple[float, float, float] = (0.5, 0.5, 0.5)
    link_masses: tuple[float, float, float] = (1.0, 1.0, 1.0)
    damping: float = 0.05
    torque_limit: float = 10.0
    gravity: bool = False
    timestep: float = 0.002

    def __post_init__(self):
        for name in ("link_lengths", "link_masses"):
            value = getattr(self, name)
            try:
                value = tuple(float(v) for v in value)
            except TypeError as e:
                raise ValueError(f"ArmParams.{name} must be a sequence of 3 numbers, got {value!r}") from e
            if len(value) != 3:
                raise ValueError(f"ArmParams.{name} must have 3 entries (one per link), got {len(value)}")
            if not all(math.isfinite(v) and v > 0 for v in value):
                raise ValueError(f"ArmParams.{name} must be finite and > 0, got {value}")
            object.__setattr__(self, name, value)
        for name, lower_ok in (("damping", True), ("torque_limit", False), ("timestep", False)):
            value = float(getattr(self, name))
            if not math.isfinite(value) or value < 0 or (value == 0 and not lower_ok):
                bound = ">= 0" if lower_ok else "> 0"
                raise ValueError(f"ArmParams.{name} must be finite and {bound}, got {value}")
            object.__setattr__(self, name, value)
        if not isinstance(self.gravity, (bool, np.bool_)):
            raise ValueError(f"ArmParams.gravity must be a bool, got {self.gravity!r}")
        object.__setattr__(self, "gravity", bool(self.gravity))


def link_fields(link_lengths, link_masses, xp=jnp) -> dict:
    """MuJoCo model fields set by link lengths (...,3) and masses (...,3): the one source for mjcf() and instances().

    Returns body_pos (...,4,3), body_ipos (...,4,3), body_mass (...,4), body_subtreemass (...,4),
    body_inertia (...,4,3) (body 0 is the world) and site_pos (...,1,3).  Each link is a solid
    cylinder of radius LINK_RADIUS along its body x axis from the joint to the next joint.
    """
    lengths = xp.asarray(link_lengths)
    masses = xp.asarray(link_masses)
    zeros = xp.zeros_like(lengths[..., :1])
    on_x = lambda v: xp.stack([v, xp.zeros_like(v), xp.zeros_like(v)], axis=-1)  # (...,k) -> (...,k,3)
    # body i (i = 1..3) sits at DH frame i-1: origin of body 1 at the base, body i+1 at a_i along body i's x.
    body_pos = on_x(xp.concatenate([zeros, zeros, lengths[..., :2]], axis=-1))
    body_ipos = on_x(xp.concatenate([zeros, lengths / 2], axis=-1))
    body_mass = xp.concatenate([zeros, masses], axis=-1)
    tail = xp.cumsum(masses[..., ::-1], axis=-1)[..., ::-1]  # mass of links i..3
    body_subtreemass = xp.concatenate([tail[..., :1], tail], axis=-1)
    r2 = LINK_RADIUS**2
    i_axial = masses * r2 / 2
    i_transverse = masses * (3 * r2 + lengths**2) / 12
    inertia = xp.stack([i_axial, i_transverse, i_transverse], axis=-1)
    body_inertia = xp.concatenate([xp.zeros_like(inertia[..., :1, :]), inertia], axis=-2)
    site_pos = on_x(lengths[..., 2:])
    return dict(
        body_pos=body_pos,
        body_ipos=body_ipos,
        body_mass=body_mass,
        body_subtreemass=body_subtreemass,
        body_inertia=body_inertia,
        site_pos=site_pos,
    )


def _rx_quat(angle: float) -> tuple[float, float, float, float]:
    return (math.cos(angle / 2), math.sin(angle / 2), 0.0, 0.0)


def _fmt(values) -> str:
    return " ".join(repr(float(v)) for v in np.ravel(values))


def mjcf(params: ArmParams = ArmParams()) -> str:
    """MJCF of the arm: hinge joints with torque motors, explicit-inertia capsule links, an "ee" site at DH frame 3."""
    f = link_fields(np.asarray(params.link_lengths, np.float64), np.asarray(params.link_masses, np.float64), xp=np)
    gravity = "0 0 -9.81" if params.gravity else "0 0 0"
    lim = params.torque_limit
    lines = [
        '<mujoco model="kmfdq_arm3">',
        '  <compiler angle="radian" autolimits="false" inertiafromgeom="false"/>',
        f'  <option timestep="{params.timestep!r}" integrator="Euler" gravity="{gravity}">',
        '    <flag contact="disable" frictionloss="disable" limit="disable" equality="disable"/>',
        "  </option>",
        '  <default><geom contype="0" conaffinity="0"/></default>',
        "  <worldbody>",
    ]
    indent = "    "
    for i in range(3):
        quat_parent = _rx_quat(ALPHA[i - 1]) if i > 0 else (1.0, 0.0, 0.0, 0.0)
        length = params.link_lengths[i]
        lines += [
            f'{indent}<body name="link{i + 1}" pos="{_fmt(f["body_pos"][i + 1])}" quat="{_fmt(quat_parent)}">',
            f'{indent}  <joint name="joint{i + 1}" type="hinge" axis="0 0 1" damping="{params.damping!r}"/>',
            f'{indent}  <inertial pos="{_fmt(f["body_ipos"][i + 1])}" mass="{float(f["body_mass"][i + 1])!r}"'
            f' diaginertia="{_fmt(f["body_inertia"][i + 1])}"/>',
            f'{indent}  <geom name="link{i + 1}" type="capsule" fromto="0 0 0 {length!r} 0 0"'
            f' size="{LINK_RADIUS!r}"/>',
        ]
        indent += "  "
    lines.append(
        f'{indent}<site name="{EE_SITE}" pos="{_fmt(f["site_pos"][0])}" quat="{_fmt(_rx_quat(ALPHA[2]))}"'
        ' size="0.02"/>'
    )
    for _ in range(3):
        indent = indent[:-2]
        lines.append(f"{indent}</body>")
    lines += [
        "  </worldbody>",
        "  <actuator>",
        *(
            f'    <motor name="motor{i + 1}" joint="joint{i + 1}" gear="1" ctrllimited="true"'
            f' ctrlrange="{-lim!r} {lim!r}"/>'
            for i in range(3)
        ),
        "  </actuator>",
        "</mujoco>",
    ]
    return "\n".join(lines) + "\n"


def _cast_floats(tree, dtype):
    """Casts every floating jax array leaf of tree to dtype (strong-typed), leaving other leaves alone."""

    def cast(x):
        if isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jnp.floating):
            return jnp.asarray(x, dtype=dtype)
        return x

    return jax.tree_util.tree_map(cast, tree)


def build(params: ArmParams = ArmParams(), dtype=None) -> tuple[mujoco.MjModel, mjx.Model]:
    """Compiles mjcf(params) with MuJoCo and puts it on MJX, floats cast to dtype (default: JAX's float, float32)."""
    mj_model = mujoco.MjModel.from_xml_string(mjcf(params))
    dtype = jax.dtypes.canonicalize_dtype(jnp.float64 if dtype is None else dtype)
    mjx_model = _cast_floats(mjx.put_model(mj_model), dtype)
    return mj_model, mjx_model


def instances(model: mjx.Model, link_lengths, link_masses) -> tuple[mjx.Model, mjx.Model]:
    """Batched model for B arms (link_lengths, link_masses (B,3)) plus its vmap in_axes; only INSTANCE_FIELDS vary.

    The base model's other fields (joint axes, damping, actuators, options) are shared.  Fields that
    MuJoCo derives at compile time for constraints or muscles only (body/dof_invweight0, dof_M0,
    actuator_acc0, stat) and the capsules' geometry (geom_pos/size/rbound/aabb: contacts are off) are
    not replaced: they do not enter the dynamics of this constraint-free arm.
    """
    lengths = jnp.asarray(link_lengths, model.body_pos.dtype)
    masses = jnp.asarray(link_masses, model.body_mass.dtype)
    if lengths.ndim != 2 or lengths.shape[-1] != 3 or masses.shape != lengths.shape:
        raise ValueError(
            f"link_lengths and link_masses must both be (B, 3), got {lengths.shape} and {masses.shape}"
        )
    fields = link_fields(lengths, masses)
    batched = model.replace(**{k: v.astype(getattr(model, k).dtype) for k, v in fields.items()})
    in_axes = jax.tree_util.tree_map(lambda _: None, model)
    in_axes = in_axes.replace(**{k: 0 for k in fields})
    return batched, in_axes


def _strong(data: mjx.Data, dtype) -> mjx.Data:
    """Data with every float leaf strong-typed in dtype, so jitted functions fed their own output never retrace."""
    return _cast_floats(data, dtype)


def reset(model: mjx.Model, qpos) -> mjx.Data:
    """MJX data at rest at joint angles qpos (3,), with kinematics and site poses computed by mjx.forward."""
    dtype = model.body_pos.dtype
    data = mjx.make_data(model)
    data = data.replace(qpos=jnp.asarray(qpos, dtype), time=jnp.zeros((), dtype))
    data = mjx.forward(model, _strong(data, dtype))
    return _strong(data, dtype)


def observe(data: mjx.Data) -> jax.Array:
    """End-effector pose (8,) as the unit DQ r + eps/2 t r of the "ee" site: all the controller sees."""
    rot = data.site_xmat[0].reshape(3, 3)  # the arm's only site is "ee"
    r = quat.from_matrix(rot)
    return dq.from_rt(r, data.site_xpos[0])


def fk(model: mjx.Model, qpos) -> jax.Array:
    """Forward kinematics joint angles (3,) -> end-effector pose DQ (8,) by mjx.kinematics (harness only)."""
    dtype = model.body_pos.dtype
    data = mjx.make_data(model).replace(qpos=jnp.asarray(qpos, dtype))
    data = mjx.kinematics(model, data)
    return observe(data)


def _dh_link(theta, a, alpha):
    """Standard DH link transform Rz(theta) Tx(a) Rx(alpha) as (R (...,3,3), p (...,3))."""
    c, s = jnp.cos(theta), jnp.sin(theta)
    ca, sa = math.cos(alpha), math.sin(alpha)
    z, o = jnp.zeros_like(c), jnp.ones_like(c)
    rot = jnp.stack(
        [
            jnp.stack([c, -s * ca, s * sa], -1),
            jnp.stack([s, c * ca, -c * sa], -1),
            jnp.stack([z, sa * o, ca * o], -1),
        ],
        -2,
    )
    return rot, jnp.stack([a * c, a * s, z], -1)


def dh_fk_matrix(link_lengths, q) -> tuple[jax.Array, jax.Array]:
    """Analytic standard-DH forward kinematics (R (...,3,3), t (...,3)) of joint angles q (...,3)."""
    q = jnp.asarray(q)
    lengths = jnp.asarray(link_lengths, q.dtype if jnp.issubdtype(q.dtype, jnp.floating) else None)
    rot = jnp.broadcast_to(jnp.eye(3, dtype=lengths.dtype), q.shape[:-1] + (3, 3))
    pos = jnp.zeros(q.shape[:-1] + (3,), lengths.dtype)
    for i in range(3):
        r_i, p_i = _dh_link(q[..., i], lengths[..., i], ALPHA[i])
        pos = pos + jnp.einsum("...ij,...j->...i", rot, p_i)
        rot = rot @ r_i
    return rot, pos


def dh_fk(link_lengths, q) -> jax.Array:
    """Analytic standard-DH forward kinematics as a pose DQ (...,8): a pure-jnp cross-check of fk()."""
    rot, pos = dh_fk_matrix(link_lengths, q)
    return dq.from_rt(quat.from_matrix(rot), pos)
