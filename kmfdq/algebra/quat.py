"""Quaternions as arrays ``(..., 4)`` ordered ``[w, x, y, z]`` (Section 3.1).

Every function is a pure function of arrays that broadcasts over leading axes and works under
``jit``, ``vmap`` and ``grad``. Functions with a removable singularity (the identity rotation,
``sin(x)/x``-type ratios) evaluate a Taylor branch on safe inputs, so values *and* gradients
stay finite there (the ``jnp.where`` safe-branch pattern).
"""

from __future__ import annotations

import jax.numpy as jnp

Array = jnp.ndarray

__all__ = [
    "identity", "mul", "conj", "norm", "normalize", "inv", "exp", "log", "pow", "slerp",
    "rotate", "from_axis_angle", "to_axis_angle", "from_matrix", "to_matrix",
    "from_euler_xyz", "to_euler_xyz", "angle",
]

# Below this squared angle, Taylor series replace ratios like sin(x)/x. The threshold is large
# enough that the closed forms never suffer float32 cancellation, and the series are long enough
# that their truncation error stays below float64 round-off up to it.
_SMALL2 = 1e-2

# Series coefficients in powers of x² (lowest first).
_SINC = (1, -1 / 6, 1 / 120, -1 / 5040, 1 / 362880, -1 / 39916800, 1 / 6227020800)
_DSINC = (-1 / 3, 1 / 30, -1 / 840, 1 / 45360, -1 / 3991680, 1 / 518918400, -1 / 93405312000)
_ATAN = (1, -1 / 3, 1 / 5, -1 / 7, 1 / 9, -1 / 11, 1 / 13, -1 / 15, 1 / 17)
_G = (1 / 3, 2 / 15, 8 / 105, 16 / 315, 128 / 3465, 256 / 9009, 1024 / 45045)


def _series(coeffs: tuple[float, ...], x2: Array) -> Array:
    """Σ c_k·x2^k by Horner's rule."""
    acc = jnp.zeros_like(x2) + coeffs[-1]
    for c in coeffs[-2::-1]:
        acc = acc * x2 + c
    return acc


def _eps(x: Array) -> float:
    return float(jnp.finfo(jnp.result_type(x, jnp.float32)).eps)


def _stack(parts) -> Array:
    """jnp.stack(parts, axis=-1), built as a stack on a new leading axis moved last.

    Same values. XLA:CPU compiles an interleaving stack/concatenate along the minor axis of a big
    batch into a slow gather-like loop; the leading-axis stack plus one transpose runs at memory
    speed (≈5× faster for 1e6 poses), and back-to-back transposes between ops cancel.
    """
    return jnp.moveaxis(jnp.stack(jnp.broadcast_arrays(*parts), axis=0), 0, -1)


def _cat(parts) -> Array:
    """jnp.concatenate(parts, axis=-1), the same way as :func:`_stack`."""
    return jnp.moveaxis(jnp.concatenate([jnp.moveaxis(p, -1, 0) for p in parts], axis=0), 0, -1)


def identity(shape: tuple[int, ...] = (), dtype=None) -> Array:
    """The identity rotation 1 = [1, 0, 0, 0]."""
    dtype = dtype or jnp.zeros(()).dtype
    return jnp.zeros(shape + (4,), dtype).at[..., 0].set(1)


