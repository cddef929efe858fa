"""Tests of kmfdq.algebra.quat: pytransform3d oracles, properties, float32 accuracy, gradients, batching.

Quaternions are (..., 4) = [w, x, y, z]. Ops are jitted once at module level and called with fixed
shapes; the float64 oracle comparisons run under ``jax.enable_x64(True)`` in-process, so they run
in both the default and the ``JAX_ENABLE_X64=1`` session.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import jax
import jax.numpy as jnp
import pytransform3d.batch_rotations as pbr
import pytransform3d.rotations as pr

from kmfdq.algebra import quat
from support import check_derivatives as _check_derivatives

ORACLE_TOL = 1e-12
NQ = 1036  # rows of every batched oracle call (1000 random + specials)


def x64():
    return jax.enable_x64(True)


def _ft():
    return jnp.zeros(()).dtype


def _eps():
    return float(jnp.finfo(_ft()).eps)


def A(x):
    return jnp.asarray(np.asarray(x), _ft())


def N(x):
    return np.asarray(x, float)


def rand_quat(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def np_axis_quat(axis, angle):
    axis = np.asarray(axis, float)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = np.asarray(angle, float)[..., None]
    return np.concatenate([np.cos(angle / 2), np.sin(angle / 2) * axis], -1)


def q_err(a, b):
    """Per-row max-abs difference modulo q ≡ −q."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    return np.minimum(np.abs(a - b).max(-1), np.abs(a + b).max(-1))


SPECIAL = np.array(
    [
        [1, 0, 0, 0],
        [0, 1, 0, 0],
        [0, 0, 1, 0],
        [0, 0, 0, 1],
        [0, 0.6, 0, 0.8],  # 180° about (0.6, 0, 0.8)
        [0, np.sqrt(0.5), 0, np.sqrt(0.5)],  # 180°, Euler gimbal lock (e2 = π/2)
        np_axis_quat([1, 2, 3], np.pi),
        np_axis_quat([1, -1, 0.5], np.pi - 1e-3),
        np_axis_quat([0.3, 0.2, -1], 1e-3),
        np_axis_quat([0, 1, 0], np.pi / 2),  # gimbal lock
        np_axis_quat([0, 1, 0], -np.pi / 2),  # gimbal lock
        np_axis_quat([1, 1, 1], 2.0),
    ]
)
SPECIAL = np.concatenate([SPECIAL, -SPECIAL])


def oracle_quats(seed):
    rng = np.random.default_rng(seed)
    return np.concatenate([rand_quat(rng, NQ - len(SPECIAL)), SPECIAL])


j_mul = jax.jit(quat.mul)
j_conj = jax.jit(quat.conj)
j_inv = jax.jit(quat.inv)
j_to_matrix = jax.jit(quat.to_matrix)
j_from_matrix = jax.jit(quat.from_matrix)
j_from_axis_angle = jax.jit(quat.from_axis_angle)
j_to_axis_angle = jax.jit(quat.to_axis_angle)
j_from_euler = jax.jit(quat.from_euler_xyz)
j_to_euler = jax.jit(quat.to_euler_xyz)
j_slerp = jax.jit(quat.slerp)
j_rotate = jax.jit(quat.rotate)
j_log = jax.jit(quat.log)
j_exp = jax.jit(quat.exp)
j_pow = jax.jit(quat.pow)
j_angle = jax.jit(quat.angle)
j_normalize = jax.jit(quat.normalize)


# ---------------------------------------------------------------------------------------------
# 1. float64 oracle: pytransform3d


def test_mul_inv_oracle(record_metric):
    rng = np.random.default_rng(1)
    p, q = rng.normal(size=(NQ, 4)), rng.normal(size=(NQ, 4))  # not unit: mul is bilinear
    with x64():
        ours = np.asarray(j_mul(p, q))
        inv = np.asarray(j_inv(p))
    ref = np.stack([pr.concatenate_quaternions(a, b) for a, b in zip(p, q)])
    err = np.abs(ours - ref).max()
    ierr = np.abs(np.stack([pr.concatenate_quaternions(a, b) for a, b in zip(p, inv)]) - [1, 0, 0, 0]).max()
    record_metric("quat oracle/mul", err, ORACLE_TOL)
    record_metric("quat oracle/inv·q", ierr, ORACLE_TOL)
    assert err <= ORACLE_TOL and ierr <= ORACLE_TOL


