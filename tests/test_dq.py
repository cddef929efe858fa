"""Tests of kmfdq.algebra.dq: pytransform3d oracles, algebraic properties, float32 accuracy, gradients, batching.

Layout and conventions are the library's: (..., 8) = [real(4), dual(4)], pose = r + ε/2·t·r.
Every op is jitted once at module level and called with fixed shapes, so hypothesis examples never
retrace. The float64 oracle comparisons run under ``jax.enable_x64(True)`` in-process, so they run
in the default (float32) session as well as with ``JAX_ENABLE_X64=1``; the property tests use the
ambient dtype with tolerances scaled by its machine epsilon.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import jax
import jax.numpy as jnp
import pytransform3d.trajectories as ptr
import pytransform3d.transformations as pt

from kmfdq.algebra import dq, quat
from support import check_derivatives as _check_derivatives

ORACLE_TOL = 1e-12  # max abs error against pytransform3d in float64
F32_TOL = 1e-6  # float32 near the identity, relative to max(1, |reference|)


def x64():
    return jax.enable_x64(True)


def _ft():
    """The ambient float dtype (float32, or float64 under JAX_ENABLE_X64=1)."""
    return jnp.zeros(()).dtype


def _eps():
    return float(jnp.finfo(_ft()).eps)


# ---------------------------------------------------------------------------------------------
# numpy float64 helpers (independent of the library)


def np_qmul(p, q):
    pw, px, py, pz = np.moveaxis(np.asarray(p, float), -1, 0)
    qw, qx, qy, qz = np.moveaxis(np.asarray(q, float), -1, 0)
    return np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        -1,
    )


def np_qconj(q):
    return np.asarray(q, float) * np.array([1, -1, -1, -1.0])


def np_from_rt(r, t):
    r = np.asarray(r, float)
    t = np.asarray(t, float)
    tq = np.concatenate([np.zeros(t.shape[:-1] + (1,)), t], -1)
    return np.concatenate([r, 0.5 * np_qmul(tq, r)], -1)


def np_translation(x):
    return 2 * np_qmul(x[..., 4:], np_qconj(x[..., :4]))[..., 1:]


def np_axis_quat(axis, angle):
    axis = np.asarray(axis, float)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = np.asarray(angle, float)[..., None]
    return np.concatenate([np.cos(angle / 2), np.sin(angle / 2) * axis], -1)


def rand_quat(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def rand_pose(rng, n, tmax=2.0):
    return np_from_rt(rand_quat(rng, n), rng.uniform(-tmax, tmax, size=(n, 3)))


def pose_err(a, b):
    """Max-abs difference of two pose arrays modulo the double cover x ≡ −x, per row."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    return np.minimum(np.abs(a - b).max(-1), np.abs(a + b).max(-1))


def special_poses(rng):
    """Poses the random sample rarely hits: identity and 180° rotations, pure translations, both signs."""
    rots = [
        [1, 0, 0, 0],
        [0, 1, 0, 0],  # exactly 180° about x (w = 0)
        [0, 0, 0.6, 0.8],
        np_axis_quat([1, 2, 3], np.pi),  # 180° through cos(π/2) ≈ 6e-17
        np_axis_quat([1, -1, 0.5], np.pi - 1e-3),
        np_axis_quat([0.3, 0.2, -1], 0.05),
    ]
    ts = [[0, 0, 0], [0.3, -1.2, 0.7], rng.uniform(-2, 2, 3)]
    out = [np_from_rt(r, t) for r in rots for t in ts]
    out = np.array(out)
    return np.concatenate([out, -out])


# Every batched (oracle, float32) call uses NB rows, so each jitted op compiles once per dtype.
N_SPECIAL = 36
NB = 1000 + N_SPECIAL


def oracle_sample(seed):
    """NB poses: 1000 uniformly random ones and the special_poses."""
    rng = np.random.default_rng(seed)
    sp = special_poses(rng)
    assert len(sp) == N_SPECIAL
    return np.concatenate([rand_pose(rng, NB - N_SPECIAL), sp])


# ---------------------------------------------------------------------------------------------
# jitted ops (traced once per dtype and shape)

j_mul = jax.jit(dq.mul)
j_inv = jax.jit(dq.inv)
j_conj = jax.jit(dq.conj)
j_point = jax.jit(dq.transform_point)
j_log = jax.jit(dq.log)
j_exp = jax.jit(dq.exp)
j_pow = jax.jit(dq.pow)
j_sclerp = jax.jit(dq.sclerp)
j_canon = jax.jit(dq.canonical)
j_dist = jax.jit(dq.dist)
j_dist_sq = jax.jit(dq.dist_sq)
j_scale = jax.jit(dq.scale)
j_translation = jax.jit(dq.translation)
j_rotation = jax.jit(dq.rotation)
j_qaxis_angle = jax.jit(quat.to_axis_angle)
j_qfrom_axis_angle = jax.jit(quat.from_axis_angle)
j_qangle = jax.jit(quat.angle)


# ---------------------------------------------------------------------------------------------
# 1. float64 oracle: pytransform3d


def test_mul_oracle(record_metric):
    rng = np.random.default_rng(10)
    a, b = oracle_sample(11), oracle_sample(12)
    # mul is bilinear: also compare on arbitrary (non-unit) 8-vectors. unit=False keeps
    # pytransform3d from renormalising (which would hide errors).
    ga, gb = rng.normal(size=(NB, 8)), rng.normal(size=(NB, 8))
    with x64():
        ours = np.concatenate([np.asarray(j_mul(a, b)), np.asarray(j_mul(ga, gb))])
    a, b = np.concatenate([a, ga]), np.concatenate([b, gb])
    ref = np.stack([pt.concatenate_dual_quaternions(u, v, unit=False) for u, v in zip(a, b)])
    err = np.abs(ours - ref).max()
    record_metric("oracle/mul", err, ORACLE_TOL)
    assert err <= ORACLE_TOL


