"""Arms read from MuJoCo model files (``arm: {model, site}``, ``kmfdq.sim.model_file``): a preset's own
MJCF read back is the same arm (FK and dynamics), a URDF loads, per-trial factors and events act on
the file's bodies, and what the loader cannot use is one line naming the problem. Every model file
is written by the test itself."""

import dataclasses
import warnings

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from kmfdq.sim.engine import mjx

from kmfdq import config
from kmfdq.errors import ConfigError
from kmfdq.sim import mjx_arm, model_file
from kmfdq.sim import primitives as P
from kmfdq.sim.arm import Arm

from support import FAST_COMPILE

PRIM = P.Primitive()


def rotation_angle(r1, r2) -> float:
    e = np.asarray(r1, np.float64).reshape(3, 3).T @ np.asarray(r2, np.float64).reshape(3, 3)
    v = np.array([e[2, 1] - e[1, 2], e[0, 2] - e[2, 0], e[1, 0] - e[0, 1]]) / 2
    return float(np.arcsin(min(1.0, np.linalg.norm(v))))


def saved(tmp_path, name: str, text: str) -> str:
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def native_kinematics(m: mujoco.MjModel, qs) -> tuple[np.ndarray, np.ndarray]:
    """Site 0's positions (k, 3) and rotations (k, 9) by native mj_kinematics."""
    d = mujoco.MjData(m)
    pos, rot = [], []
    for q in qs:
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        pos.append(d.site_xpos[0].copy())
        rot.append(d.site_xmat[0].copy())
    return np.array(pos), np.array(rot)


def random_q(a: Arm, k: int, seed: int = 0) -> np.ndarray:
    lo, hi = a.range_rad.T
    return np.random.default_rng(seed).uniform(lo, hi, (k, a.n))


@pytest.mark.parametrize("preset", ["ur5e", "panda"])
def test_a_presets_mjcf_read_back_is_the_same_arm(tmp_path, preset, record_metric):
    dh = Arm(preset=preset)
    loaded = Arm(model=saved(tmp_path, f"{preset}.xml", mjx_arm.mjcf(dh)), site="ee")
    for f in ("n", "link_masses", "torque_limit", "damping", "armature", "friction"):
        assert getattr(loaded, f) == getattr(dh, f), f
    assert loaded.joint_limits is False and loaded.dh is None and loaded.preset is None
    m_dh, m = mujoco.MjModel.from_xml_string(mjx_arm.mjcf(dh)), model_file.compiled(loaded)
    for f in mjx_arm.INSTANCE_FIELDS + ("body_quat", "site_quat", "jnt_axis", "dof_damping", "dof_armature",
                                        "actuator_ctrlrange", "actuator_gear", "actuator_gainprm"):
        np.testing.assert_array_equal(getattr(m, f), getattr(m_dh, f), err_msg=f)
    assert (m.opt.timestep, m.opt.integrator, m.opt.disableflags) == (
        m_dh.opt.timestep, m_dh.opt.integrator, m_dh.opt.disableflags)
    # FK: native mj_kinematics of the file, MJX's of the loaded arm and the DH table's agree
    qs = random_q(dh, 8)
    pos, rot = native_kinematics(m, qs)
    ref_pos, ref_rot = native_kinematics(m_dh, qs)
    np.testing.assert_array_equal(pos, ref_pos)
    np.testing.assert_array_equal(rot, ref_rot)
    if preset == "ur5e":  # the JAX side once (the same programs serve the Panda)
        _, mx = mjx_arm.build(loaded)
        got = jax.jit(jax.vmap(lambda q: mjx_arm.fk(mx, q)))(jnp.asarray(qs, mx.body_pos.dtype))
        want = mjx_arm.dh_fk(dh, jnp.asarray(qs, mx.body_pos.dtype))
        err = float(jnp.max(jnp.abs(got - jnp.sign(jnp.sum(got * want, -1, keepdims=True)) * want)))
        record_metric("loaded ur5e: MJX FK vs the DH table's (DQ entries)", err, 1e-5)
        assert err < 1e-5


