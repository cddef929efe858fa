"""Dual quaternions as arrays ``(..., 8)`` = ``[real(4), dual(4)]`` (Sections 3.2–3.8).

The layout is DQ Robotics' vec8 order ``(s_p, p1, p2, p3, s_q, q1, q2, q3)``. A rigid pose is the
unit dual quaternion ``r + ε/2·t·r`` (eq. 6). All functions broadcast over leading axes, are pure
functions of arrays and work under ``jit``, ``vmap`` and ``grad``; the screw ``log``/``exp`` are
closed forms with Taylor branches, accurate in float32 near the identity and with finite
gradients at the identity, at 180° and for ``q`` vs ``−q``.
"""

from __future__ import annotations

import jax.numpy as jnp

from kmfdq.algebra import quat

Array = jnp.ndarray

__all__ = [
    "identity", "from_rt", "rotation", "translation", "mul", "conj", "inv", "norm", "normalize",
    "is_unit", "transform_point", "from_matrix", "to_matrix", "log", "exp", "pow", "sclerp", "rel",
    "dist", "dist_sq", "scale", "lc", "canonical",
]


def _split(x: Array) -> tuple[Array, Array]:
    return x[..., :4], x[..., 4:]


def _join(p: Array, q: Array) -> Array:
    return quat._cat([p, q])


def _pure(v: Array) -> Array:
    """The pure quaternion (0, v) of a 3-vector."""
    return quat._cat([jnp.zeros_like(v[..., :1]), v])


def identity(shape: tuple[int, ...] = (), dtype=None) -> Array:
    """The identity pose 1 + ε0."""
    return _join(quat.identity(shape, dtype), jnp.zeros(shape + (4,), dtype or jnp.zeros(()).dtype))


def from_rt(r: Array, t: Array) -> Array:
    """r + ε/2·t·r from a unit quaternion r and a translation 3-vector t (eq. 6)."""
    r, tq = jnp.broadcast_arrays(r, _pure(t))
    return _join(r, 0.5 * quat.mul(tq, r))


def rotation(x: Array) -> Array:
    """The rotation quaternion r = p (Section 3.3)."""
    return x[..., :4]


def translation(x: Array) -> Array:
    """The translation t = 2·q·p* as a 3-vector (Section 3.3)."""
    p, q = _split(x)
    return 2 * quat.mul(q, quat.conj(p))[..., 1:]


def _parts(x: Array) -> list:
    """The 8 components of x as a list of (...)-shaped arrays.

    The hot ops (mul, log, exp, pow, sclerp, dist_sq) compute on components and stack once at the
    end: XLA:CPU turns slicing and concatenating along the minor axis of a large batch into several
    slow passes, while the component form is one elementwise fusion (≈5× faster on 1e6 poses).
    """
    c = jnp.moveaxis(x, -1, 0)
    return [c[i] for i in range(8)]


def _mul_parts(a: list, b: list) -> list:
    real = quat._mul_parts(a[:4], b[:4])
    d1, d2 = quat._mul_parts(a[:4], b[4:]), quat._mul_parts(a[4:], b[:4])
    return [*real, *(u + v for u, v in zip(d1, d2))]


def mul(a: Array, b: Array) -> Array:
    """(p₁ + εq₁)(p₂ + εq₂) = p₁p₂ + ε(p₁q₂ + q₁p₂): the pose b expressed after a."""
    return quat._stack(_mul_parts(_parts(a), _parts(b)))


def conj(x: Array) -> Array:
    """Conjugate p* + εq* (Section 3.2); the inverse of a unit dual quaternion."""
    p, q = _split(x)
    return _join(quat.conj(p), quat.conj(q))


def inv(x: Array) -> Array:
    """(p + εq)⁻¹ = p⁻¹ − ε·p⁻¹·q·p⁻¹, for any x with p ≠ 0."""
    p, q = _split(x)
    pi = quat.inv(p)
    return _join(pi, -quat.mul(pi, quat.mul(q, pi)))


def norm(x: Array) -> Array:
    """The dual-number norm ‖x‖ = sqrt(x*x) = ‖p‖ + ε⟨p, q⟩/‖p‖, returned as (..., 2)."""
    p, q = _split(x)
    n = quat.norm(p)
    return jnp.stack([n, jnp.sum(p * q, axis=-1) / n], axis=-1)