def test_inv_oracle(record_metric):
    x = oracle_sample(20)
    with x64():
        inv, conj = np.asarray(j_inv(x)), np.asarray(j_conj(x))
        # General (non-unit, p ≠ 0) dual quaternions: x·x⁻¹ = x⁻¹·x = 1.
        g = np.random.default_rng(21).normal(size=(NB, 8))
        g[:, :4] += np.sign(g[:, :1]) * np.array([1, 0, 0, 0])  # keep |p| away from 0
        ginv = np.asarray(j_inv(g))
    ref = np.stack([pt.dq_q_conj(u, unit=False) for u in x])  # the inverse of a unit DQ
    err = max(np.abs(inv - ref).max(), np.abs(conj - ref).max())
    one = np.array([1.0, 0, 0, 0, 0, 0, 0, 0])
    gerr = max(
        np.abs(np.stack([pt.concatenate_dual_quaternions(u, v, unit=False) for u, v in zip(g, ginv)]) - one).max(),
        np.abs(np.stack([pt.concatenate_dual_quaternions(v, u, unit=False) for u, v in zip(g, ginv)]) - one).max(),
    )
    record_metric("oracle/inv", err, ORACLE_TOL)
    record_metric("oracle/inv(non-unit)·x", gerr, ORACLE_TOL)
    assert err <= ORACLE_TOL and gerr <= ORACLE_TOL


def test_transform_point_oracle(record_metric):
    x = oracle_sample(30)
    v = np.random.default_rng(31).uniform(-3, 3, size=(len(x), 3))
    with x64():
        ours = np.asarray(j_point(x, v))
    # The batched version does not renormalise; it evaluates x·(1 + εv)·x̄ (the quaternion-dual
    # conjugate), a different formula from ours (r·v·r* + t).
    ref = ptr.batch_dq_prod_vector(x, v)
    err = np.abs(ours - ref).max()
    record_metric("oracle/transform_point", err, ORACLE_TOL)
    assert err <= ORACLE_TOL


def _exp_coords_from_screw(qs, s, h, theta):
    """pytransform3d's exponential coordinates Sθ = (ωθ, vθ) from its screw parameters."""
    inf = np.isinf(h)
    h_ = np.where(inf, 0.0, h)
    omega = np.where(inf[:, None], 0.0, s)
    v = np.where(inf[:, None], s, np.cross(qs, s) + h_[:, None] * s)
    return np.concatenate([omega, v], -1) * theta[:, None]


def _screw_from_exp_coords(Stheta):
    """pytransform3d's screw parameters (q, s, h, θ) of exponential coordinates, row by row."""
    params = [pt.screw_axis_from_exponential_coordinates(S) for S in Stheta]
    screw = [pt.screw_parameters_from_screw_axis(S) for S, _ in params]
    qs, s, h = (np.array(c) for c in zip(*screw))
    return qs, s, h, np.array([th for _, th in params])


def test_log_oracle(record_metric):
    """The screw log is half pytransform3d's exponential coordinates: log x = ½(0, ωθ) + ε½(0, vθ).

    With x = cos(θ̂/2) + ŝ sin(θ̂/2), θ̂ = θ + εd, ŝ = s + ε(p × s), the log is θ̂ŝ/2 =
    ½θs + ε½(d s + θ p × s), and pytransform3d's Sθ = (sθ, (p × s + h s)θ) with d = hθ: exact.
    pytransform3d takes the shortest screw (angle in [0, π]); our log of a DQ with a negative
    real scalar is the other branch of the double cover (the long way round), so the inputs are
    canonicalised (w ≥ 0) first.
    """
    x = oracle_sample(40)
    with x64():
        xc = np.asarray(j_canon(x))
        ours = np.asarray(j_log(xc))
    ref = 0.5 * _exp_coords_from_screw(*ptr.screw_parameters_from_dual_quaternions(xc))
    # At exactly 180° (w = 0) the screw log is two-valued (axis ±s); pytransform3d's
    # norm_axis_angle picks its own sign there. Those rows are checked as logs of the pose
    # (pytransform3d's exp of our log gives back x, modulo ±) and for the same |rotation part|.
    amb = xc[:, 0] == 0
    err = max(np.abs(ours[~amb][:, [1, 2, 3, 5, 6, 7]] - ref[~amb]).max(), np.abs(ours[:, [0, 4]]).max())
    back = ptr.dual_quaternions_from_screw_parameters(*_screw_from_exp_coords(2 * ours[amb][:, [1, 2, 3, 5, 6, 7]]))
    err = max(err, pose_err(back, xc[amb]).max(), np.abs(np.abs(ours[amb][:, 1:4]) - np.abs(ref[amb][:, :3])).max())
    assert amb.sum() >= 6
    # Independent path through the 4×4 matrix log (less accurate near 180°, so only where w > 0.1).
    ok = xc[:, 0] > 0.1
    mref = 0.5 * np.stack([pt.exponential_coordinates_from_transform(pt.transform_from_dual_quaternion(u))
                           for u in xc[ok]])
    merr = np.abs(ours[ok][:, [1, 2, 3, 5, 6, 7]] - mref).max()
    record_metric("oracle/log", err, ORACLE_TOL)
    record_metric("oracle/log(matrix path)", merr, ORACLE_TOL)
    assert err <= ORACLE_TOL and merr <= ORACLE_TOL


