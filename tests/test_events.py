"""Events (a trial's arm changing at a primitive) and the noisy camera: config checks, the draws, and
end to end on the small study: a change takes effect at exactly its primitive, a trial runs as it
would without its event up to the event, and success is judged on the true pose."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from kmfdq.sim import mjx_arm, camera, events
from kmfdq import config
from kmfdq.algebra import dq, quat
from kmfdq.harness import results
from kmfdq.studies import study
from kmfdq.config import Event, ObservationConfig, SweepConfig
from kmfdq.errors import ConfigError

from support import SMALL, ambient_dtype

SIGMA = 0.01
# Every kind of change at once, on a primitive drawn per trial (after SMALL's four explorations),
# seen by a poor camera: the true poses must still be FK of the changed arm.
CHANGED = {**SMALL, "seed": 11, "trials": {"n": 8, "budget": 30},
           "events": [{"at": [5, 9], "link_scale": [1.0, 1.0, 1.5], "joint_offset_deg": [0.0, 20.0, -10.0],
                       "tool": [0.1, 0.0, 0.05], "tool_euler_deg": [0.0, 0.0, 30.0]},
                      {"at": 7, "mass_scale": [1.0, 1.0, 2.0]}],
           "observation": {"noise_position_mm": 2.0, "noise_orientation_deg": 1.5}}
PAYLOAD_AT = 6
PAYLOAD = {**SMALL, "events": [{"at": PAYLOAD_AT, "mass_scale": [1.0, 1.0, 3.0]}]}  # FK, so targets, unchanged


def cfg_of(data):
    return config.from_dict(SweepConfig, data)


@pytest.mark.parametrize("event, key, expected", [
    ({"at": -1, "link_scale": [1, 1, 2]}, "events[0].at", "≥ 0"),
    ({"at": [9, 3], "tool": [0.1, 0, 0]}, "events[0].at", "lo ≤ hi"),
    ({"at": 4, "link_scale": [1, 0, 2]}, "events[0].link_scale", "factors > 0"),
    ({"at": 4, "mass_scale": [1, -2, 1]}, "events[0].mass_scale", "factors > 0"),
    ({"at": 4, "joint_offset_deg": [0, 35]}, "events[0].joint_offset_deg", "3 angles"),
    ({"at": 4, "tool": [0.2, 0]}, "events[0].tool", "3 coordinates"),
    ({"at": 4, "bend": [0, 35, 0]}, "events[0].bend", "unknown key"),
    ({"at": 4}, "events[0]", "at least one change"),
    ({"link_scale": [1, 1, 2]}, "events[0].at", "missing"),
])
def test_bad_events_name_the_key(event, key, expected):
    with pytest.raises(ConfigError) as e:
        cfg_of({"events": [event]})
    assert str(e.value).startswith(key + ":") and expected in str(e.value), str(e.value)


def test_bad_observation_names_the_key():
    with pytest.raises(ConfigError, match=r"^observation.noise_position_mm: .*≥ 0"):
        cfg_of({"observation": {"noise_position_mm": -1.0}})
    with pytest.raises(ConfigError, match=r"^observation.blur: unknown key"):
        cfg_of({"observation": {"blur": 1.0}})


def test_event_draws_and_the_change_in_effect():
    cfg = cfg_of(CHANGED)
    at = jax.vmap(lambda k: events.draw_at(cfg.events, k))(jax.random.split(jax.random.key(0), 200))
    assert at.shape == (200, 2) and at.dtype == jnp.int32
    assert set(np.unique(at[:, 0]).tolist()) == {5, 6, 7, 8, 9} and np.all(at[:, 1] == 7)
    dtype = ambient_dtype()
    trial_at = jnp.asarray([6, 7], jnp.int32)
    before = events.change_at(cfg.events, 3, trial_at, jnp.int32(5), dtype)
    for got, want in zip(before, mjx_arm.Change.none(3, dtype)):
        np.testing.assert_array_equal(got, want)
    mid = events.change_at(cfg.events, 3, trial_at, jnp.int32(6), dtype)
    np.testing.assert_allclose(mid.link_scale, [1, 1, 1.5])
    np.testing.assert_allclose(mid.joint_offset, np.deg2rad([0, 20, -10]), rtol=1e-6)
    np.testing.assert_array_equal(mid.mass_scale, [1, 1, 1])
    late = events.change_at(cfg.events, 3, trial_at, jnp.int32(events.NEVER), dtype)
    np.testing.assert_allclose(late.mass_scale, [1, 1, 2])
    np.testing.assert_allclose(late.link_scale, [1, 1, 1.5])
    # a later event in the list replaces what an earlier one set for the same kind, and only that
    two = (Event(at=2, link_scale=(2.0, 1.0, 1.0), tool=(0.1, 0.0, 0.0)), Event(at=4, link_scale=(1.0, 3.0, 1.0)))
    c = events.change_at(two, 3, jnp.asarray([2, 4], jnp.int32), jnp.int32(4), dtype)
    np.testing.assert_allclose(c.link_scale, [1, 3, 1])
    np.testing.assert_allclose(c.tool, [0.1, 0, 0])
    assert events.last_at(jnp.zeros((4, 0), jnp.int32)).tolist() == [events.NEVER] * 4


def test_camera_noise_has_the_stated_spread():
    obs = ObservationConfig(noise_position_mm=2.0, noise_orientation_deg=1.5)
    dtype = ambient_dtype()
    pose = dq.from_rt(quat.from_euler_xyz(jnp.asarray([0.3, -0.2, 1.0], dtype)), jnp.asarray([0.4, 0.1, -0.2], dtype))
    keys = jax.random.split(jax.random.key(1), 4000)
    seen = jax.vmap(lambda k: camera.seen(obs, pose, k))(keys)
    assert np.all(np.asarray(dq.is_unit(seen)))
    dp = np.asarray(dq.translation(seen) - dq.translation(pose)) * 1000
    np.testing.assert_allclose(dp.std(axis=0), 2.0, rtol=0.06)
    turn = quat.mul(dq.rotation(seen), quat.conj(dq.rotation(pose)))  # the world-frame rotation added
    w = np.asarray(2 * quat.log(turn)[..., 1:])
    np.testing.assert_allclose(np.rad2deg(w).std(axis=0), 1.5, rtol=0.06)
    assert camera.seen(ObservationConfig(), pose, keys[0]) is pose  # no noise: the pose itself


@pytest.fixture(scope="module")
def changed():
    cfg = cfg_of(CHANGED)
    return cfg, study.run(cfg, progress=False)


def changed_pose(cfg, q, trial_scale):
    """Independent FK of the arm after the kinematic event: its DH table with the lengths scaled and the
    offsets added, then the tool in the end-effector frame."""
    e = cfg.events[0]
    rows = tuple(dataclasses.replace(r, a=r.a * float(s) * f, d=r.d * float(s) * f, offset_deg=r.offset_deg + o)
                 for r, s, f, o in zip(cfg.arm.dh, trial_scale, e.link_scale, e.joint_offset_deg))
    rot, pos = mjx_arm.dh_fk_matrix(dataclasses.replace(cfg.arm, dh=rows), q)
    tool_rot = quat.to_matrix(quat.from_euler_xyz(jnp.deg2rad(jnp.asarray(e.tool_euler_deg, q.dtype))))
    return dq.from_rt(quat.from_matrix(rot @ tool_rot), pos + rot @ jnp.asarray(e.tool, q.dtype))


def test_an_event_takes_effect_at_exactly_its_primitive(changed):
    cfg, r = changed
    a = r.arrays
    at = a["event_at"][:, 0]
    assert a["event_at"].shape == (8, 2) and np.all((5 <= at) & (at <= 9))
    dtype = a["pose_trace"].dtype
    checked = 0
    for i in range(8):
        s = int(at[i])
        if a["steps"][i] <= s:  # held before its change
            continue
        q = jnp.asarray(a["qpos_trace"][i], dtype)
        drawn = dataclasses.replace(cfg.arm, dh=tuple(
            dataclasses.replace(row, a=row.a * float(f), d=row.d * float(f))
            for row, f in zip(cfg.arm.dh, a["link_scale"][i])))
        # the pose after primitive s − 1 is the drawn arm's
        assert float(dq.dist(jnp.asarray(a["pose_trace"][i, s - 1]), mjx_arm.dh_fk(drawn, q[s - 1]))) < 5e-5, i
        for t in (s, int(a["steps"][i]) - 1):  # the first primitive on the changed arm, and the last
            want = changed_pose(cfg, q[t], a["link_scale"][i])
            assert float(dq.dist(jnp.asarray(a["pose_trace"][i, t]), want)) < 5e-5, (i, t)
        checked += 1
    assert checked >= 6
    np.testing.assert_allclose(a["after_link_scale"], a["link_scale"] * np.asarray([1, 1, 1.5], dtype), rtol=1e-6)
    np.testing.assert_allclose(a["after_mass_scale"], np.tile([1, 1, 2], (8, 1)))
    # targets are reachable by the changed arm: its FK at the trials' target joint angles
    for i in range(8):
        want = changed_pose(cfg, jnp.asarray(a["q_target"][i], dtype), a["link_scale"][i])
        assert float(dq.dist(jnp.asarray(a["target"][i]), want)) < 5e-5


def test_success_is_judged_on_the_true_pose(changed):
    cfg, r = changed
    a, m = r.arrays, r.metrics
    reached = a["reached"]
    assert np.all(a["final_dist"][reached] < SIGMA)
    off = a["reason"] == results.Reason.OFF_TARGET
    assert np.all(a["final_dist"][off] >= SIGMA) and np.all(a["done_step"][off] == -1)
    assert m["failures"]["off_target"] == int(off.sum())
    ev = m["events"]
    assert ev["trials_changed"] + ev["reached_before_change"] == 8
    assert ev["explored_after_change_mean"] >= 0 and np.all(a["explored_after"] <= a["steps"])


@pytest.fixture(scope="module")
def plain():
    """SMALL without events, run once for the tests that compare against it."""
    return study.run(cfg_of(SMALL), progress=False)


def test_a_trial_runs_as_without_its_event_up_to_the_event(plain):
    base = plain.arrays
    payload = study.run(cfg_of(PAYLOAD), progress=False).arrays
    np.testing.assert_array_equal(payload["target"], base["target"])  # a payload does not move targets
    s = PAYLOAD_AT
    ran = base["steps"] > s
    assert ran.sum() >= 6
    # The exploration is the same draws, bit for bit; after it, the two programs (a model per step with
    # events, one per chunk without) agree up to XLA's round-off, which DQreg's stopping test grows to
    # ~1e-4 N·m (docs/reproducibility.md), until primitive s runs on the heavier arm.
    explore = SMALL["controller"]["initial_explore"]
    np.testing.assert_array_equal(payload["tau_trace"][:, :explore], base["tau_trace"][:, :explore])
    np.testing.assert_allclose(payload["tau_trace"][:, :s + 1], base["tau_trace"][:, :s + 1], atol=1e-3)
    before = np.abs(payload["pose_trace"][ran, :s] - base["pose_trace"][ran, :s]).max()
    assert before < 1e-4, before
    moved = np.abs(payload["pose_trace"][ran, s] - base["pose_trace"][ran, s]).max(axis=-1)
    print(f"before the event ≤ {before:.2g}; after primitive {s}: ≥ {moved.min():.2g}")
    assert np.all(moved > 10 * before + 1e-5), (moved, before)  # primitive s ran on the heavier arm
    assert "events" not in plain.metrics


ADAPT = {**{k: v for k, v in PAYLOAD.items() if k != "events"}, "controllers": ["kmfdq"],
         "scenarios": [{"name": "none"}, {"name": "payload", "events": PAYLOAD["events"]}]}


@pytest.mark.parametrize("change, key, expected", [
    ({"events": PAYLOAD["events"]}, "events", "give them per scenario"),
    ({"scenarios": []}, "scenarios", "at least one"),
    ({"scenarios": [{"name": "a"}, {"name": "a"}]}, "scenarios[1].name", "used once"),
    ({"scenarios": [{"name": "../x"}]}, "scenarios[0].name", "a directory name"),
    ({"scenarios": [{"name": "a", "events": [{"at": 3, "tool": [1, 2]}]}]},
     "scenarios[0].events[0].tool", "3 coordinates"),
    ({"scenarios": [{"name": "a", "observation": {"noise_orientation_deg": -1}}]},
     "scenarios[0].observation.noise_orientation_deg", "≥ 0"),
    ({"scenarios": [{"name": "a", "set": ["controller.bogus=1"]}]}, "scenarios[0].set", "a setting of the config"),
    ({"scenarios": [{"name": "a", "set": ["task.confirm=0"]}]}, "scenarios[0].set", "≥ 1 looks"),
])
def test_bad_adaptation_config_names_the_key(change, key, expected):
    with pytest.raises(ConfigError) as e:
        config.from_dict(config.AdaptationConfig, {**ADAPT, **change})
    assert str(e.value).startswith(key + ":") and expected in str(e.value), str(e.value)


def test_adaptation_cli_writes_every_scenario_and_controller(tmp_path, plain):

    import yaml

    from support import adaptation  # the CLI under test

    path = tmp_path / "adapt.yaml"
    path.write_text(yaml.safe_dump(ADAPT))
    out = tmp_path / "out"
    m = adaptation.main(["--config", str(path), "--out", str(out)])
    for name in ("config.yaml", "adaptation.json", "adaptation.md", "adaptation.png",
                 "none/kmfdq/metrics.json", "payload/kmfdq/arrays.npz"):
        assert (out / name).is_file(), name
    assert set(m) == {"none", "payload"} and set(m["none"]) == {"kmfdq"}
    assert "events" in m["payload"]["kmfdq"] and "events" not in m["none"]["kmfdq"]
    assert m["none"]["kmfdq"]["success_rate"] == plain.metrics["success_rate"]
    assert m["none"]["kmfdq"]["steps_median"] == plain.metrics["steps_median"]
    table = (out / "adaptation.md").read_text().splitlines()
    assert len(table) == 4 and table[3].startswith("| payload | kmfdq |")