def _mul_parts(p, q) -> tuple:
    """Hamilton product on component tuples (w, x, y, z) of arrays."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return (
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    )


def mul(p: Array, q: Array) -> Array:
    """Hamilton product p·q."""
    return _stack(_mul_parts(jnp.moveaxis(p, -1, 0), jnp.moveaxis(q, -1, 0)))


def conj(q: Array) -> Array:
    """Conjugate q* = s − v (eq. 3)."""
    return q * jnp.array([1, -1, -1, -1], dtype=q.dtype)


def _safe_sqrt(n2: Array) -> Array:
    """sqrt(n2) for n2 ≥ 0 with a finite (zero) gradient at n2 = 0."""
    pos = n2 > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, n2, 1)), 0)


def _safe_norm(x: Array) -> Array:
    """|x| over the last axis with a finite (zero) gradient at x = 0."""
    return _safe_sqrt(jnp.sum(x * x, axis=-1))


def norm(q: Array) -> Array:
    """‖q‖ = sqrt(q*·q) (Section 3.1)."""
    return _safe_norm(q)


def normalize(q: Array) -> Array:
    """q / ‖q‖; the zero quaternion maps to the identity."""
    n = norm(q)[..., None]
    ok = n > 0
    return jnp.where(ok, q / jnp.where(ok, n, 1), identity(dtype=q.dtype))


def inv(q: Array) -> Array:
    """Inverse q⁻¹ = q* / ‖q‖²."""
    return conj(q) / jnp.sum(q * q, axis=-1, keepdims=True)


def _sinc(theta2: Array) -> tuple[Array, Array]:
    """(sin θ/θ, (θ cos θ − sin θ)/θ³) from θ², Taylor-safe at θ = 0."""
    small = theta2 < _SMALL2
    t2 = jnp.where(small, 1, theta2)
    t = jnp.sqrt(t2)
    s, c = jnp.sin(t), jnp.cos(t)
    sinc = jnp.where(small, _series(_SINC, theta2), s / t)
    dsinc = jnp.where(small, _series(_DSINC, theta2), (t * c - s) / (t2 * t))
    return sinc, dsinc


def exp(q: Array) -> Array:
    """exp(a + u) = e^a (cos|u| + u·sin|u|/|u|)."""
    a, u = q[..., :1], q[..., 1:]
    theta2 = jnp.sum(u * u, axis=-1, keepdims=True)
    sinc, _ = _sinc(theta2)
    theta = _safe_norm(u)[..., None]
    return jnp.exp(a) * _cat([jnp.cos(theta), u * sinc])


def _atan_ratio(s2: Array, w: Array) -> tuple[Array, Array]:
    """(φ/s, (s − φ·w)/s³) for φ = atan2(s, w), s = sqrt(s2), for unit (w, s); Taylor-safe at s = 0.

    The second ratio is the derivative term the dual-quaternion log needs. Near s = 0 with w < 0
    (a rotation by 2π) it is genuinely singular and stays finite but large; the first grows like
    π/s there, which the v in v·φ/s compensates, so it is evaluated without a clamp but at s = 0.
    """
    small = (s2 < _SMALL2) & (w > 0)
    # The clamps only act near the genuine singularity (s → 0 with w < 0). There v·φ/s → π·v/|v|
    # stays well conditioned, so φ/s is only kept off s = 0 exactly (clamping s² at eps made the
    # log of any q within ~eps^½ of −1 a wrong rotation); its gradient overflows only for
    # 0 < s ≲ 1e-13 (float32). (s − φw)/s³ keeps s² ≥ eps, so that s³ stays representable.
    s2_f = jnp.where(small | (s2 <= 0), 1, s2)
    s2_safe = jnp.where(small, 1, jnp.maximum(s2, _eps(s2)))
    s_f, s = jnp.sqrt(s2_f), jnp.sqrt(s2_safe)
    phi = jnp.arctan2(s_f, w)
    w_safe = jnp.where(small, w, 1)
    x2 = s2 / (w_safe * w_safe)  # tan² φ, small on the Taylor branch
    # φ/s = atan(x)/x·(1/w), and for |q| = 1, (sin φ − φ cos φ)/sin³ φ as a series in sin² φ.
    f = jnp.where(small, _series(_ATAN, x2) / w_safe, phi / s_f)
    g = jnp.where(small, _series(_G, s2), (s - phi * w) / (s2_safe * s))
    return f, g


def log(q: Array) -> Array:
    """ln q = ln‖q‖ + v/|v|·atan2(|v|, s)."""
    w, v = q[..., :1], q[..., 1:]
    n2 = jnp.sum(q * q, axis=-1, keepdims=True)
    # atan2(|v|, w) is scale invariant, but the Taylor branch wants unit inputs.
    n = jnp.sqrt(n2)
    f, _ = _atan_ratio(jnp.sum(v * v, axis=-1, keepdims=True) / n2, w / n)
    return _cat([0.5 * jnp.log(n2), v * (f / n)])


def pow(q: Array, c: Array) -> Array:
    """q^c = exp(c·ln q) (Section 3.7); no shortest-path flip."""
    c = jnp.asarray(c, dtype=q.dtype)[..., None]
    return exp(c * log(q))


def _shortest(p: Array, q: Array) -> Array:
    """q or −q, whichever lies in p's hemisphere (the same rotation)."""
    d = jnp.sum(p * q, axis=-1, keepdims=True)
    return jnp.where(d < 0, -q, q)


def slerp(p: Array, q: Array, t: Array) -> Array:
    """SLERP Φ(p, q, t) = p(p*q)^t along the shortest path (eq. 7)."""
    return mul(p, pow(mul(conj(p), _shortest(p, q)), t))


def rotate(q: Array, v: Array) -> Array:
    """The 3-vector v rotated by the unit quaternion q: q·v·q*."""
    qw, qv = q[..., :1], q[..., 1:]
    t = 2 * jnp.cross(qv, v)
    return v + qw * t + jnp.cross(qv, t)