def normalize(x: Array) -> Array:
    """x/‖x‖: unit real part and dual part orthogonal to it."""
    p, q = _split(x)
    n2 = jnp.sum(p * p, axis=-1, keepdims=True)
    n = jnp.sqrt(n2)
    pn = p / n
    return _join(pn, q / n - pn * (jnp.sum(p * q, axis=-1, keepdims=True) / n2))


def is_unit(x: Array, atol: float = 1e-5) -> Array:
    """‖p‖ = 1 and ⟨p, q⟩ = 0 within atol (Section 3.2)."""
    p, q = _split(x)
    return (jnp.abs(quat.norm(p) - 1) <= atol) & (jnp.abs(jnp.sum(p * q, axis=-1)) <= atol)


def transform_point(x: Array, v: Array) -> Array:
    """The 3-vector v moved by the pose x: r·v·r* + t."""
    return quat.rotate(rotation(x), v) + translation(x)


def from_matrix(m: Array) -> Array:
    """Pose of a 4×4 homogeneous transform (rotation with w ≥ 0)."""
    return from_rt(quat.from_matrix(m[..., :3, :3]), m[..., :3, 3])


def to_matrix(x: Array) -> Array:
    """4×4 homogeneous transform of a unit dual quaternion."""
    rt = jnp.concatenate([quat.to_matrix(rotation(x)), translation(x)[..., :, None]], axis=-1)
    bottom = jnp.broadcast_to(jnp.array([0, 0, 0, 1], rt.dtype), rt.shape[:-2] + (1, 4))
    return jnp.concatenate([rt, bottom], axis=-2)


def _log_parts(x: list) -> list:
    w, v, wd, vd = x[0], x[1:4], x[4], x[5:8]
    f, g = quat._atan_ratio(v[0] * v[0] + v[1] * v[1] + v[2] * v[2], w)
    # d(φ/s) along q, using the unit constraint ⟨p, q⟩ = 0: −w_d·(s − φw)/s³.
    fd = -wd * g
    zero = jnp.zeros_like(f)
    return [zero, *(c * f for c in v), zero, *(cd * f + c * fd for c, cd in zip(v, vd))]


def log(x: Array) -> Array:
    """Screw logarithm of a unit dual quaternion, a pure dual quaternion (0, ω/2) + ε(0, u/2).

    Evaluated as the dual-number extension of quat.log: the real part is ln r, the dual part its
    derivative along q. Unit inputs are assumed (scalar parts are returned as 0).
    """
    return quat._stack(_log_parts(_parts(x)))


def _exp_parts(x: list) -> list:
    a, u, b, ud = x[0], x[1:4], x[4], x[5:8]
    theta2 = u[0] * u[0] + u[1] * u[1] + u[2] * u[2]
    sinc, dsinc = quat._sinc(theta2)
    theta = quat._safe_sqrt(theta2)
    dot = u[0] * ud[0] + u[1] * ud[1] + u[2] * ud[2]
    real = [jnp.cos(theta), *(c * sinc for c in u)]
    dual = [-sinc * dot, *(cd * sinc + c * (dot * dsinc) for c, cd in zip(u, ud))]
    # The scalar parts commute with everything: exp(a + εb) = e^a (1 + εb).
    ea = jnp.exp(a)
    return [*(ea * r for r in real), *(ea * (d + b * r) for d, r in zip(dual, real))]


def exp(x: Array) -> Array:
    """Exponential of a dual quaternion (a + ε b), inverse of :func:`log` on unit poses."""
    return quat._stack(_exp_parts(_parts(x)))


def _pow_parts(x: list, c: Array) -> list:
    return _exp_parts([c * l for l in _log_parts(x)])


def pow(x: Array, c: Array) -> Array:
    """x^c = exp(c·log x) (Sections 3.4, 3.7); no double-cover flip."""
    return quat._stack(_pow_parts(_parts(x), jnp.asarray(c, dtype=x.dtype)))


def canonical(x: Array) -> Array:
    """x or −x, whichever has a non-negative real scalar: the same pose, shortest-path log."""
    return jnp.where(x[..., :1] < 0, -x, x)


def sclerp(p: Array, q: Array, t: Array) -> Array:
    """ScLERP Φ(p, q, t) = p(p*q)^t along the shortest path (eq. 8)."""
    # Keep p*q a value of its own: fusing it, in component form, into each consumer let XLA:CPU
    # round w ≈ 0 differently per fusion at 180°, so canonical() flipped only some components.
    return mul(p, pow(canonical(mul(conj(p), q)), t))