def test_matrix_oracle(record_metric):
    q = oracle_quats(2)
    with x64():
        m = np.asarray(j_to_matrix(q))
        back = np.asarray(j_from_matrix(m))
        # Matrices built by pytransform3d, including traces near −1 (all four Shepperd branches).
        ref_m = pbr.matrices_from_quaternions(q)
        from_ref = np.asarray(j_from_matrix(ref_m))
    err = np.abs(m - ref_m).max()
    ref_q = pbr.quaternions_from_matrices(ref_m)
    ferr = q_err(from_ref, ref_q).max()
    rerr = q_err(back, q).max()
    record_metric("quat oracle/to_matrix", err, ORACLE_TOL)
    record_metric("quat oracle/from_matrix (mod ±)", ferr, ORACLE_TOL)
    record_metric("quat oracle/from_matrix∘to_matrix (mod ±)", rerr, ORACLE_TOL)
    assert err <= ORACLE_TOL and ferr <= ORACLE_TOL and rerr <= ORACLE_TOL
    assert (back[:, 0] >= 0).all()  # documented hemisphere


def test_axis_angle_oracle(record_metric):
    rng = np.random.default_rng(3)
    axis = rng.normal(size=(NQ, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = rng.uniform(0, np.pi, NQ)
    angle[:10] = 0
    angle[10:20] = np.pi
    with x64():
        q = np.asarray(j_from_axis_angle(axis, angle))
        ax2, an2 = (np.asarray(a) for a in j_to_axis_angle(q))
        axm, anm = (np.asarray(a) for a in j_to_axis_angle(-q))  # same rotation
    ref = np.stack([pr.quaternion_from_axis_angle(np.r_[a, t]) for a, t in zip(axis, angle)])
    # pytransform3d normalises an angle of exactly π to a canonical axis direction (giving −q, the
    # same rotation): compare those rows modulo ±, all others exactly.
    err = np.where(angle == np.pi, q_err(q, ref), np.abs(q - ref).max(-1)).max()
    ref_aa = pbr.axis_angles_from_quaternions(ref)
    # Compare rotation vectors; at exactly π the axis is only defined up to sign.
    rv, rvm, rvr = ax2 * an2[:, None], axm * anm[:, None], ref_aa[:, :3] * ref_aa[:, 3:]
    aerr = np.minimum(np.abs(rv - rvr).max(-1),
                      np.where(np.isclose(an2, np.pi, atol=1e-9), np.abs(rv + rvr).max(-1), np.inf))
    aerr = max(aerr.max(), np.abs(rvm - rv).max())
    record_metric("quat oracle/from_axis_angle", err, ORACLE_TOL)
    record_metric("quat oracle/to_axis_angle", aerr, ORACLE_TOL)
    assert err <= ORACLE_TOL and aerr <= ORACLE_TOL
    assert np.all(an2 >= 0) and np.all(an2 <= np.pi * (1 + 4e-16))  # [0, π] up to an ulp


def _Rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _Ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _Rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def euler_sample(seed):
    rng = np.random.default_rng(seed)
    e = np.stack([rng.uniform(-np.pi, np.pi, NQ), rng.uniform(-np.pi / 2, np.pi / 2, NQ),
                  rng.uniform(-np.pi, np.pi, NQ)], -1)
    e[:12, 1] = np.pi / 2  # gimbal lock
    e[12:24, 1] = -np.pi / 2
    e[24:30] = 0
    return e


def test_euler_oracle(record_metric):
    """R = Rx(e1)·Ry(e2)·Rz(e3): vs pytransform3d matrix_from_euler(e, 0, 1, 2, extrinsic=False)
    and vs the explicit matrix product; and the inverse map, including gimbal lock (e2 = ±π/2),
    where only the rotation, not the angles, is unique."""
    e = euler_sample(4)
    with x64():
        q = np.asarray(j_from_euler(e))
        m = np.asarray(j_to_matrix(q))
        e_back = np.asarray(j_to_euler(q))
        q_back = np.asarray(j_from_euler(e_back))
    ref = np.stack([pr.matrix_from_euler(a, 0, 1, 2, extrinsic=False) for a in e])
    expl = np.stack([_Rx(a) @ _Ry(b) @ _Rz(c) for a, b, c in e])
    err = max(np.abs(m - ref).max(), np.abs(m - expl).max())
    rerr = q_err(q_back, q).max()  # the angles returned give back the rotation
    generic = np.abs(np.cos(e[:, 1])) > 1e-3
    aerr = np.abs(e_back[generic] - e[generic]).max()  # and are the same angles away from the lock
    perr = np.abs(e_back[generic]
                  - np.stack([pr.euler_from_matrix(r, 0, 1, 2, extrinsic=False) for r in ref[generic]])).max()
    record_metric("quat oracle/from_euler_xyz", err, ORACLE_TOL)
    record_metric("quat oracle/from_euler∘to_euler (mod ±, incl. gimbal lock)", rerr, ORACLE_TOL)
    record_metric("quat oracle/to_euler_xyz (|cos e2| > 1e-3)", max(aerr, perr), 1e-9)
    assert err <= ORACLE_TOL
    assert rerr <= ORACLE_TOL
    assert aerr <= 1e-9 and perr <= 1e-9


@pytest.mark.parametrize("t", [0.0, 0.25, 0.5, 0.9, 1.0])
def test_slerp_oracle(t, record_metric):
    rng = np.random.default_rng(5)
    p, q = oracle_quats(6), rand_quat(rng, NQ)
    with x64():
        ours = np.asarray(j_slerp(p, q, np.full(NQ, t)))
    ref = np.stack([pr.quaternion_slerp(a, b, t, shortest_path=True) for a, b in zip(p, q)])
    err = np.abs(ours - ref).max()
    record_metric("quat oracle/slerp", err, ORACLE_TOL)
    assert err <= ORACLE_TOL


def test_rotate_oracle(record_metric):
    q = oracle_quats(7)
    v = np.random.default_rng(8).uniform(-3, 3, size=(NQ, 3))
    with x64():
        ours = np.asarray(j_rotate(q, v))
        m = np.asarray(j_to_matrix(q))
    ref = np.stack([pr.q_prod_vector(a, b) for a, b in zip(q, v)])
    err = max(np.abs(ours - ref).max(), np.abs(ours - np.einsum("nij,nj->ni", m, v)).max())
    record_metric("quat oracle/rotate", err, ORACLE_TOL)
    assert err <= ORACLE_TOL


def test_log_exp_pow_oracle(record_metric):
    """log/exp of unit quaternions vs pytransform3d's compact axis-angle (log q = (0, θn/2) for the
    w ≥ 0 representative), and of non-unit ones vs the closed forms; pow vs from_axis_angle."""
    rng = np.random.default_rng(9)
    q = oracle_quats(10)
    qc = np.where(q[:, :1] < 0, -q, q)
    scale = rng.uniform(0.5, 2, (NQ, 1))
    with x64():
        lq = np.asarray(j_log(qc))
        lqs = np.asarray(j_log(qc * scale))
        eq = np.asarray(j_exp(lq))
        v = rng.normal(size=(NQ, 4))
        ev = np.asarray(j_exp(v))
        c = rng.uniform(-2, 2, NQ)
        pq = np.asarray(j_pow(qc, c))
    ref = 0.5 * np.stack([pr.compact_axis_angle_from_quaternion(a) for a in qc])
    # At exactly 180° (w = 0) the log is two-valued (±θn/2) and pytransform3d's norm_axis_angle
    # picks its own sign: accept either there; everywhere else the comparison is exact.
    amb = qc[:, 0] == 0
    assert amb.sum() >= 4
    err = max(
        np.abs(lq[~amb, 1:] - ref[~amb]).max(),
        np.minimum(np.abs(lq[amb, 1:] - ref[amb]), np.abs(lq[amb, 1:] + ref[amb])).max(),
        np.abs(lq[:, 0]).max(),
    )
    serr = max(np.abs(lqs[:, 1:] - lq[:, 1:]).max(), np.abs(lqs[:, 0] - np.log(scale[:, 0])).max())
    rexp = np.stack([pr.quaternion_from_compact_axis_angle(2 * a) for a in lq[:, 1:]])
    # (pytransform3d re-normalises an angle of exactly π to its own axis sign: mod ± there.)
    eerr = max(np.where(amb, q_err(eq, rexp), np.abs(eq - rexp).max(-1)).max(), np.abs(eq - qc).max())
    th = np.linalg.norm(v[:, 1:], axis=-1)
    ev_ref = np.exp(v[:, :1]) * np.concatenate([np.cos(th)[:, None], v[:, 1:] * (np.sin(th) / th)[:, None]], -1)
    eerr = max(eerr, np.abs(ev - ev_ref).max() / np.exp(v[:, 0]).max())
    aa = pbr.axis_angles_from_quaternions(qc)
    # pytransform3d normalises the angle θc into [0, π], which negates the quaternion when |θc| > π:
    # compare modulo ±; at exactly 180° (two-valued axis) accept either axis sign.
    pref = np.stack([pr.quaternion_from_axis_angle(np.r_[a[:3], a[3] * ci]) for a, ci in zip(aa, c)])
    pflip = np.stack([pr.quaternion_from_axis_angle(np.r_[-a[:3], a[3] * ci]) for a, ci in zip(aa, c)])
    perr = q_err(pq, pref)
    perr = np.where(amb, np.minimum(perr, q_err(pq, pflip)), perr).max()
    record_metric("quat oracle/log", max(err, serr), ORACLE_TOL)
    record_metric("quat oracle/exp", eerr, ORACLE_TOL)
    record_metric("quat oracle/pow", perr, ORACLE_TOL)
    assert max(err, serr) <= ORACLE_TOL and eerr <= ORACLE_TOL and perr <= ORACLE_TOL


# ---------------------------------------------------------------------------------------------
# 2. hypothesis properties (ambient dtype)

_coord = st.floats(-1, 1, allow_nan=False, allow_infinity=False)
_random = st.tuples(_coord, _coord, _coord, _coord).filter(lambda q: sum(c * c for c in q) > 1e-2)
quats = st.one_of(_random, st.sampled_from([tuple(s) for s in SPECIAL])).map(
    lambda q: np.asarray(q, float) / np.linalg.norm(q))
vectors = st.tuples(*[st.floats(-3, 3, allow_nan=False, allow_infinity=False)] * 3).map(np.asarray)


def _tol(k=100.0, scale=1.0):
    return k * _eps() * (1 + scale)


@given(quats, quats)
def test_slerp_properties(p, q):
    P, Q = A(p), A(q)
    tol = _tol(200)
    np.testing.assert_allclose(N(j_slerp(P, Q, A(0.0))), N(P), atol=tol, rtol=0)
    assert q_err(N(j_slerp(P, Q, A(1.0))), q) <= tol
    # Constant angular speed along the shortest arc.
    ts = np.linspace(0, 1, 7)
    m = [j_slerp(P, Q, A(t)) for t in ts]
    steps = np.array([float(j_angle(j_mul(j_conj(a), b))) for a, b in zip(m[:-1], m[1:])])
    assert np.abs(steps - steps[0]).max() <= 10 * tol
    total = float(j_angle(j_mul(j_conj(P), Q)))
    assert abs(steps.sum() - total) <= 10 * tol + 4 * np.sqrt(_eps()) * (total > np.pi - 1e-3)
    for a in m:
        assert abs(np.linalg.norm(N(a)) - 1) <= tol


@given(quats, vectors)
def test_rotate_and_matrix(q, v):
    Q, V = A(q), A(v)
    tol = _tol(100, 3)
    r = N(j_rotate(Q, V))
    m = N(j_to_matrix(Q))
    np.testing.assert_allclose(r, m @ v, atol=tol, rtol=0)
    np.testing.assert_allclose(np.linalg.norm(r), np.linalg.norm(v), atol=tol, rtol=0)
    np.testing.assert_allclose(m @ m.T, np.eye(3), atol=tol, rtol=0)
    assert abs(np.linalg.det(m) - 1) <= tol
    assert q_err(N(j_from_matrix(A(m))), q) <= _tol(100)
    # −q is the same rotation.
    np.testing.assert_allclose(N(j_rotate(-Q, V)), r, atol=tol, rtol=0)


@given(quats)
def test_log_exp_axis_angle_euler_roundtrips(q):
    """exp∘log = id (exactly, not only as a rotation; at q = −1 as a rotation, see
    test_log_at_minus_one); axis-angle and Euler round trips give back the rotation."""
    Q = A(q)
    tol = _tol(200)
    if float(jnp.sum(Q[1:] ** 2)) > 0:  # |v|² does not underflow: see test_log_at_minus_one
        np.testing.assert_allclose(N(j_exp(j_log(Q))), N(Q), atol=tol, rtol=0)
    assert q_err(N(j_exp(j_log(Q))), q) <= tol
    axis, angle = j_to_axis_angle(Q)
    assert q_err(N(j_from_axis_angle(axis, angle)), q) <= tol
    assert 0 <= float(angle) <= np.pi + tol
    np.testing.assert_allclose(float(angle), float(j_angle(Q)), atol=10 * np.sqrt(_eps()) * (float(angle) > 3.1) + tol)
    e = j_to_euler(Q)
    assert q_err(N(j_from_euler(e)), q) <= tol
    assert abs(float(e[1])) <= np.pi / 2 + tol


def test_log_at_minus_one():
    """Next to q = −1 (a 2π rotation) the log is singular, but exp∘log still gives back q.

    log(−1) itself returns 0 (any (0, πn) would be a log), so exp(log(−1)) = +1, the same rotation.
    Just off −1, v·φ/|v| → π·v/|v| is well conditioned and must be evaluated as such: an earlier
    clamp |v|² ≥ eps made exp(log q) a wrong rotation (off by up to π) for |v| < eps^½.
    """
    np.testing.assert_array_equal(N(j_exp(j_log(A([-1.0, 0, 0, 0])))), [1, 0, 0, 0])
    eps = _eps()
    tiny = float(jnp.finfo(_ft()).tiny)
    for s in (10 * np.sqrt(tiny), 1e-12, 0.5 * eps, 2 * eps, 1e-5, 0.3 * np.sqrt(eps), 1e-2):
        q = np.array([-np.sqrt(1 - s * s), s, 0, 0])
        np.testing.assert_allclose(N(j_exp(j_log(A(q)))), N(A(q)), atol=_tol(200), rtol=0)
    # Where |v|² underflows to 0, q is treated as −1: exp∘log is then the same rotation (+1).
    q = np.array([-1.0, 1e-3 * np.sqrt(tiny), 0, 0])
    assert q_err(N(j_exp(j_log(A(q)))), q) <= _tol(200)


@given(st.tuples(*[st.floats(-0.5, 0.5, allow_nan=False, allow_infinity=False)] * 4), st.floats(0.1, 10))
def test_normalize(q, k):
    q = np.asarray(q)
    out = N(j_normalize(A(k * q)))
    if np.linalg.norm(q) > 1e-3:
        np.testing.assert_allclose(np.linalg.norm(out), 1, atol=_tol())
        np.testing.assert_allclose(out, q / np.linalg.norm(q), atol=_tol(1000))
    if not q.any():
        np.testing.assert_array_equal(out, [1, 0, 0, 0])


# ---------------------------------------------------------------------------------------------
# 3. float32 near the identity


def test_float32_near_identity(record_metric):
    """quat.log/exp/slerp/to_axis_angle in float32 for angles 1e-8 … 1e-2 rad vs numpy float64,
    relative to max(1, |reference|) (norms over the components)."""
    rng = np.random.default_rng(11)
    ang = np.logspace(-8, -2, NQ)
    ax = rng.normal(size=(NQ, 3))
    ax /= np.linalg.norm(ax, axis=-1, keepdims=True)
    q = np_axis_quat(ax, ang).astype(np.float32)
    q64 = q.astype(np.float64)
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    s = np.linalg.norm(q64[:, 1:], axis=-1)
    ref_log = np.concatenate([0.5 * np.log(np.sum(q64**2, -1))[:, None],
                              q64[:, 1:] * (np.arctan2(s, q64[:, 0]) / s)[:, None]], -1)

    def rel(a, b):
        a, b = np.asarray(a, float), np.asarray(b, float)
        return float((np.linalg.norm(a - b, axis=-1) / np.maximum(1, np.linalg.norm(b, axis=-1))).max())

    errs = {"log": rel(j_log(f32(q)), ref_log)}
    v = ref_log.astype(np.float32)
    th = np.linalg.norm(v[:, 1:].astype(float), axis=-1)
    errs["exp"] = rel(j_exp(f32(v)), np.exp(v[:, :1].astype(float))
                      * np.concatenate([np.cos(th)[:, None], v[:, 1:] * (np.sin(th) / th)[:, None]], -1))
    p = np.roll(q, 1, 0)
    with x64():
        sref = np.asarray(j_slerp(p.astype(np.float64), q64, np.full(NQ, 0.3)))
    errs["slerp"] = rel(j_slerp(f32(p), f32(q), f32(np.full(NQ, 0.3))), sref)
    axis, angle = j_to_axis_angle(f32(q))
    errs["to_axis_angle (angle, relative)"] = float(
        np.abs(np.asarray(angle, float) / (2 * np.arctan2(s, q64[:, 0])) - 1).max())
    for k, e in errs.items():
        record_metric(f"quat float32 near identity/{k}", e, 1e-6)
    assert max(errs.values()) <= 1e-6, errs


# ---------------------------------------------------------------------------------------------
# 4. gradients finite at the identity, 180°, w = 0, q vs −q


def _grad_quats():
    return SPECIAL  # identity, 180° (w = 0 literal and via cos(π/2)), gimbal lock, small, both signs


def _pairs():
    q = _grad_quats()
    gen = np_axis_quat([0.2, 0.9, -0.3], 0.8)
    partners = [q, -q, np.broadcast_to([1.0, 0, 0, 0], q.shape), np.broadcast_to(gen, q.shape), np.roll(q, 1, 0)]
    return np.concatenate([q] * len(partners)), np.concatenate(partners)


def _matrices():
    m = np.stack([pr.matrix_from_quaternion(a) for a in _grad_quats()])
    exact = np.array([np.eye(3), np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1]),
                      [[0, 0, 1], [0, -1, 0], [1, 0, 0.0]]])
    return np.concatenate([m, exact])