def from_axis_angle(axis: Array, angle: Array) -> Array:
    """Rotation by ``angle`` about the unit 3-vector ``axis``."""
    half = 0.5 * jnp.asarray(angle)[..., None]
    return _cat([jnp.cos(half), jnp.sin(half) * axis])


def to_axis_angle(q: Array) -> tuple[Array, Array]:
    """(axis (..., 3), angle (...,) in [0, π]) of a unit quaternion; axis x̂ at the identity."""
    q = _shortest(identity(dtype=q.dtype), q)
    u = 2 * log(q)[..., 1:]
    angle = _safe_norm(u)
    ok = angle[..., None] > 0
    axis = jnp.where(ok, u / jnp.where(ok, angle[..., None], 1), jnp.eye(3, dtype=q.dtype)[0])
    return axis, angle


def angle(q: Array) -> Array:
    """Rotation angle in [0, π] of a unit quaternion, accurate near 0 (2·atan2(|v|, |w|))."""
    return 2 * jnp.arctan2(_safe_norm(q[..., 1:]), jnp.abs(q[..., 0]))


def to_matrix(q: Array) -> Array:
    """3×3 rotation matrix of a unit quaternion."""
    w, x, y, z = jnp.moveaxis(q, -1, 0)
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)


def from_matrix(m: Array) -> Array:
    """Unit quaternion (w ≥ 0) of a rotation matrix (Shepperd's method, all branches safe)."""
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    tr = m00 + m11 + m22
    # Four candidates, each accurate when its pivot is the largest.
    cand = jnp.stack(
        [
            jnp.stack([1 + tr, m[..., 2, 1] - m[..., 1, 2],
                       m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1),
            jnp.stack([m[..., 2, 1] - m[..., 1, 2], 1 + m00 - m11 - m22,
                       m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]], -1),
            jnp.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0],
                       1 - m00 + m11 - m22, m[..., 1, 2] + m[..., 2, 1]], -1),
            jnp.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0],
                       m[..., 1, 2] + m[..., 2, 1], 1 - m00 - m11 + m22], -1),
        ],
        axis=-2,
    )
    pivots = jnp.stack([tr, m00, m11, m22], axis=-1)
    i = jnp.argmax(pivots, axis=-1)
    q = jnp.take_along_axis(cand, i[..., None, None], axis=-2)[..., 0, :]
    q = normalize(q)
    return jnp.where(q[..., :1] < 0, -q, q)


def _axis_quat(axis: int, angle: Array) -> Array:
    half = 0.5 * angle
    z = jnp.zeros_like(half)
    parts = [jnp.cos(half), z, z, z]
    parts[axis + 1] = jnp.sin(half)
    return _stack(parts)


def from_euler_xyz(e: Array) -> Array:
    """R = Rx(e1)·Ry(e2)·Rz(e3) (MATLAB ``eul2rotm(e, 'XYZ')``, the paper's Table 2)."""
    return mul(mul(_axis_quat(0, e[..., 0]), _axis_quat(1, e[..., 1])), _axis_quat(2, e[..., 2]))


def to_euler_xyz(q: Array) -> Array:
    """Euler angles (e1, e2, e3), e2 ∈ [−π/2, π/2], with R = Rx(e1)·Ry(e2)·Rz(e3)."""
    m = to_matrix(q)
    m12, m22 = m[..., 1, 2], m[..., 2, 2]
    # At gimbal lock (e2 = ±π/2, m12 = m22 = 0) e1 is arbitrary: take 0 there (with a safe
    # atan2, so gradients stay finite), elsewhere atan2(−m12, m22).
    ok = m12 * m12 + m22 * m22 > _eps(m) ** 2
    e1 = jnp.where(ok, jnp.arctan2(jnp.where(ok, -m12, 0), jnp.where(ok, m22, 1)), 0)
    e2 = jnp.arctan2(m[..., 0, 2], _safe_norm(jnp.stack([m12, m22], -1)))
    # e3 from Rx(e1)ᵀR = Ry(e2)Rz(e3), whose row 1 is (sin e3, cos e3, 0): consistent with the e1
    # actually chosen, so the angles reproduce R even at (and near) gimbal lock.
    c1, s1 = jnp.cos(e1), jnp.sin(e1)
    e3 = jnp.arctan2(c1 * m[..., 1, 0] + s1 * m[..., 2, 0], c1 * m[..., 1, 1] + s1 * m[..., 2, 1])
    return jnp.stack([e1, e2, e3], axis=-1)