def test_exp_oracle(record_metric):
    """exp of pure DQs ξ = (0, a) + ε(0, b) against pytransform3d's screw → DQ map, with Sθ = 2(a, b).

    Rotation angles 2|a| cover [0, 2π) (both branches of the double cover), plus a = 0 (pure
    translations) and b = 0. The comparison is exact (no ± ambiguity): both are exponentials.
    """
    rng = np.random.default_rng(50)
    n = NB
    a = rng.normal(size=(n, 3))
    a *= (rng.uniform(0, np.pi, n) / np.linalg.norm(a, axis=-1))[:, None]
    b = rng.uniform(-1, 1, size=(n, 3))
    # The last N_SPECIAL rows: pure translations (a = 0), pure rotations (b = 0), exactly 180°.
    k = n - N_SPECIAL
    a[k : k + 12] = 0
    b[k + 12 : k + 24] = 0
    a[k + 24 :] *= (np.pi / 2) / np.linalg.norm(a[k + 24 :], axis=-1, keepdims=True)
    xi = np.concatenate([np.zeros((n, 1)), a, np.zeros((n, 1)), b], -1)
    with x64():
        ours = np.asarray(j_exp(xi))
    ref = ptr.dual_quaternions_from_screw_parameters(*_screw_from_exp_coords(2 * np.concatenate([a, b], -1)))
    err = np.abs(ours - ref).max()
    record_metric("oracle/exp", err, ORACLE_TOL)
    assert err <= ORACLE_TOL


AMBIGUOUS_W = 1e-9  # |w| below this: (within rounding of) exactly 180°, two shortest screws


def _pt_power_both_branches(x, c):
    """pytransform3d's power of x, and the same with the screw axis reversed, (s, h) → (−s, −h).

    At a rotation of exactly 180° the shortest screw is two-valued (about s or −s); pytransform3d
    picks one by the sign of the rounded w and its norm_axis_angle convention, ours by
    dq.canonical. Within AMBIGUOUS_W of 180° either branch is a correct answer, so the check there
    accepts the nearer of the two (both computed by pytransform3d).
    """
    qs, s, h, theta = ptr.screw_parameters_from_dual_quaternions(x)
    a = ptr.dual_quaternions_from_screw_parameters(qs, s, h, theta * c)
    b = ptr.dual_quaternions_from_screw_parameters(qs, -s, -h, theta * c)
    return a, b


def _branch_err(ours, x, c, exact=True):
    """Per-row error of ours against pytransform3d's power, either branch where ambiguous."""
    a, b = _pt_power_both_branches(x, c)
    err = (lambda u, v: np.abs(u - v).max(-1)) if exact else pose_err
    e = err(ours, a)
    amb = np.abs(x[:, 0]) < AMBIGUOUS_W
    return np.where(amb, np.minimum(e, err(ours, b)), e), amb


@pytest.mark.parametrize("c", [-1.5, -0.5, 0.0, 0.3, 1.0, 2.5])
def test_pow_oracle(c, record_metric):
    """pow against pytransform3d's batched power (no renormalisation).

    pytransform3d's power goes through screw parameters with the angle in [0, π] (shortest screw),
    which is our pow of the canonical (w ≥ 0) representative; for w < 0 ours is the other branch.
    Exact agreement is therefore checked on canonical inputs, and for integer exponents, where both
    branches give the same pose, on the raw inputs modulo ±. At exactly 180° see
    _pt_power_both_branches.
    """
    x = oracle_sample(60)
    cs = np.full(len(x), c)
    with x64():
        xc = np.asarray(j_canon(x))
        ours = np.asarray(j_pow(xc, cs))
        raw = np.asarray(j_pow(x, cs))
    e, amb = _branch_err(ours, xc, cs)
    assert amb.sum() >= 6
    err = e.max()
    record_metric("oracle/pow", err, ORACLE_TOL)
    assert err <= ORACLE_TOL
    if float(c).is_integer():
        # Not near w = −1 (a 2π screw), where the long-way log is singular (see
        # test_log_at_minus_identity_is_singular).
        keep = x[:, 0] > -0.9
        rerr = _branch_err(raw[keep], xc[keep], cs[keep], exact=False)[0].max()
        record_metric("oracle/pow(raw, integer c, mod ±)", rerr, ORACLE_TOL)
        assert rerr <= ORACLE_TOL


def sclerp_sample(seed):
    """Pairs (p, q): random, plus q = ±p·δ for δ identity, 180°, near-180°, small, pure translation."""
    rng = np.random.default_rng(seed)
    sp = special_poses(rng)
    p, q = rand_pose(rng, NB - len(sp)), rand_pose(rng, NB - len(sp))
    base = rand_pose(rng, len(sp))
    p = np.concatenate([p, base])
    q = np.concatenate([q, np.asarray(np_dq_mul(base, sp))])
    return p, q


def np_dq_mul(a, b):
    return np.concatenate([np_qmul(a[..., :4], b[..., :4]),
                           np_qmul(a[..., :4], b[..., 4:]) + np_qmul(a[..., 4:], b[..., :4])], -1)


@pytest.mark.parametrize("t", [0.0, 0.25, 0.5, 0.9, 1.0])
def test_sclerp_oracle(t, record_metric):
    """ScLERP against pytransform3d's batched dual_quaternions_sclerp, modulo ±.

    pytransform3d's power already takes the shortest screw of p*q whatever its sign, so the two
    agree exactly except, at t = 1, for the sign of the result; poses are compared modulo ±. Where
    the relative rotation is within rounding of 180° (|w| < AMBIGUOUS_W), both shortest screws are
    accepted: p·(p*q)^t for either branch, all computed by pytransform3d.
    """
    p, q = sclerp_sample(70)
    ts = np.full(len(p), t)
    with x64():
        ours = np.asarray(j_sclerp(p, q, ts))
    ref = ptr.dual_quaternions_sclerp(p, q, ts)
    e = pose_err(ours, ref)
    diff = ptr.batch_concatenate_dual_quaternions(ptr.batch_dq_q_conj(p), q)
    amb = np.abs(diff[:, 0]) < AMBIGUOUS_W
    assert amb.sum() >= 6
    other = ptr.batch_concatenate_dual_quaternions(p, _pt_power_both_branches(diff, ts)[1])
    e = np.where(amb, np.minimum(e, pose_err(ours, other)), e)
    err = e.max()
    record_metric("oracle/sclerp", err, ORACLE_TOL)
    assert err <= ORACLE_TOL