def _log_points():
    q = _grad_quats()
    with x64():
        lq = np.asarray(j_log(q))
    return np.concatenate([lq, [[0, 0, 0, 0], [0.3, 0, 0, 0], [0, np.pi / 2, 0, 0], [0, 0, np.pi, 0], [0, 1e-7, 0, 0]]])


QUAT_GRAD_CASES = {
    "quat.log": lambda: (quat.log, (_grad_quats(),)),
    "quat.exp": lambda: (quat.exp, (_log_points(),)),
    "quat.pow": lambda: (quat.pow, (_grad_quats(), np.resize([0.0, 0.37, 1.0, 2.0, -0.5], len(_grad_quats())))),
    "quat.slerp": lambda: (quat.slerp, (*_pairs(), np.resize([0.0, 0.3, 1.0], len(_pairs()[0])))),
    "quat.to_axis_angle": lambda: (quat.to_axis_angle, (_grad_quats(),)),
    "quat.angle": lambda: (quat.angle, (_grad_quats(),)),
    "quat.from_matrix": lambda: (quat.from_matrix, (_matrices(),)),
    "quat.to_euler_xyz": lambda: (quat.to_euler_xyz, (_grad_quats(),)),
    "quat.rotate": lambda: (quat.rotate, (_grad_quats(), np.resize([0.3, -1.0, 2.0], (len(_grad_quats()), 3)))),
    "quat.normalize": lambda: (quat.normalize, (np.concatenate([_grad_quats() * 2.0, np.zeros((1, 4))]),)),
}