def test_a_presets_mjcf_read_back_has_the_same_dynamics(tmp_path):
    """One primitive on MJX from the same state: the DH-built arm and its MJCF read back (paper3, with
    joint limits and friction on: the file's ranges come back)."""
    dh = dataclasses.replace(Arm(preset="paper3"), joint_limits=True, friction=0.2,
                             joint_range_deg=((-170, 170), (-100, 100), (-120, 120)))
    loaded = Arm(model=saved(tmp_path, "paper3.xml", mjx_arm.mjcf(dh)), site="ee")
    np.testing.assert_allclose(loaded.joint_range_deg, dh.joint_range_deg, atol=1e-9)
    assert loaded.friction == dh.friction
    loaded = dataclasses.replace(loaded, joint_limits=True)
    _, a = mjx_arm.build(dh)
    _, b = mjx_arm.build(loaded)
    dtype = a.body_pos.dtype
    run = jax.jit(lambda m, q, t: P.execute(m, mjx_arm.reset(m, q), t, PRIM, dh.timestep),
                  compiler_options=FAST_COMPILE)
    q0, tau = jnp.asarray([0.3, -0.4, 0.8], dtype), jnp.asarray([4.0, -3.0, 2.0], dtype)
    da, db = run(a, q0, tau), run(b, q0, tau)
    assert float(jnp.max(jnp.abs(da.qpos - q0))) > 0.05
    np.testing.assert_array_equal(np.asarray(db.qpos), np.asarray(da.qpos))
    np.testing.assert_array_equal(np.asarray(db.site_xpos), np.asarray(da.site_xpos))


URDF = """<robot name="arm3">
  <link name="base"><inertial><mass value="2"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/>
  </inertial></link>
  <link name="l1"><inertial><origin xyz="0 0 0.1"/><mass value="1"/>
    <inertia ixx="0.01" iyy="0.01" izz="0.002" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><geometry><mesh filename="package://arm3/meshes/l1.stl"/></geometry></visual></link>
  <link name="l2"><inertial><origin xyz="0.15 0 0"/><mass value="0.8"/>
    <inertia ixx="0.001" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="l3"><inertial><origin xyz="0.1 0 0"/><mass value="0.5"/>
    <inertia ixx="0.001" iyy="0.005" izz="0.005" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><origin xyz="0 0 0.1"/>
    <axis xyz="0 0 1"/><limit lower="-2" upper="2" effort="30" velocity="2"/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0 0 0.2" rpy="1.5708 0 0"/>
    <axis xyz="0 0 1"/><limit lower="-1.5" upper="1.5" effort="20" velocity="2"/></joint>
  <joint name="j3" type="continuous"><parent link="l2"/><child link="l3"/><origin xyz="0.3 0.02 0"/>
    <axis xyz="0 1 0"/><limit effort="10" velocity="2"/></joint>
</robot>
"""


def test_a_urdf_loads_with_its_limits_and_a_bodys_frame_as_the_end_effector(tmp_path):
    path = saved(tmp_path, "arm3.urdf", URDF)
    a = Arm(model=path, site="l3")
    assert a.n == 3 and a.torque_limit == (30.0, 20.0, 10.0) and a.link_masses == (1.0, 0.8, 0.5)
    np.testing.assert_allclose(a.range_rad[:2], [[-2, 2], [-1.5, 1.5]], atol=1e-12)
    assert a.joint_range_deg[2] == (-180.0, 180.0)  # continuous: no range in the file
    raw = mujoco.MjModel.from_xml_path(path)
    d, m = mujoco.MjData(raw), model_file.compiled(a)
    qs = random_q(a, 6, seed=1)
    pos, rot = native_kinematics(m, qs)
    for q, p, r in zip(qs, pos, rot):
        d.qpos[:] = q
        mujoco.mj_kinematics(raw, d)
        np.testing.assert_allclose(p, d.xpos[-1], atol=1e-12)
        np.testing.assert_allclose(r, d.xmat[-1], atol=1e-12)


MJCF = """<mujoco model="arm3">
  <compiler angle="radian" meshdir="meshes"/>
  <asset><mesh name="shell" file="shell.stl"/></asset>
  <worldbody>
    <body name="base">
      <geom type="mesh" mesh="shell"/>
      <body name="l1" pos="0 0 0.1">
        <inertial pos="0 0 0.1" mass="1" diaginertia="0.01 0.01 0.002"/>
        <joint name="j1" axis="0 0 1" range="-2 2" damping="0.3"/>
        <geom type="mesh" mesh="shell"/>
        <body name="l2" pos="0 0 0.2" quat="0.7071068 0.7071068 0 0">
          <inertial pos="0.15 0 0" mass="0.8" diaginertia="0.001 0.01 0.01"/>
          <joint name="j2" axis="0 0 1" pos="0.01 0.02 0" armature="0.05"/>
          <body name="l3" pos="0.3 0.02 0">
            <inertial pos="0.1 0 0" mass="0.5" diaginertia="0.001 0.005 0.005"/>
            <joint name="j3" axis="0 1 0" pos="0 0 0.03"/>
            <body name="flange" pos="0.2 0 0" euler="0.3 0 0">
              <inertial pos="0 0 0.01" mass="0.1" diaginertia="1e-4 1e-4 1e-4"/>
              <site name="tip" pos="0.05 0 0.01" quat="0.9238795 0 0.3826834 0"/>
            </body>
            <site name="other"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position joint="j1" kp="100" forcerange="-40 40"/>
    <motor joint="j2" gear="2" ctrlrange="-5 5"/>
    <general joint="j3" gainprm="50" biastype="affine" biasprm="0 -50 -5" forcerange="-8 9"/>
  </actuator>
  <sensor><jointpos joint="j1"/></sensor>
  <keyframe><key qpos="0 0 0" ctrl="0 0 0"/></keyframe>
</mujoco>
"""