# ---------------------------------------------------------------------------------------------
# 2. hypothesis properties, in the ambient dtype

_coord = st.floats(-1, 1, allow_nan=False, allow_infinity=False)
_random_rot = st.tuples(_coord, _coord, _coord, _coord).filter(lambda q: sum(c * c for c in q) > 1e-2)
_axis = st.tuples(_coord, _coord, _coord).filter(lambda v: sum(c * c for c in v) > 1e-2)
_SPECIAL_ROTS = [
    (1, 0, 0, 0),
    (-1, 0, 0, 0),
    (0, 1, 0, 0),
    (0, 0, -0.6, 0.8),
    tuple(np_axis_quat([1, 2, 3], np.pi)),
    tuple(np_axis_quat([1, 2, 3], np.pi - 1e-4)),
    tuple(-np_axis_quat([-1, 0, 2], np.pi - 1e-4)),
]
_small_rot = st.builds(
    lambda ax, e, sign: tuple(sign * np_axis_quat(ax, 10.0**e)),
    _axis,
    st.floats(-8, -1),
    st.sampled_from([1, -1]),
)
rotations = st.one_of(_random_rot, st.sampled_from(_SPECIAL_ROTS), _small_rot).map(
    lambda q: np.asarray(q, float) / np.linalg.norm(q)
)
translations = st.one_of(
    st.just((0.0, 0.0, 0.0)),
    st.tuples(*[st.floats(-2, 2, allow_nan=False, allow_infinity=False)] * 3),
).map(lambda t: np.asarray(t, float))
poses = st.builds(np_from_rt, rotations, translations)
exponents = st.floats(-2, 2, allow_nan=False, allow_infinity=False)


def A(x):
    """numpy float64 → array in the ambient dtype."""
    return jnp.asarray(np.asarray(x), _ft())


def N(x):
    return np.asarray(x, float)


def _tol(*xs, k=100.0):
    """k·eps·(1 + largest magnitude among the inputs)."""
    return k * _eps() * (1 + max(float(np.abs(np.asarray(x)).max()) for x in xs))


ID = np.array([1.0, 0, 0, 0, 0, 0, 0, 0])


@given(poses, poses, poses)
def test_group_axioms(a, b, c):
    A_, B_, C_ = A(a), A(b), A(c)
    tol = _tol(a, b, c)
    np.testing.assert_allclose(N(j_mul(j_mul(A_, B_), C_)), N(j_mul(A_, j_mul(B_, C_))), atol=tol, rtol=0)
    I = A(ID)
    np.testing.assert_allclose(N(j_mul(I, A_)), N(A_), atol=tol, rtol=0)
    np.testing.assert_allclose(N(j_mul(A_, I)), N(A_), atol=tol, rtol=0)
    for inv in (j_inv(A_), j_conj(A_)):
        np.testing.assert_allclose(N(j_mul(A_, inv)), ID, atol=tol, rtol=0)
        np.testing.assert_allclose(N(j_mul(inv, A_)), ID, atol=tol, rtol=0)


@given(poses)
def test_exp_log_roundtrip(x):
    """exp(log x) = x, on both branches of the double cover.

    The branch with w < 0 (log is the long way round, angle in (π, 2π]) is ill-conditioned near
    w = −1 (a 2π rotation, where the axis — and so the log's dual part — is undefined); there
    the round trip is only asked of the canonical representative. See
    test_log_at_minus_identity_is_singular.
    """
    xa = A(x)
    tol = _tol(x, k=200)
    xc = j_canon(xa)
    np.testing.assert_allclose(N(j_exp(j_log(xc))), N(xc), atol=tol, rtol=0)
    if x[0] > -0.9:
        np.testing.assert_allclose(N(j_exp(j_log(xa))), N(xa), atol=tol, rtol=0)


def test_log_at_minus_identity_is_singular():
    """Documented limitation: log(−(1 + ε t/2)) (a 2π screw about an undefined axis) is finite but
    not a log of x, so exp(log x) ≠ x there.

    A log exists (2π about t̂ while translating along it) but is no limit of logs of nearby poses
    (near a 2π rotation the long-way screw's dual part grows like 1/|v|): the point is genuinely
    singular. Every library op that needs a log (sclerp, scale, lc) canonicalises first, where the
    log is well conditioned.
    """
    x = A(np_from_rt([-1.0, 0, 0, 0], [0.3, -0.2, 0.5]))
    lx = j_log(x)
    assert bool(jnp.all(jnp.isfinite(lx)))
    assert pose_err(N(j_exp(lx)), N(x)) > 0.1
    np.testing.assert_allclose(N(j_exp(j_log(j_canon(x)))), -N(x), atol=_tol(N(x)), rtol=0)


def _pose_close(a, b, tol):
    assert pose_err(a, b).max() <= tol, (a, b)


@given(poses, poses)
def test_sclerp_endpoints(p, q):
    P, Q = A(p), A(q)
    tol = _tol(p, q, k=200)
    np.testing.assert_allclose(N(j_sclerp(P, Q, A(0.0))), p, atol=tol, rtol=0)
    _pose_close(N(j_sclerp(P, Q, A(1.0))), q, tol)
    # Shortest path: the same pose with either sign of q gives the same curve, except at a
    # relative rotation of 180° (up to rounding), where there are two shortest screws.
    if abs(float(j_mul(j_conj(P), Q)[0])) > tol:
        _pose_close(N(j_sclerp(P, Q, A(0.3))), N(j_sclerp(P, -Q, A(0.3))), tol)


_K = 6
_ts = np.linspace(0, 1, _K + 1)
_sclerp_curve = jax.jit(jax.vmap(dq.sclerp, in_axes=(None, None, 0)))