def rel(p: Array, q: Array) -> Array:
    """DQrel(p, q) = r₁*r₂ + ε/2·(t₂ − t₁)·r₁*r₂ (eq. 9, as written).

    The rotation is the body-frame relative rotation r₁*r₂, but the translation t₂ − t₁ stays in the
    world frame. It therefore differs from the relative transform p*·q, whose translation is
    r₁*(t₂ − t₁)r₁ (expressed in p's frame): the two agree only when r₁ is the identity. Eq. 9 is what
    the controller stores as an observed displacement, so a displacement is independent of where in
    the workspace the end effector points.
    """
    return from_rt(quat.mul(quat.conj(rotation(p)), rotation(q)), translation(q) - translation(p))


def dist_sq(p: Array, q: Array) -> Array:
    """DQdist(p, q)² (eq. 10), smooth everywhere but at 180° relative rotation; see :func:`dist`."""
    # rel(p, q), written out on components (the same operations as rel/from_rt), so the whole
    # distance is one elementwise XLA fusion instead of several passes over (..., 8) arrays.
    P, Q = jnp.moveaxis(p, -1, 0), jnp.moveaxis(q, -1, 0)
    r1, r2 = P[:4], Q[:4]

    def conj(a):
        return (a[0], -a[1], -a[2], -a[3])

    def trans(r, qd):  # translation 2·q·p* (Section 3.3)
        return [2 * c for c in quat._mul_parts(qd, conj(r))[1:]]

    dt = [b - a for a, b in zip(trans(r1, P[4:]), trans(r2, Q[4:]))]
    r = quat._mul_parts(conj(r1), r2)
    d = [0.5 * c for c in quat._mul_parts((jnp.zeros_like(dt[0]), *dt), r)]
    w = r[0]
    v2 = r[1] * r[1] + r[2] * r[2] + r[3] * r[3]
    # (1 − |w|)² written as (|v|²/(1 + |w|))², exact for a unit real part and free of the
    # cancellation that would lose small rotations in float32.
    one_minus_w = v2 / (1 + jnp.abs(w))
    return one_minus_w**2 + v2 + sum(c * c for c in d)


def dist(p: Array, q: Array) -> Array:
    """DQdist(p, q) = ‖vec8(1 + ε0) − vec8(DQrel(p, q))‖ (eq. 10), minimised over p ≡ −p.

    The "null dual quaternion" of eq. 10 is read as the identity pose 1 + ε0 (a literal zero would
    give a distance ≥ 1 that never vanishes). Closed form: sqrt(2 − 2|cos(θ/2)| + |t₂ − t₁|²/4) for a
    relative rotation angle θ. The gradient at p = q is taken as 0 (the subgradient).
    """
    d2 = dist_sq(p, q)
    pos = d2 > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, d2, 1)), 0)


def scale(x: Array, c: Array) -> Array:
    """DQscale(x, c) = r^c + ε c/2·t·r^c (eq. 11), with r taken in its w ≥ 0 hemisphere."""
    c = jnp.asarray(c, dtype=x.dtype)
    r = quat._shortest(quat.identity(dtype=x.dtype), rotation(x))
    return from_rt(quat.pow(r, c), c[..., None] * translation(x))


def lc(Q: Array, w: Array) -> Array:
    """DQLC(Q, w) = ∏ r_i^{w_i} + ε/2·(Σ w_i t_i)·∏ r_i^{w_i} (eqs. 12–15).

    ``Q`` is (..., k, 8), ``w`` is (..., k). The product is ordered left to right,
    r' = r₁^{w₁}·r₂^{w₂}···r_k^{w_k} (eq. 12); each r_i is first taken in its w ≥ 0 hemisphere, so
    the result depends on the poses, not on the sign of their quaternions.
    """
    w = jnp.asarray(w, dtype=Q.dtype)
    r = quat._shortest(quat.identity(dtype=Q.dtype), rotation(Q))
    rw = quat.pow(r, w)
    prod = rw[..., 0, :]
    for i in range(1, Q.shape[-2]):
        prod = quat.mul(prod, rw[..., i, :])
    t = jnp.sum(w[..., None] * translation(Q), axis=-2)
    return from_rt(prod, t)