@pytest.fixture(scope="module")
def arm3(tmp_path_factory):
    """The MJCF above without its mesh file: a notice for the mesh and for the servos, one warning each."""
    path = saved(tmp_path_factory.mktemp("arm3"), "arm3.xml", MJCF)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        a = Arm(model=path, site="tip")
    lines = [str(w.message) for w in caught if issubclass(w.category, model_file.ModelNotice)]
    return path, a, lines


def test_missing_meshes_and_servos_are_replaced_with_a_notice(arm3):
    path, a, lines = arm3
    assert len(lines) == 2 and all("\n" not in line for line in lines), lines
    assert "mesh" in lines[0] and "shell.stl" in lines[0] and "loaded without them" in lines[0]
    assert "not torque motors" in lines[1] and "replaced by torque motors" in lines[1]
    # torque limits: the position servo's and the general actuator's force ranges (the smaller side),
    # the motor's ctrlrange × gear
    assert a.torque_limit == (40.0, 10.0, 8.0)
    assert a.damping == (0.3, 0.0, 0.0) and a.armature == (0.0, 0.05, 0.0)
    assert a.link_masses == (1.0, 0.8, pytest.approx(0.6))  # link 3 carries the flange
    m = model_file.compiled(a)
    assert m.nu == 3 and m.nsite == 1 and m.nsensor == 0 and m.nkey == 0 and m.nmesh == 0
    np.testing.assert_array_equal(m.actuator_biastype, 0)
    np.testing.assert_array_equal(m.actuator_ctrlrange, [[-40, 40], [-10, 10], [-8, 8]])
    np.testing.assert_array_equal(m.actuator_gear[:, 0], 1)
    assert m.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_CONTACT)


def test_loaded_fk_is_native_mujocos_of_the_file(arm3, record_metric):
    path, a, _ = arm3
    spec = mujoco.MjSpec.from_file(path)
    for g in list(spec.geoms):
        spec.delete(g)
    spec.delete(spec.meshes[0])
    raw = spec.compile()  # the file as written (no mesh), its "tip" site
    tip = mujoco.mj_name2id(raw, mujoco.mjtObj.mjOBJ_SITE, "tip")
    _, mx = mjx_arm.build(a)
    qs = random_q(a, 8, seed=2)
    got = jax.jit(jax.vmap(lambda q: mx_kin(mx, q)))(jnp.asarray(qs, mx.body_pos.dtype))
    d = mujoco.MjData(raw)
    worst = 0.0
    for i, q in enumerate(qs):
        d.qpos[:] = q
        mujoco.mj_kinematics(raw, d)
        worst = max(worst, np.abs(np.asarray(got[0][i]) - d.site_xpos[tip]).max(),
                    rotation_angle(got[1][i], d.site_xmat[tip]))
    record_metric("loaded MJCF: MJX FK vs native mj_kinematics of the file (m, rad)", worst, 1e-5)
    assert worst < 1e-5


def mx_kin(model, q):
    data = mjx.kinematics(model, mjx.make_data(model).replace(qpos=q))
    return data.site_xpos[0], data.site_xmat[0]


def test_per_trial_factors_and_events_act_on_the_files_bodies(arm3):
    """Link factors, masses, a bent joint (its anchor off the body origin) and a tool on a loaded arm:
    the JAX instance equals the numpy fields, and a bent joint is the joint turned by its offset."""
    _, a, _ = arm3
    _, mx = mjx_arm.build(a)
    dtype = mx.body_pos.dtype
    scale = np.array([1.2, 0.8, 1.1])
    masses = np.asarray(a.link_masses) * np.array([0.7, 1.3, 1.0])
    want = model_file.link_fields(model_file.chain(a), scale, masses)
    batched, _ = mjx_arm.instances(mx, a, mjx_arm.Variation(jnp.asarray(scale[None], dtype),
                                                            jnp.asarray(masses[None], dtype)))
    for f in mjx_arm.INSTANCE_FIELDS:
        np.testing.assert_allclose(np.asarray(getattr(batched, f)[0]), want[f], rtol=1e-6, atol=1e-7, err_msg=f)
    c = model_file.chain(a)
    np.testing.assert_allclose(want["body_pos"][c.joint_body[1:]], c.body_pos[c.joint_body[1:]] * scale[:2, None])
    np.testing.assert_allclose(want["body_mass"][c.joint_body], c.body_mass[c.joint_body] * [0.7, 1.3, 1.0])
    offset = jnp.asarray([0.1, -0.3, 0.4], dtype)
    none = mjx_arm.Change.none(a.n, dtype)
    q = jnp.asarray([0.2, 0.5, -0.6], dtype)
    fk = jax.jit(lambda ch, q: mx_kin(mjx_arm.instance(mx, a, jnp.ones(3, dtype), jnp.asarray(a.link_masses, dtype),
                                                       ch), q))
    bent, turned = fk(none._replace(joint_offset=offset), q), fk(none, q + offset)
    np.testing.assert_allclose(np.asarray(bent[0]), np.asarray(turned[0]), atol=1e-5)
    np.testing.assert_allclose(np.asarray(bent[1]), np.asarray(turned[1]), atol=1e-5)
    tool = fk(none._replace(tool=jnp.asarray([0.0, 0.0, 0.1], dtype)), q)
    plain = fk(none, q)
    np.testing.assert_allclose(np.asarray(tool[0]) - np.asarray(plain[0]),
                               0.1 * np.asarray(plain[1]).reshape(3, 3)[:, 2], atol=1e-5)