@given(poses, poses)
def test_sclerp_constant_speed(p, q):
    """Equally spaced samples are equally far apart: dist, rotation angle and relative pose."""
    m = _sclerp_curve(A(p), A(q), A(_ts))
    d = N(j_dist(m[:-1], m[1:]))
    relp = N(j_mul(j_conj(m[:-1]), m[1:]))
    ang = N(j_qangle(A(relp[:, :4])))
    tol = _tol(p, q, k=400)
    # dist has a square root at 0, so compare squared steps (accurate to ~eps absolutely).
    assert np.abs(d**2 - d[0] ** 2).max() <= tol
    assert np.abs(ang - ang[0]).max() <= tol
    _pose_close(relp, np.broadcast_to(relp[0], relp.shape), tol)


@given(poses, exponents, exponents)
def test_pow_additive(x, a, b):
    """pow(x, a)·pow(x, b) = pow(x, a + b) (exact on both branches: both logs are c·log x).

    Near w = −1 the non-canonical branch is ill-conditioned (see test_exp_log_roundtrip), so only
    canonical representatives are used there.
    """
    xa = A(x)
    if x[0] <= -0.9:
        xa = j_canon(xa)
    lhs = j_mul(j_pow(xa, A(a)), j_pow(xa, A(b)))
    rhs = j_pow(xa, A(a + b))
    np.testing.assert_allclose(N(lhs), N(rhs), atol=_tol(x, k=400), rtol=0)


@given(poses)
def test_scale(x):
    xa = A(x)
    tol = _tol(x, k=200)
    _pose_close(N(j_scale(xa, A(1.0))), x, tol)
    np.testing.assert_allclose(N(j_scale(xa, A(0.0))), ID, atol=tol, rtol=0)
    s2 = j_scale(xa, A(2.0))
    # Twice the angle about the same axis (of the w ≥ 0 representative, angle in [0, π]).
    axis, angle = j_qaxis_angle(xa[:4])
    _pose_close(N(j_rotation(s2)), N(j_qfrom_axis_angle(axis, 2 * angle)), tol)
    np.testing.assert_allclose(N(j_translation(s2)), 2 * N(j_translation(xa)), atol=tol, rtol=0)


def np_dist_closed_form(p, q):
    """dist² = min(|r₁ − r₂|², |r₁ + r₂|²) + |t₂ − t₁|²/4 = 4 sin²(θ/4) + |Δt|²/4."""
    r1, r2 = p[..., :4], q[..., :4]
    rot2 = np.minimum(np.sum((r1 - r2) ** 2, -1), np.sum((r1 + r2) ** 2, -1))
    return np.sqrt(rot2 + np.sum((np_translation(q) - np_translation(p)) ** 2, -1) / 4)


@given(poses, poses)
def test_dist_zero_iff_same_and_symmetric(p, q):
    P, Q = A(p), A(q)
    tol = _tol(p, q, k=100)
    assert float(j_dist(P, P)) <= tol
    assert float(j_dist(P, -P)) <= tol
    assert float(j_dist_sq(P, -P)) <= tol
    d, dr = float(j_dist(P, Q)), float(j_dist(Q, P))
    assert abs(d - dr) <= tol
    ref = float(np_dist_closed_form(p, q))
    # dist² is accurate to ~eps absolutely, so dist to ~sqrt(eps) near zero.
    assert abs(d * d - ref * ref) <= tol
    # Zero iff the same pose (modulo ±), as far as the rounded inputs can tell.
    sep = pose_err(N(P), N(Q))
    if d == 0:
        assert sep <= tol
    if sep > tol:
        assert d > 0


TRI_TOL_K = 64  # rounding slack, in units of eps·(1 + scale)


@given(poses, poses, poses)
def test_triangle_inequality_hypothesis(p, q, z):
    """DQdist(p, q) ≤ DQdist(p, z) + DQdist(z, q) (the paper's third property, Section 3.6).

    It holds: dist² = min_± |r₁ ∓ r₂|² + |t₁ − t₂|²/4 is the ±-quotient of the Euclidean metric on
    R⁴ × R³ (scaled), i.e. the ℓ2 product of the chordal metric 2 sin(θ/4) on SO(3) (θ the relative
    rotation angle) and |Δt|/2 on R³; a quotient of a metric by a finite isometry group and an ℓ2
    product of metrics are metrics. Equality is attained (e.g. collinear translations), so only
    rounding slack is allowed.
    """
    P, Q, Z = A(p), A(q), A(z)
    lhs = float(j_dist(P, Q))
    rhs = float(j_dist(P, Z)) + float(j_dist(Z, Q))
    assert lhs <= rhs + _tol(p, q, z, k=TRI_TOL_K)


def _triangle_search_batches(seed, n):
    """Random triples in several regimes, including near-180° relative rotations."""
    rng = np.random.default_rng(seed)

    def near_pi(m, spread):
        ax = rng.normal(size=(m, 3))
        return np_axis_quat(ax, np.pi - spread * rng.uniform(0, 1, m))

    def small(m, spread):
        return np_axis_quat(rng.normal(size=(m, 3)), spread * rng.uniform(0, 1, m))

    def poses_from(r, tmax):
        return np_from_rt(r, rng.uniform(-tmax, tmax, size=(len(r), 3)))

    out = []
    m = n // 6
    # 1. uniform
    out.append((rand_pose(rng, m), rand_pose(rng, m), rand_pose(rng, m)))
    # 2. z 180°-ish from p, q 180°-ish from z (relative rotations near π)
    for tmax in (0.0, 0.05, 2.0):
        p = rand_pose(rng, m, tmax)
        z = np_dq_mul(p, poses_from(near_pi(m, 1e-2), tmax))
        q = np_dq_mul(z, poses_from(near_pi(m, 1e-2), tmax))
        out.append((p, q, z))
    # 3. p, q nearly 180° apart, z between them
    p = rand_pose(rng, m, 0.1)
    q = np_dq_mul(p, poses_from(near_pi(m, 1e-3), 0.1))
    z = np_dq_mul(p, poses_from(small(m, 3.0), 0.1))
    out.append((p, q, z))
    # 4. tiny steps (rounding regime)
    p = rand_pose(rng, m, 1.0)
    z = np_dq_mul(p, poses_from(small(m, 1e-4), 1e-4))
    q = np_dq_mul(z, poses_from(small(m, 1e-4), 1e-4))
    out.append((p, q, z))
    return [np.concatenate(c) for c in zip(*out)]


