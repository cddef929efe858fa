"""Any serial arm (``kmfdq.sim.arm.Arm``) as MJCF on MJX: build, batch instances, reset, observe, FK.

MuJoCo body i carries joint i (a hinge about its z axis) and sits where ``robot.geometry`` puts
it, so that at q = 0 its frame is DH frame i-1 turned by the joint's offset (standard DH) or DH
frame i (modified); the "ee" site is the end effector (last DH frame moved by the tool). All
functions are single-instance; batch with ``jax.vmap``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from kmfdq.sim.engine import mjx, mujoco
import numpy as np

from kmfdq.algebra import dq, quat
from kmfdq.sim import model_file
from kmfdq.sim.arm import LINK_RADIUS, Arm, geometry, link_fields

__all__ = [
    "INSTANCE_FIELDS",
    "instance_axes",
    "Variation",
    "Change",
    "mjcf",
    "build",
    "instances",
    "instance",
    "reset",
    "observe",
    "fk",
    "dh_fk",
    "dh_fk_matrix",
    "mass_diagonal",
    "native_mass_diagonal",
]

INSTANCE_FIELDS = ("body_pos", "body_ipos", "body_iquat", "body_mass", "body_subtreemass", "body_inertia",
                   "site_pos")
"""Model array fields that differ between arms of different link lengths/masses (see ``instances``)."""

EE_SITE = "ee"


def _fmt(values) -> str:
    return " ".join(repr(float(v)) for v in np.ravel(values))


def mjcf(arm: Arm = Arm()) -> str:
    """MJCF of the arm: hinge joints with torque motors, explicit-inertia links, an "ee" site at the end effector.

    Contacts are off (the links are drawn, not collided). Joint limits and frictionloss are on only
    where the arm asks for them, so an arm without them steps without constraint rows. An arm from a
    model file has none (its file is its MJCF): :func:`build` compiles it (``model_file.compiled``).
    """
    if arm.model is not None:
        raise ValueError(f"{arm.model}: an arm from a model file is compiled from it (mjx_arm.build), not generated")
    n = arm.n
    g = geometry(arm)
    f = link_fields(arm, np.ones(n), np.asarray(arm.link_masses, np.float64))
    gravity = "0 0 -9.81" if arm.gravity else "0 0 0"
    friction = any(v > 0 for v in arm.friction)
    flags = (f'contact="disable" frictionloss="{"enable" if friction else "disable"}"'
             f' limit="{"enable" if arm.joint_limits else "disable"}" equality="disable"')
    lines = [
        f'<mujoco model="kmfdq_arm{n}">',
        '  <compiler angle="radian" autolimits="false" inertiafromgeom="false"/>',
        f'  <option timestep="{arm.timestep!r}" integrator="Euler" solver="CG" gravity="{gravity}">',
        f"    <flag {flags}/>",
        "  </option>",
        '  <default><geom contype="0" conaffinity="0"/></default>',
        "  <worldbody>",
    ]
    ranges = arm.range_rad
    indent = "    "
    for i in range(n):
        joint = (f'name="joint{i + 1}" type="hinge" axis="0 0 1" damping="{arm.damping[i]!r}"'
                 f' armature="{arm.armature[i]!r}" frictionloss="{arm.friction[i]!r}"')
        if arm.joint_limits:
            joint += f' limited="true" range="{_fmt(ranges[i])}"'
        seg = f["body_pos"][i + 2] if i + 1 < n else f["site_pos"][0]
        lines += [
            f'{indent}<body name="link{i + 1}" pos="{_fmt(f["body_pos"][i + 1])}" quat="{_fmt(g["body_quat"][i])}">',
            f"{indent}  <joint {joint}/>",
            f'{indent}  <inertial pos="{_fmt(f["body_ipos"][i + 1])}" quat="{_fmt(f["body_iquat"][i + 1])}"'
            f' mass="{float(f["body_mass"][i + 1])!r}" diaginertia="{_fmt(f["body_inertia"][i + 1])}"/>',
            f'{indent}  <geom name="link{i + 1}" type="capsule" fromto="0 0 0 {_fmt(seg)}" size="{LINK_RADIUS!r}"/>'
            if np.linalg.norm(seg) > 0
            else f'{indent}  <geom name="link{i + 1}" type="sphere" size="{LINK_RADIUS!r}"/>',
        ]
        indent += "  "
    lines.append(f'{indent}<site name="{EE_SITE}" pos="{_fmt(f["site_pos"][0])}" quat="{_fmt(g["site_quat"])}"'
                 ' size="0.02"/>')
    for _ in range(n):
        indent = indent[:-2]
        lines.append(f"{indent}</body>")
    lines += [
        "  </worldbody>",
        "  <actuator>",
        *(
            f'    <motor name="motor{i + 1}" joint="joint{i + 1}" gear="1" ctrllimited="true"'
            f' ctrlrange="{-lim!r} {lim!r}"/>'
            for i, lim in enumerate(arm.torque_limit)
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


def build(arm: Arm = Arm(), dtype=None) -> tuple[mujoco.MjModel, mjx.Model]:
    """Compiles mjcf(arm) (an arm from a model file: the file, ``model_file.compiled``) with MuJoCo and puts
    it on MJX with a sparse joint-space inertia, floats cast to dtype (default: JAX's float, float32)."""
    mj_model = model_file.compiled(arm) if arm.model is not None else mujoco.MjModel.from_xml_string(mjcf(arm))
    # MJX's joint-space inertia in MuJoCo's sparse (CSR) layout: a 6- or 7-joint arm's steps 1.2x faster on the
    # CPU than with its dense default below 60 joints (docs/performance.md); native MuJoCo's physics is the same.
    mj_model.opt.jacobian = mujoco.mjtJacobian.mjJAC_SPARSE
    # Enforced limits and joint friction go through the constraint solver: MJX's Newton factors its Hessian
    # with LAPACK (potrf, trsm), whose batched kernels wait on XLA's intra-op pool (the two-device deadlock,
    # kmfdq/_runtime/xla_flags.py); CG solves with the sparse M alone. mjcf() writes the same solver.
    mj_model.opt.solver = mujoco.mjtSolver.mjSOL_CG
    dtype = jax.dtypes.canonicalize_dtype(jnp.float64 if dtype is None else dtype)
    # on this process's first device: MJX's default is the group's first, another process's under jax.distributed
    mjx_model = _cast_floats(mjx.put_model(mj_model, device=jax.local_devices()[0]), dtype)
    return mj_model, mjx_model


def mass_diagonal(model: mjx.Model, data: mjx.Data) -> jax.Array:
    """The diagonal M_jj (nv,) of MJX's joint-space inertia at ``data``'s state, dense or sparse (the last
    entry of each row of the lower-triangular CSR ``M``, as MuJoCo stores it)."""
    if data.M.ndim == 2:
        return jnp.diagonal(data.M)
    return data.M[model.M_rowadr + model.M_rownnz - 1]


def native_mass_diagonal(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """The diagonal M_jj (nv,) of native MuJoCo's joint-space inertia: ``qM`` where this mujoco has it (3.x),
    else the last entry of each row of the lower-triangular CSR ``M`` (mujoco 4 has only that)."""
    if hasattr(data, "qM"):
        return data.qM[model.dof_Madr].copy()
    return data.M[model.M_rowadr + model.M_rownnz - 1].copy()


class Variation(NamedTuple):
    """How each trial's arm differs from the nominal one (leading axis: trials)."""

    link_scale: jax.Array  # (B, n) factor on each link's DH lengths (a and d)
    link_masses: jax.Array  # (B, n) kg


def instances(model: mjx.Model, arm: Arm, var: Variation) -> tuple[mjx.Model, mjx.Model]:
    """Batched model for B variations of the arm plus its vmap in_axes; only INSTANCE_FIELDS vary.

    The base model's other fields (joint axes, damping, actuators, options) are shared. Fields that
    MuJoCo derives at compile time for constraints only (body/dof_invweight0, dof_M0, actuator_acc0,
    stat) and the capsules' geometry (contacts are off) are not replaced: they do not enter the
    dynamics of a constraint-free arm (with joint limits or friction on, the constraints' softness
    scales by the nominal arm's inverse inertia, a small difference between the batch's arms).
    """
    scale = jnp.asarray(var.link_scale, model.body_pos.dtype)
    masses = jnp.asarray(var.link_masses, model.body_mass.dtype)
    if scale.ndim != 2 or scale.shape[-1] != arm.n or masses.shape != scale.shape:
        raise ValueError(f"link_scale and link_masses must both be (B, {arm.n}), got {scale.shape} and {masses.shape}")
    fields = link_fields(arm, scale, masses, xp=jnp)
    # instance_axes names the batched fields without computing them: the two must agree
    assert set(fields) == set(INSTANCE_FIELDS), (sorted(fields), INSTANCE_FIELDS)
    batched = model.replace(**{k: v.astype(getattr(model, k).dtype) for k, v in fields.items()})
    return batched, instance_axes(model)


def instance_axes(model: mjx.Model) -> mjx.Model:
    """The vmap in_axes of :func:`instances`' batched model (0 on INSTANCE_FIELDS, None elsewhere),
    without computing an instance (op by op, that costs a program per operation)."""
    return jax.tree_util.tree_map(lambda _: None, model).replace(**{k: 0 for k in INSTANCE_FIELDS})


class Change(NamedTuple):
    """One trial's arm relative to its drawn one, as an event leaves it (``kmfdq.sim.events``)."""

    link_scale: jax.Array  # (n,) factor on each DH row's lengths
    mass_scale: jax.Array  # (n,) factor on each link's mass
    joint_offset: jax.Array  # (n,) rad added to each joint's zero
    tool: jax.Array  # (3,) m, a massless extension in the end-effector frame
    tool_quat: jax.Array  # (4,) its rotation in that frame

    @staticmethod
    def none(n: int, dtype=None) -> "Change":
        """No change."""
        one, zero = jnp.ones((n,), dtype), jnp.zeros((n,), dtype)
        return Change(one, one, zero, jnp.zeros((3,), dtype), quat.identity(dtype=dtype))


def instance(model: mjx.Model, arm: Arm, link_scale, link_masses, change: Change) -> mjx.Model:
    """The model of one trial's arm (link factors and masses (n,)) after ``change``; vmappable.

    The link fields are ``instances``'; a bent joint turns its body about the joint axis (the same
    as adding the offset to the joint angle), and a tool moves and turns the "ee" site without mass.
    """
    dtype = model.body_pos.dtype
    fields = link_fields(arm, jnp.asarray(link_scale, dtype) * change.link_scale,
                         jnp.asarray(link_masses, dtype) * change.mass_scale, xp=jnp)
    half = 0.5 * jnp.asarray(change.joint_offset, dtype)
    if arm.model is None:  # body i carries joint i about its z axis, at its origin
        rz = jnp.stack([jnp.cos(half), jnp.zeros_like(half), jnp.zeros_like(half), jnp.sin(half)], axis=-1)
        body_quat = model.body_quat.at[1:].set(quat.mul(model.body_quat[1:], rz))
    else:  # a model file's joint: about its axis through its anchor, both in its body
        c = model_file.chain(arm)
        axis, anchor, bodies = jnp.asarray(c.joint_axis, dtype), jnp.asarray(c.joint_pos, dtype), c.joint_body
        turn = jnp.concatenate([jnp.cos(half)[:, None], jnp.sin(half)[:, None] * axis], axis=-1)
        q0 = model.body_quat[bodies]
        shift = quat.rotate(q0, anchor - quat.rotate(turn, anchor))
        fields["body_pos"] = fields["body_pos"].at[..., bodies, :].add(shift)
        body_quat = model.body_quat.at[bodies].set(quat.mul(q0, turn))
    site_quat = model.site_quat[0]
    site_pos = fields.pop("site_pos")[0] + quat.rotate(site_quat, jnp.asarray(change.tool, dtype))
    return model.replace(**{k: v.astype(getattr(model, k).dtype) for k, v in fields.items()},
                         body_quat=body_quat, site_pos=site_pos[None],
                         site_quat=quat.mul(site_quat, jnp.asarray(change.tool_quat, dtype))[None])


def _strong(data: mjx.Data, dtype) -> mjx.Data:
    """Data with every float leaf strong-typed in dtype, so jitted functions fed their own output never retrace."""
    return _cast_floats(data, dtype)


def reset(model: mjx.Model, qpos) -> mjx.Data:
    """MJX data at rest at joint angles qpos (n,), with kinematics and site poses computed by mjx.forward."""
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


def gravity_torque(model: mujoco.MjModel, data: mujoco.MjData, q) -> np.ndarray:
    """The joint torques (n,) that hold the arm still at joint angles q: MuJoCo's inverse dynamics at
    rest. An oracle for tests and diagnostics of the holding scheme; no model-free controller is given it.
    Overwrites data's qpos, qvel and qacc."""
    data.qpos[:], data.qvel[:], data.qacc[:] = q, 0, 0
    mujoco.mj_inverse(model, data)
    return data.qfrc_inverse.copy()


def fk(model: mjx.Model, qpos) -> jax.Array:
    """Forward kinematics joint angles (n,) -> end-effector pose DQ (8,) by mjx.kinematics (harness only)."""
    dtype = model.body_pos.dtype
    data = mjx.make_data(model).replace(qpos=jnp.asarray(qpos, dtype))
    data = mjx.kinematics(model, data)
    return observe(data)


def _dh_link(theta, a, d, alpha):
    """Standard DH link transform Rz(theta) Tz(d) Tx(a) Rx(alpha) as (R (...,3,3), p (...,3))."""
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
    return rot, jnp.stack([a * c, a * s, d + z], -1)


def _mdh_link(theta, a, d, alpha):
    """Modified DH link transform Rx(alpha) Tx(a) Rz(theta) Tz(d) as (R (...,3,3), p (...,3))."""
    c, s = jnp.cos(theta), jnp.sin(theta)
    ca, sa = math.cos(alpha), math.sin(alpha)
    z, o = jnp.zeros_like(c), jnp.ones_like(c)
    rot = jnp.stack(
        [
            jnp.stack([c, -s, z], -1),
            jnp.stack([s * ca, c * ca, -sa * o], -1),
            jnp.stack([s * sa, c * sa, ca * o], -1),
        ],
        -2,
    )
    return rot, jnp.stack([a + z, -sa * d + z, ca * d + z], -1)


def dh_fk_matrix(arm: Arm, q, link_scale=None, tool=None) -> tuple[jax.Array, jax.Array]:
    """Analytic DH forward kinematics of the nominal arm: (R (...,3,3), t (...,3)) of joint angles q (...,n);
    with ``link_scale`` (n,) each row's a and d scaled, with ``tool`` (3,) that offset added to the arm's
    tool (in the last DH frame): an arm of those lengths, traced values welcome."""
    q = jnp.asarray(q)
    dtype = q.dtype if jnp.issubdtype(q.dtype, jnp.floating) else jnp.zeros(()).dtype
    q = q.astype(dtype)
    rot = jnp.broadcast_to(jnp.eye(3, dtype=dtype), q.shape[:-1] + (3, 3))
    pos = jnp.zeros(q.shape[:-1] + (3,), dtype)
    link = _dh_link if arm.convention == "standard" else _mdh_link
    for i, row in enumerate(arm.dh):
        theta = q[..., i] + math.radians(row.offset_deg) if row.offset_deg else q[..., i]
        a, d = jnp.asarray(row.a, dtype), jnp.asarray(row.d, dtype)
        if link_scale is not None:
            a, d = a * link_scale[i], d * link_scale[i]
        r_i, p_i = link(theta, a, d, math.radians(row.alpha_deg))
        pos = pos + jnp.einsum("...ij,...j->...i", rot, p_i)
        rot = rot @ r_i
    end = jnp.asarray(arm.tool, dtype) if tool is None else jnp.asarray(arm.tool, dtype) + tool
    pos = pos + jnp.einsum("...ij,j->...i", rot, end)
    return rot, pos


def dh_fk(arm: Arm, q, link_scale=None, tool=None) -> jax.Array:
    """Analytic DH forward kinematics as a pose DQ (...,8): a pure-jnp cross-check of fk() (``dh_fk_matrix``'s
    ``link_scale`` and ``tool``)."""
    rot, pos = dh_fk_matrix(arm, q, link_scale, tool)
    return dq.from_rt(quat.from_matrix(rot), pos)