@pytest.mark.parametrize("name", list(QUAT_GRAD_CASES))
def test_gradients_finite(name):
    f, args = QUAT_GRAD_CASES[name]()
    _check_derivatives(name, f, args)


# ---------------------------------------------------------------------------------------------
# 5. batch shapes (), (5,), (2, 3), vmap and jit


def _all_ops(q, p, t, v, m, e, aa):
    axis, angle = quat.to_axis_angle(q)
    return {
        "mul": quat.mul(q, p), "conj": quat.conj(q), "inv": quat.inv(q), "norm": quat.norm(q),
        "normalize": quat.normalize(2 * q), "exp": quat.exp(p), "log": quat.log(q), "pow": quat.pow(q, t),
        "slerp": quat.slerp(q, p, t), "rotate": quat.rotate(q, v), "from_axis_angle": quat.from_axis_angle(aa, t),
        "axis": axis, "angle": angle, "angle2": quat.angle(q), "to_matrix": quat.to_matrix(q),
        "from_matrix": quat.from_matrix(m), "from_euler": quat.from_euler_xyz(e), "to_euler": quat.to_euler_xyz(q),
    }


_j_all_ops = jax.jit(_all_ops)
_j_vmap_all_ops = jax.jit(jax.vmap(_all_ops))


@pytest.mark.parametrize("shape", [(), (5,), (2, 3)], ids=str)
def test_batch_shapes(shape, record_metric):
    rng = np.random.default_rng(len(shape) * 5 + sum(shape))
    n = int(np.prod(shape))
    q = rand_quat(rng, n)
    axis = rng.normal(size=(n, 3))
    args = (
        q, rand_quat(rng, n), rng.uniform(-1, 2, n), rng.uniform(-1, 1, (n, 3)),
        pbr.matrices_from_quaternions(rand_quat(rng, n)), rng.uniform(-1.5, 1.5, (n, 3)),
        axis / np.linalg.norm(axis, axis=-1, keepdims=True),
    )
    args = tuple(A(a.reshape(shape + a.shape[1:])) for a in args)
    flat = [a.reshape((n,) + a.shape[len(shape) :]) for a in args]
    per = [_j_all_ops(*(a[i] for a in flat)) for i in range(n)]
    ref = {k: np.stack([np.asarray(p[k]) for p in per]).reshape(shape + per[0][k].shape) for k in per[0]}
    outs = {"jit": _j_all_ops(*args)}
    if len(shape) == 1:
        outs["jit(vmap)"] = _j_vmap_all_ops(*args)
    if shape == ():
        outs["eager"] = _all_ops(*args)
    worst = 0.0
    for how, out in outs.items():
        for k, val in out.items():
            val, want = np.asarray(val), ref[k]
            assert val.shape == want.shape and val.dtype == want.dtype, (how, k)
            err = float(np.abs(val - want).max() / (1 + np.abs(want).max()) / _eps())
            worst = max(worst, err)
            assert err <= 8, (how, k, shape, err)
    record_metric("quat batching/max diff vs unbatched (ulps)", worst, 8)