def _tri_violation(p, q, z):
    """d(p, q) − d(p, z) − d(z, q), normalised by 1 + the distances involved."""
    dpq, dpz, dzq = dq.dist(p, q), dq.dist(p, z), dq.dist(z, q)
    return (dpq - dpz - dzq) / (1 + dpq + dpz + dzq)


_j_tri_violation = jax.jit(_tri_violation)


def _unpack(params):
    """(..., 3, 6) rotation vectors and translations → (..., 3, 8) poses."""
    w, t = params[..., :3], params[..., 3:]
    return dq.from_rt(quat.exp(jnp.concatenate([jnp.zeros_like(w[..., :1]), 0.5 * w], -1)), t)


@jax.jit
def _ascent(params):
    """Gradient ascent on the violation from many starts (float64); returns the best found."""

    def viol(prm):
        x = _unpack(prm)
        return _tri_violation(x[..., 0, :], x[..., 1, :], x[..., 2, :])

    grad = jax.vmap(jax.grad(viol))

    def step(carry, k):
        prm, best = carry
        g = grad(prm)
        # Normalised steps with a decaying length (0.1 → 1e-4) so the ascent can settle.
        lr = 0.1 * 0.1 ** (3 * k / 300)
        prm = prm + lr * g / (jnp.linalg.norm(g, axis=(-2, -1), keepdims=True) + 1e-30)
        return (prm, jnp.maximum(best, jax.vmap(viol)(prm))), None

    (prm, best), _ = jax.lax.scan(step, (params, jax.vmap(viol)(params)), jnp.arange(300.0))
    return best


def test_triangle_inequality_search(record_metric):
    """Dense random search + gradient ascent for a counterexample to the triangle inequality.

    None exists (see test_triangle_inequality_hypothesis for the argument); the search confirms
    that the largest violation is at rounding level, and the closed form behind the argument is
    checked directly.
    """
    with x64():
        p, q, z = _triangle_search_batches(80, 240_000)
        v = np.asarray(_j_tri_violation(p, q, z))
        worst_random = float(v.max())
        # Closed form of the argument: dist² = min_±|r₁ ∓ r₂|² + |Δt|²/4.
        cf_err = float(np.abs(np.asarray(j_dist(p, q)) - np_dist_closed_form(p, q)).max())
        rng = np.random.default_rng(81)
        starts = np.concatenate([rng.normal(size=(128, 3, 6)),
                                 rng.normal(size=(128, 3, 6)) * [3, 3, 3, 0.05, 0.05, 0.05]])
        starts[:64, :, :3] *= np.pi / np.linalg.norm(starts[:64, :, :3], axis=-1, keepdims=True)  # near 180°
        worst_ascent = float(np.asarray(_ascent(starts)).max())
    record_metric("triangle/max violation (random, float64)", worst_random, 1e-14, note="normalised by 1+Σd")
    record_metric("triangle/max violation (ascent, float64)", worst_ascent, 1e-14, note="normalised by 1+Σd")
    record_metric("triangle/closed-form dist error", cf_err, 1e-12)
    assert cf_err <= 1e-12
    assert worst_random <= 1e-14
    assert worst_ascent <= 1e-14


# ---------------------------------------------------------------------------------------------
# 3. float32 near the identity, against numpy float64 closed forms


def np_V_coeffs(theta):
    """(1 − cos θ)/θ², (θ − sin θ)/θ³ and (1 − (θ/2)cot(θ/2))/θ², series below θ = 0.1."""
    t2 = theta * theta
    small = theta < 0.1
    ts = np.where(small, 1.0, theta)
    a = np.where(small, 1 / 2 - t2 / 24 + t2**2 / 720 - t2**3 / 40320, (1 - np.cos(ts)) / ts**2)
    b = np.where(small, 1 / 6 - t2 / 120 + t2**2 / 5040 - t2**3 / 362880, (ts - np.sin(ts)) / ts**3)
    c = np.where(small, 1 / 12 + t2 / 720 + t2**2 / 30240 + t2**3 / 1209600, (1 - ts / 2 / np.tan(ts / 2)) / ts**2)
    return a, b, c


def np_log(x):
    """Screw log of unit DQs in float64: ½(0, ω) + ε½(0, V(ω)⁻¹ t), for the w ≥ 0 representative."""
    x = np.where(x[..., :1] < 0, -x, x)
    r = x[..., :4]
    s = np.linalg.norm(r[..., 1:], axis=-1)
    theta = 2 * np.arctan2(s, r[..., 0])
    ratio = np.where(s > 0, theta / np.where(s > 0, s, 1), 2 / r[..., 0])
    omega = ratio[..., None] * r[..., 1:]
    t = np_translation(x)
    _, _, c = np_V_coeffs(theta)
    wxt = np.cross(omega, t)
    rho = t - 0.5 * wxt + c[..., None] * np.cross(omega, wxt)
    z = np.zeros(x.shape[:-1] + (1,))
    return np.concatenate([z, omega / 2, z, rho / 2], -1)