def test_a_config_with_a_model_loads_and_resolves_the_arm(arm3):
    path, a, _ = arm3
    warnings.simplefilter("ignore", model_file.ModelNotice)  # (the fixture checked them; pytest restores filters)
    cfg = config.from_dict(config.SweepConfig, {"arm": {"model": path, "site": "tip", "joint_limits": True},
                                                "trials": {"n": 2, "budget": 10}})
    assert cfg.arm.n == 3 and cfg.arm.torque_limit == a.torque_limit and cfg.arm.joint_limits
    assert cfg.controller.k == 4
    back = config.from_dict(config.SweepConfig, config.to_dict(cfg))  # the written-back config reads back
    assert back.arm == cfg.arm


BAD = {
    "free": ("<body><freejoint name='root'/><geom size='.1'/><body><joint name='a'/><geom size='.1'/>"
             "<site name='ee'/></body></body>", "'root' is a free joint"),
    "ball": ("<body><joint name='a' type='ball'/><geom size='.1'/><body><joint name='b'/><geom size='.1'/>"
             "<site name='ee'/></body></body>", "'a' is a ball joint"),
    "branch": ("<body name='b0'><joint name='a'/><geom size='.1'/><body name='b1'><joint name='b'/><geom size='.1'/>"
               "<site name='ee'/></body><body name='b2'><joint name='c'/><geom size='.1'/></body></body>",
               "not a serial chain: body 'b2'"),
    "one hinge": ("<body><joint name='a'/><geom size='.1'/><site name='ee'/></body>", "1 hinge joints"),
    "site": ("<body><joint name='a'/><geom size='.1'/><body><joint name='b'/><geom size='.1'/></body></body>",
             "no site or body named 'ee'"),
    "early site": ("<body><joint name='a'/><geom size='.1'/><site name='ee'/><body><joint name='b'/>"
                   "<geom size='.1'/></body></body>", "not on the last link"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_what_the_loader_cannot_use_is_one_line_naming_it(tmp_path, case):
    body, expected = BAD[case]
    path = saved(tmp_path, "bad.xml", f"<mujoco><worldbody>{body}</worldbody></mujoco>")
    with pytest.raises(ConfigError) as e:
        config.from_dict(config.SweepConfig, {"arm": {"model": path, "site": "ee", "torque_limit": 1.0}})
    msg = str(e.value)
    assert msg.startswith("arm.model: ") and "\n" not in msg and expected in msg, msg


def test_unreadable_files_and_missing_limits_are_one_line(tmp_path):
    cases = {
        str(tmp_path / "none.xml"): "arm.model: no such file",
        saved(tmp_path, "broken.xml", "<mujoco><worldbody><body>"): "cannot be read",
        saved(tmp_path, "servo.xml", "<mujoco><worldbody><body><joint name='a'/><geom size='.1'/><body>"
              "<joint name='b'/><geom size='.1'/><site name='ee'/></body></body></worldbody><actuator>"
              "<position joint='a' kp='10' forcerange='-3 3'/><position joint='b' kp='10'/></actuator></mujoco>"):
            "joint 'b': its actuator",
    }
    for path, expected in cases.items():
        with pytest.raises(ConfigError) as e:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", model_file.ModelNotice)
                config.from_dict(config.SweepConfig, {"arm": {"model": path, "site": "ee"}})
        assert expected in str(e.value) and "\n" not in str(e.value), str(e.value)
    with pytest.raises(ConfigError, match="arm.preset: expected null with arm.model"):
        config.from_dict(config.SweepConfig, {"arm": {"model": path, "site": "ee", "preset": "ur5e"}})
    with pytest.raises(ConfigError, match="arm.site: expected null without arm.model"):
        config.from_dict(config.SweepConfig, {"arm": {"site": "ee"}})