def np_exp(xi):
    """Inverse of np_log: r = exp(ω/2), t = V(ω)ρ."""
    omega, rho = 2 * xi[..., 1:4], 2 * xi[..., 5:8]
    theta = np.linalg.norm(omega, axis=-1)
    a, b, _ = np_V_coeffs(theta)
    wxr = np.cross(omega, rho)
    t = rho + a[..., None] * wxr + b[..., None] * np.cross(omega, wxr)
    half = theta / 2
    sinc = np.where(half > 1e-4, np.sin(half) / np.where(half > 1e-4, half, 1), 1 - half**2 / 6)
    r = np.concatenate([np.cos(half)[..., None], 0.5 * sinc[..., None] * omega], -1)
    return np_from_rt(r, t)


def np_pow(x, c):
    return np_exp(np.asarray(c, float)[..., None] * np_log(x))


def np_sclerp(p, q, t):
    return np_dq_mul(p, np_pow(np_dq_mul(np.concatenate([np_qconj(p[..., :4]), np_qconj(p[..., 4:])], -1), q), t))


def near_identity_sample(seed, n=NB):
    """Rotation angles log-spaced in [1e-8, 1e-2] rad, translations up to 1 m (a third of them
    perpendicular to the axis, where a wrong V⁻¹ series shows as ½θ|t⊥|)."""
    rng = np.random.default_rng(seed)
    ang = np.logspace(-8, -2, n)
    ax = rng.normal(size=(n, 3))
    ax /= np.linalg.norm(ax, axis=-1, keepdims=True)
    t = rng.normal(size=(n, 3))
    t[::3] = np.cross(ax[::3], t[::3])
    t *= (rng.uniform(0, 1, n) / np.linalg.norm(t, axis=-1))[:, None]
    t[1::7] /= np.linalg.norm(t[1::7], axis=-1, keepdims=True)  # |t| = 1 m exactly
    return np_from_rt(np_axis_quat(ax, ang), t)


def _rel_err(f32, ref):
    """max over rows of |f32 − ref|₂ / max(1, |ref|₂) (norms over the 8 components)."""
    f32, ref = np.asarray(f32, float), np.asarray(ref, float)
    return float((np.linalg.norm(f32 - ref, axis=-1) / np.maximum(1, np.linalg.norm(ref, axis=-1))).max())


def test_float32_near_identity(record_metric):
    """log, exp, pow, sclerp in float32 vs numpy float64 closed forms (and our own float64).

    Inputs are rounded to float32 first and the float64 references are evaluated on exactly those
    rounded values, so only the arithmetic error is measured. Error is relative to the reference's
    norm: |f32 − ref|₂ / max(1, |ref|₂).
    """
    x = near_identity_sample(90).astype(np.float32)
    x64_ = x.astype(np.float64)
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    errs = {}
    ours64 = {}
    errs["log"] = _rel_err(j_log(f32(x)), np_log(x64_))
    xi = np_log(x64_).astype(np.float32)
    errs["exp"] = _rel_err(j_exp(f32(xi)), np_exp(xi.astype(np.float64)))
    pe = []
    for c in (-1.5, 0.3, 2.5):
        cs = np.full(len(x), c, np.float32)
        pe.append(_rel_err(j_pow(f32(x), f32(cs)), np_pow(x64_, cs.astype(np.float64))))
    errs["pow"] = max(pe)
    se = []
    p = np.roll(x, 1, axis=0)
    for t in (0.25, 0.5, 0.9):
        ts = np.full(len(x), t, np.float32)
        se.append(_rel_err(j_sclerp(f32(p), f32(x), f32(ts)),
                           np_sclerp(p.astype(np.float64), x64_, ts.astype(np.float64))))
    errs["sclerp"] = max(se)
    # Also against the library's own float64 evaluation of the same inputs.
    with x64():
        ours64["log"] = _rel_err(j_log(f32(x)), j_log(x64_))
        ours64["exp"] = _rel_err(j_exp(f32(xi)), j_exp(xi.astype(np.float64)))
        cs = np.full(len(x), 2.5, np.float32)
        ours64["pow"] = _rel_err(j_pow(f32(x), f32(cs)), j_pow(x64_, cs.astype(np.float64)))
        ts = np.full(len(x), 0.5, np.float32)
        ours64["sclerp"] = _rel_err(j_sclerp(f32(p), f32(x), f32(ts)),
                                    j_sclerp(p.astype(np.float64), x64_, ts.astype(np.float64)))
        # The float32 path must really be float32, even in an x64 session.
        assert j_log(f32(x)).dtype == jnp.float32
    for k in errs:
        record_metric(f"float32 near identity/{k} vs numpy f64", errs[k], F32_TOL)
        record_metric(f"float32 near identity/{k} vs ours f64", ours64[k], F32_TOL)
    assert max(errs.values()) <= F32_TOL, errs
    assert max(ours64.values()) <= F32_TOL, ours64


def test_numpy_closed_forms_match_oracle():
    """Sanity of the float64 closed forms used above (away from the identity, vs pytransform3d)."""
    x = oracle_sample(91)[:300]
    xc = np.where(x[:, :1] < 0, -x, x)
    ref = 0.5 * _exp_coords_from_screw(*ptr.screw_parameters_from_dual_quaternions(xc))
    np.testing.assert_allclose(np_log(xc)[:, [1, 2, 3, 5, 6, 7]], ref, atol=1e-11)
    assert pose_err(np_exp(np_log(x)), x).max() < 1e-12


# ---------------------------------------------------------------------------------------------
# 4. gradients finite at the identity, 180°, w = 0, q vs −q and pure translations


def _grad_points():
    """(P, 8) unit DQs: every special rotation × {no translation, translation} × {+, −}."""
    rots = [
        [1, 0, 0, 0],
        [0, 1, 0, 0],  # w = 0 exactly
        [0, 0, 0.6, 0.8],
        np_axis_quat([0, 0, 1], np.pi),  # "180°" via cos(π/2): w ≈ 6e-17 (float32: −4e-8)
        np_axis_quat([1, 2, 3], 1e-6),
        np_axis_quat([1, -2, 0.5], 2.0),
    ]
    ts = [[0, 0, 0], [0.3, -0.2, 0.5]]
    x = np.array([np_from_rt(r, t) for r in rots for t in ts])
    return np.concatenate([x, -x])


def _partners(x):
    """For each point, partners: itself, −itself, identity, a generic pose, 180° away, translated."""
    gen = np_from_rt(np_axis_quat([0.2, 0.9, -0.3], 0.8), [0.1, 0.2, 0.3])
    flip = np_from_rt([0, 0, 0, 1.0], [0, 0, 0])
    shift = np_from_rt([1.0, 0, 0, 0], [0.0, 0.4, 0])
    outs = [x, -x, np.broadcast_to(ID, x.shape), np.broadcast_to(gen, x.shape), np_dq_mul(x, flip), np_dq_mul(x, shift)]
    xs = np.concatenate([x] * len(outs))
    return xs, np.concatenate(outs)


def _exp_points():
    x = _grad_points()
    with x64():
        logs = np.asarray(j_log(x))
    z = np.zeros(8)
    extra = [z, np.r_[0, 0, 0, 0, 0, 0.3, -0.2, 0.1], np.r_[0, np.pi / 2, 0, 0, 0, 0.1, 0.2, 0.3],
             np.r_[0, 0, 0, np.pi, 0, 0.1, 0.2, 0.3], np.r_[0, 1e-7, 0, 0, 0, 0.5, 0, 0]]
    return np.concatenate([logs, np.array(extra)])


def _scal(n, vals):
    return np.resize(np.asarray(vals, float), n)


DQ_GRAD_CASES = {
    "dq.log": lambda: (dq.log, (_grad_points(),)),
    "dq.exp": lambda: (dq.exp, (_exp_points(),)),
    "dq.pow": lambda: (dq.pow, (_grad_points(), _scal(len(_grad_points()), [0.0, 0.37, 1.0, 2.0, -0.5]))),
    "dq.sclerp": lambda: (dq.sclerp, (*_partners(_grad_points()),
                                      _scal(len(_partners(_grad_points())[0]), [0.0, 0.3, 1.0]))),
    "dq.dist": lambda: (dq.dist, _partners(_grad_points())),
    "dq.dist_sq": lambda: (dq.dist_sq, _partners(_grad_points())),
    "dq.rel": lambda: (dq.rel, _partners(_grad_points())),
    "dq.scale": lambda: (dq.scale, (_grad_points(), _scal(len(_grad_points()), [0.0, 1.0, 2.0, 0.5, -1.0]))),
    "dq.lc": lambda: (
        dq.lc,
        (np.stack(_partners(_grad_points()), axis=-2),
         np.resize(np.array([[0.4, 0.6], [1.0, 0.0], [0.0, 0.0], [1.0, 1.0]]), (len(_partners(_grad_points())[0]), 2))),
    ),
}


@pytest.mark.parametrize("name", list(DQ_GRAD_CASES))
def test_gradients_finite(name):
    f, args = DQ_GRAD_CASES[name]()
    _check_derivatives(name, f, args)


# ---------------------------------------------------------------------------------------------
# 5. batch shapes (), (5,), (2, 3) and vmap/jit agree with unbatched calls


def _batch_args(shape, rng):
    n = int(np.prod(shape))
    x = rand_pose(rng, n).reshape(shape + (8,))
    y = rand_pose(rng, n).reshape(shape + (8,))
    c = rng.uniform(-1, 2, size=n).reshape(shape)
    v = rng.uniform(-1, 1, size=(n, 3)).reshape(shape + (3,))
    r = rand_quat(rng, n).reshape(shape + (4,))
    xi = np_log(rand_pose(rng, n)).reshape(shape + (8,))
    return x, y, c, v, r, xi


def _all_ops(x, y, c, v, r, xi):
    """Every dq op on one set of (batched) inputs; fused so each batch shape is one compile."""
    return {
        "mul": dq.mul(x, y), "conj": dq.conj(x), "inv": dq.inv(x), "normalize": dq.normalize(1.1 * x),
        "norm": dq.norm(x), "is_unit": dq.is_unit(x), "transform_point": dq.transform_point(x, v),
        "from_rt": dq.from_rt(r, v), "rotation": dq.rotation(x), "translation": dq.translation(x),
        "to_matrix": dq.to_matrix(x), "from_matrix": dq.from_matrix(dq.to_matrix(x)), "log": dq.log(x),
        "exp": dq.exp(xi), "pow": dq.pow(x, c), "sclerp": dq.sclerp(x, y, c), "rel": dq.rel(x, y),
        "dist": dq.dist(x, y), "dist_sq": dq.dist_sq(x, y), "scale": dq.scale(x, c),
        "canonical": dq.canonical(x), "lc": dq.lc(jnp.stack([x, y], axis=-2), jnp.stack([c, 1 - c], axis=-1)),
    }


_j_all_ops = jax.jit(_all_ops)
_j_vmap_all_ops = jax.jit(jax.vmap(_all_ops))
BATCH_ULPS = 8  # allowed difference, in ulps of (1 + max|reference|)


@pytest.mark.parametrize("shape", [(), (5,), (2, 3)], ids=str)
def test_batch_shapes(shape, record_metric):
    """Broadcasting over (), (5,), (2, 3) — jitted, and vmapped for batched shapes — reproduces
    the unbatched jitted call element by element; and the unbatched jitted call reproduces the
    eager (un-jitted) one."""
    rng = np.random.default_rng(len(shape) * 7 + sum(shape))
    args = tuple(A(a) for a in _batch_args(shape, rng))
    n = int(np.prod(shape))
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
            err = float(np.abs(val.astype(float) - want).max() / (1 + np.abs(want.astype(float)).max()) / _eps())
            worst = max(worst, err)
            assert err <= BATCH_ULPS, (how, k, shape, err)
    record_metric("batching/max diff vs unbatched (ulps)", worst, BATCH_ULPS)
