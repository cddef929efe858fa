"""Dual-quaternion regression (eqs. 16–17, 23): the weights w with DQLC(Ψ, w) closest to a target.

``dqreg(q_d, Q)`` solves ``min_w DQdist(q_d, DQLC(Q, w))`` for one problem, under ``jit``, ``vmap``
and ``grad``. The controller (Section 4) calls it with the k nearest observed displacements Ψ = Q and
a sub-goal displacement q_d, then sends b = A·w (eq. 22), so it vmaps ``dqreg`` over trials.

Design
------
Objective. We minimise dist² (:func:`kmfdq.algebra.dq.dist_sq`) rather than dist: the minimiser is the same
(dist ≥ 0 and squaring is monotone), but dist² is smooth at a zero residual where dist has a kink, so
quasi-Newton steps and the stopping tests behave alike on reachable and unreachable targets. The
returned ``residual`` is dist itself (eq. 16), computed with :func:`kmfdq.algebra.dq.lc`.

Initial guess. Near the identity, lc(Q, w) ≈ exp(Σ wᵢ·log qᵢ) (first order in BCH) and
dist² ≈ |ω/2|² + |t/2|² for the relative rotation vector ω and translation t (2 − 2cos(θ/2) ≈ θ²/4),
so to second order the squared error is the plain Euclidean norm in the 6 tangent coordinates
(ω/2, t/2): no reweighting is needed. We use the rotation half of the screw log (ω/2 = vec ln r) and
t/2 itself rather than the dual half u/2 of :func:`kmfdq.algebra.dq.log`: lc's translation Σ wᵢtᵢ (eq. 13) and
dist's translation term |Δt|²/4 are *exactly* linear/quadratic in w, whereas u differs from t by
O(θ·|t|) screw terms, so the (ω/2, t/2) model is exact in translation and only approximates the
rotation product (``benchmarks/bench_regression.py`` measures both: the (ω/2, t/2) guess starts
closer in most problems, its median initial residual about half the other's). The least-squares problem
Ψw ≈ y gets a tiny ridge term (1e-7·tr ΨᵀΨ/k), so repeated or identity observations (rank-deficient
Ψ) still give a finite guess.

Solver. One ``lax.while_loop`` of at most ``max_iter`` iterations (:func:`_solve`) serves free and
torque-bounded problems: optax's ``scale_by_lbfgs`` and zoom line search (the parts of
``optax.lbfgs``), in preconditioned coordinates w = w_start + P·z with P = (H + δI)^(-1/2), H = 2ΨᵀΨ
the tangent model's Hessian (δ = 1e-5·λmax(H) in float32, 1e-9·λmax(H) in float64, so rank-deficient Ψ
stays finite), by a Newton–Schulz iteration (``kmfdq.algebra.spd``: no LAPACK call). P is symmetric, a function
of H: with more displacements than the 6 tangent dimensions, steps stay out of H's null space, where
the weights change the torque but not the fit. In z the Hessian
is ≈ I: the first L-BFGS step is a Newton step from the guess and the line search nearly always
accepts the unit step. The loop evaluates dist² in a lean closed form (:func:`_objective_loop`,
equal to ``dq.dist_sq(q_d, dq.lc(Q, w))`` to round-off). The value and gradient at the current point
are recycled from the line search, as ``optax.value_and_grad_from_state`` does; we keep them in the
loop state ourselves because under ``vmap`` that helper's ``lax.cond`` fallback becomes a select that
evaluates the objective once more per iteration.

Stopping is dtype-aware and aims at a true minimum, not an early stop. The value F carries round-off
``noise = tol·(F + √F·s)`` (s = 1 + |t_d|, tol = 4·eps); a value-based test would stop where F stops
changing, which in float32 leaves w off by up to ~1e-2 along weak directions of Ψ. The gradient is
far better resolved (its round-off in z was measured ≤ 0.7·eps·s), so the solve stops when
|∇_z F| ≤ 2·tol·s (= 8·eps·s), when F ≤ (eps·s)² (a zero residual), after two iterations in a row that
neither lower F beyond noise nor halve |∇_z F|, or at ``max_iter``. Below the value's round-off the
zoom line search must judge steps by slopes: its approximate-Wolfe switch (``approx_dec_rtol``) is set
to the round-off of F, and a step may raise F by at most noise. A step beyond that is undone and
L-BFGS restarted. ``bench_regression`` measures how close float32 answers lie to float64 ones and
float64 ones to SLSQP's (the tests bound both). Under ``vmap`` the loop runs until the slowest
problem stops; stopped problems get a zero search direction so their line search ends at once.

Torque bounds. Optional ``|A·w|_j ≤ τ_max_j`` (A is (n_joints, k); actuators saturate) are handled as
hard linear constraints by a primal active-set method in that loop; a free problem is the case
with no constraint rows (an empty working set, so the face is the whole space and the step is the
plain L-BFGS one). The start is the guess scaled back into the polytope (w = 0 is always feasible for
τ ≥ 0); each step is the L-BFGS direction projected onto the face of the working set, cut at the
first constraint it would cross (ratio test; that constraint then joins the working set), and the
line search may shorten it but not extend it (without bounds it may, as in ``optax.lbfgs``). L-BFGS
restarts whenever the working set changes. When a face is solved, the constraint with the most
negative KKT multiplier leaves (if beyond round-off), else the KKT conditions hold and the solve
ends. Why not a penalty: a quadratic penalty respects the bound only as its weight goes to infinity,
and an augmented Lagrangian (tried first) needs large weights when several bounds are active, which
in float32 stalled the line search: ~2% of 200 test problems never converged and others ended with
1e-4–1e-3 relative violations and up to ~60 iterations. The active-set iterates are feasible at
*every* iteration (also at ``max_iter``), so the returned w satisfies the bound up to the round-off of
A·w (``bench_regression`` reports the relative excess), and bounded problems take about as
few iterations as free ones. The controller may still clip b as a safety net.

Gradients. The loop runs on ``stop_gradient`` inputs; w is attached to (q_d, Q, A, τ) by implicit
differentiation of the optimality conditions (∇_w F = 0, or with bounds the KKT system ∇F + Nᵀλ = 0,
N·w = d on the final working set) in a ``jax.custom_vjp``, solved with a pseudo-inverse so
rank-deficient Ψ (repeated or identity observations) still gives finite gradients. Reverse mode
(``jax.grad``/``vjp``) only; forward mode (``jvp``/``jacfwd``) through ``dqreg`` is not defined.
"""

from __future__ import annotations

import functools
import math

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax
from jax import lax

from kmfdq.algebra import dq, quat, spd

Array = jnp.ndarray

__all__ = ["DQRegResult", "dqreg", "initial_guess", "tangent", "ridge_solve", "lstsq"]

# Defaults; see the module docstring.
MAX_ITER = 100
_PATIENCE = 2
_RIDGE = 1e-7
_MEMORY = 8
_LS_STEPS = 12
_PRECOND_FLOOR = {4: 1e-5, 8: 1e-9}
_G_NOISE = 2.0  # gradient round-off in z is ≲ 0.7·eps·s (measured); the test allows 2·tol·s = 8·eps·s


class DQRegResult(NamedTuple):
    """Result of :func:`dqreg`; ``w, residual = dqreg(...)[:2]`` unpacks the first two."""

    w: Array  # (k,) weights
    residual: Array  # () DQdist(q_d, DQLC(Q, w)) (eq. 16)
    iterations: Array  # () int32, L-BFGS iterations used
    converged: Array  # () bool, a stopping test fired before max_iter


def ridge_solve(g: Array, rhs: Array, ridge: float = 1e-6) -> Array:
    """(g + λI)⁻¹·rhs for a Gram matrix g (n, n), λ = ridge·tr(g)/n: finite when g is singular."""
    n = g.shape[-1]
    lam = ridge * jnp.trace(g) / n + jnp.finfo(g.dtype).tiny / jnp.finfo(g.dtype).eps
    return spd.cho_solve(g + lam * jnp.eye(n, dtype=g.dtype), rhs)


def lstsq(a: Array, y: Array, ridge: float = 1e-6) -> Array:
    """argmin_x |a·x − y|² + λ|x|² for a (m, n), y (m, ...) (``ridge_solve`` of the normal equations)."""
    return ridge_solve(a.T @ a, a.T @ y, ridge)


def tangent(x: Array) -> Array:
    """The 6 tangent coordinates (ω/2, t/2) of a pose, rotation taken in its w ≥ 0 hemisphere."""
    r = dq.canonical(x)[..., :4]
    return jnp.concatenate([quat.log(r)[..., 1:], 0.5 * dq.translation(x)], axis=-1)


def initial_guess(q_d: Array, Q: Array) -> Array:
    """Ridge least squares Ψw ≈ y in tangent coordinates (first-order model of lc and dist²)."""
    psi = jnp.swapaxes(tangent(Q), -1, -2)  # (6, k)
    y = tangent(q_d)
    g = psi.T @ psi
    k = g.shape[-1]
    eps = jnp.finfo(g.dtype).eps
    # More than 6 displacements span at most the 6-D tangent space: their Gram matrix is singular by
    # construction, and a ridge at round-off level leaves null-space components of size round-off/λ
    # (inf or NaN in float32). There, a ridge of √eps gives the minimum-norm fit to within √eps.
    ridge = _RIDGE if k <= 6 else max(_RIDGE, math.sqrt(float(eps)))
    lam = ridge * jnp.trace(g) / k + jnp.finfo(g.dtype).tiny / eps
    return spd.cho_solve(g + lam * jnp.eye(k, dtype=g.dtype), psi.T @ y)


def _bound_rows(A: Array, tau: Array) -> tuple[Array, Array, Array]:
    """Constraints s·(A w)_j ≤ τ_j as unit-normal rows: returns (normals (2n,k), offsets (2n,), bounded)."""
    n_row = jnp.sqrt(jnp.sum(A * A, axis=-1))
    safe = jnp.where(n_row > 0, n_row, 1)
    tau = jnp.broadcast_to(tau, n_row.shape)
    bounded = jnp.isfinite(tau) & (n_row > 0)
    normals = A / safe[:, None]
    offset = jnp.where(bounded, tau, 0) / safe
    return (jnp.concatenate([normals, -normals]), jnp.concatenate([offset, offset]),
            jnp.concatenate([bounded, bounded]))


def _objective(q_d: Array, Q: Array):
    """w ↦ dist²(q_d, lc(Q, w)) = dq.dist_sq(q_d, dq.lc(Q, w)), with lc's logs ln rᵢ hoisted out.

    Differentiable in q_d and Q everywhere dq is (quat.exp is Taylor-safe); used for the
    optimality conditions that implicit differentiation works on.
    """
    logs = quat.log(dq.canonical(Q)[..., :4])  # (k, 4), hemisphere as in dq.lc
    trans = dq.translation(Q)  # (k, 3)

    def f(w):
        rw = quat.exp(w[:, None] * logs)
        prod = rw[0]
        for i in range(1, Q.shape[0]):
            prod = quat.mul(prod, rw[i])
        return dq.dist_sq(q_d, dq.from_rt(prod, w @ trans))

    return f


def _objective_loop(q_d: Array, Q: Array):
    """The same dist²(q_d, lc(Q, w)) in a lean form for the solver loop.

    With ln rᵢ = (lᵢ, θᵢ·âᵢ), rᵢ^{wᵢ} = e^{wᵢlᵢ}·(cos(wᵢθᵢ) + âᵢ·sin(wᵢθᵢ)) (âᵢ = 0 at the identity,
    where the sine vanishes), so no Taylor branch is needed; r_d* and t_d are taken once. Then
    eq. 10 on b = r_d*·r' and Δt = |r'|²·Σ wᵢtᵢ − t_d (the translation dq reads back from
    r' + ε/2·t'·r'): (|b_v|²/(1 + |b_w|))² + |b_v|² + |Δt|²·|b|²/4, as dq.dist_sq computes it. Equal to
    :func:`_objective` to round-off, also off the unit manifold; smaller to compile, faster to run.
    """
    logs = quat.log(dq.canonical(Q)[..., :4])  # (k, 4)
    a = logs[:, 1:]
    theta = jnp.sqrt(jnp.sum(a * a, axis=-1))
    axis = a / jnp.where(theta > 0, theta, 1)[:, None]
    trans = dq.translation(Q)
    rd_conj = quat.conj(q_d[:4])
    t_d = dq.translation(q_d)

    def f(w):
        ang = w * theta
        c, s = jnp.cos(ang), jnp.sin(ang)
        mag = jnp.exp(w * logs[:, 0])
        r = jnp.concatenate([mag[0:1] * c[0:1], (mag[0] * s[0]) * axis[0]])
        for i in range(1, Q.shape[0]):
            r = quat.mul(r, jnp.concatenate([mag[i:i + 1] * c[i:i + 1], (mag[i] * s[i]) * axis[i]]))
        b = quat.mul(rd_conj, r)
        dt = jnp.sum(r * r) * (w @ trans) - t_d
        v2 = jnp.sum(b[1:] ** 2)
        one_minus_w = v2 / (1 + jnp.abs(b[0]))
        return one_minus_w**2 + v2 + 0.25 * jnp.sum(dt * dt) * (b[0] ** 2 + v2)

    return f


def _noise(v: Array, s: Array, tol) -> Array:
    """Round-off level of the objective value v (see the module docstring)."""
    v = jnp.abs(v)
    return tol * (v + jnp.sqrt(v) * s)


def _linesearch(approx_dec_rtol=1e-6, max_learning_rate=None):
    """optax's zoom line search; its approximate-Wolfe switch set at the objective's round-off."""
    return optax.scale_by_zoom_linesearch(
        max_linesearch_steps=_LS_STEPS, max_learning_rate=max_learning_rate,
        approx_dec_rtol=approx_dec_rtol, initial_guess_strategy="one")


def _rtol(noise, value):
    """The round-off of L relative to L (≥ optax's default 1e-6): below it, values are noise and
    the line search must decide on slopes (Hager–Zhang's approximate Wolfe conditions)."""
    return jnp.maximum(noise / jnp.maximum(jnp.abs(value), jnp.finfo(value.dtype).tiny), 1e-6)


def _accept(value, v_new, z_new, noise):
    """Keep a line-search step unless it is non-finite or raises L beyond its round-off.

    Within round-off the zoom line search decides on slopes (its approximate Wolfe test), which
    is what lets float32 converge the gradient far below the resolution of the value.
    """
    return jnp.isfinite(v_new) & jnp.all(jnp.isfinite(z_new)) & (v_new <= value + noise)


def _select(pred, a, b):
    return jax.tree.map(lambda x, y: jnp.where(pred, x, y), a, b)


def _setup(q_d, Q, w_start):
    """The objective in preconditioned coordinates: (L(z), P) with w = w_start + P·z.

    P = (H + δI)^(-1/2), H = 2ΨᵀΨ the tangent model's Hessian and δ = _PRECOND_FLOOR·λmax(H), so rank-deficient
    Ψ stays finite. In z the Hessian is ≈ I, so L-BFGS's first step is a Newton step, its line search
    accepts unit steps, and ½|∇_z L|² estimates the decrease still available. P must be symmetric (a
    function of H): a triangular whitening L⁻ᵀ, as good a preconditioner for a full-rank H, moves the
    weights along H's null space when k > 6 and cost the UR5e 9 points of success (78 % against 87 %).
    """
    dtype = Q.dtype
    f = _objective_loop(q_d, Q)
    psi = tangent(Q)
    P = spd.inv_sqrt(2 * psi @ psi.T, _PRECOND_FLOOR[jnp.dtype(dtype).itemsize])

    def L(z):
        return f(w_start + P @ z)

    return L, P


def _face(n_z, W):
    """The face of working set W: (project, λ) with project(g) its tangent part and λ(g) the
    multipliers with Σ_W λ_j n_j = −g on span N_W (λ_j = 0 off W).

    Modified Gram–Schmidt over the (≤ 2n, unrolled) working rows — elementwise work, where a
    batched pseudo-inverse costs a LAPACK call per problem; a row within sqrt(eps) of the span
    of the earlier ones (e.g. −n beside n) is dependent and gets λ = 0. With no rows (m = 0) the
    face is the whole space: project is the identity and λ is empty.
    """
    m, k = n_z.shape
    if not m:
        return (lambda g: g), (lambda g: jnp.zeros((0,), g.dtype))
    dep_tol = jnp.sqrt(jnp.finfo(n_z.dtype).eps)
    qs, R = [], [[None] * m for _ in range(m)]
    for j in range(m):
        v = jnp.where(W[j], n_z[j], 0)
        for i, q in enumerate(qs):
            R[i][j] = q @ v
            v = v - R[i][j] * q
        nv = jnp.linalg.norm(v)
        keep = W[j] & (nv > dep_tol)
        R[j][j] = jnp.where(keep, nv, 0)
        qs.append(jnp.where(keep, v / jnp.where(keep, nv, 1), 0))
    Qm = jnp.stack(qs)  # (m, k), zero rows for dropped ones
    proj = jnp.eye(k, dtype=n_z.dtype) - Qm.T @ Qm

    def lam_fn(g):
        c = -(Qm @ g)
        lam = [None] * m
        for j in reversed(range(m)):  # back substitution in R λ = c
            acc = c[j]
            for l in range(j + 1, m):
                acc = acc - R[j][l] * lam[l]
            lam[j] = jnp.where(R[j][j] > 0, acc / jnp.where(R[j][j] > 0, R[j][j], 1), 0)
        return jnp.stack(lam)

    return (lambda g: proj @ g), lam_fn


def _solve(q_d, Q, rows, w0, max_iter, tol):
    """min_w dist² subject to normals·w ≤ offset on the bounded rows (see the module docstring).

    One loop for both cases: with m = 0 rows (unbounded) the working set stays empty, the face is
    the whole space and the step is the plain L-BFGS one, uncapped. The m > 0 parts (feasible start,
    ratio test, working-set changes) are Python branches on the static m. Returns (w, multipliers
    in w units (m,), working set (m,) bool, iterations, converged).
    """
    dtype = Q.dtype
    eps = jnp.finfo(dtype).eps
    s = 1 + jnp.linalg.norm(dq.translation(q_d))
    f_atol = (eps * s) ** 2
    g_noise = _G_NOISE * tol * s
    normals, offset, bounded = rows
    m = normals.shape[0]

    # A feasible start: the guess pulled back towards 0 (always feasible, τ ≥ 0) onto the polytope.
    w_start = w0
    if m:
        rate0 = normals @ w0
        hit0 = bounded & (rate0 > offset)
        w_start = jnp.min(jnp.where(hit0, offset / jnp.where(hit0, rate0, 1), 1)) * w0
    L, P = _setup(q_d, Q, w_start)

    # Constraints in z as unit normals and distances: c_z(z) = n_z·z − d_z ≤ 0.
    nP = normals @ P
    con_scale = jnp.sqrt(jnp.sum(nP * nP, axis=-1))
    con_scale = jnp.where(con_scale > 0, con_scale, 1)
    n_z = nP / con_scale[:, None]
    d_z = jnp.where(bounded, (offset - normals @ w_start) / con_scale, jnp.inf)
    onehot = jnp.eye(m, dtype=bool)

    precond = optax.scale_by_lbfgs(memory_size=_MEMORY)
    # With bounds, steps are capped at the ratio-test length, so the line search never leaves the
    # polytope; without, it may extend the unit step, as in optax.lbfgs.
    max_lr = 1.0 if m else None

    class Carry(NamedTuple):
        z: Array
        pstate: optax.OptState  # L-BFGS memory (restarted on a rejected step or a new working set)
        lstate: optax.OptState  # line-search state: holds the value and gradient of L at z
        W: Array  # working set: constraints held at equality
        lam: Array
        it: Array
        stall: Array
        done: Array

    def cond(c):
        return ~c.done & (c.it < max_iter)

    def body(c):
        # The value and gradient at z come from the previous line search, as
        # optax.value_and_grad_from_state would fetch them; we carry them ourselves because under
        # vmap that helper's fallback lax.cond turns into a select that always re-evaluates L.
        value = optax.tree.get(c.lstate, "value")
        grad = optax.tree.get(c.lstate, "grad")
        project, _ = _face(n_z, c.W)
        # Under vmap the body also runs (masked) for problems that already stopped; a zero
        # direction makes their line search end after one trial instead of failing for
        # _LS_STEPS steps at a converged point, which would hold up the whole batch.
        g_face = jnp.where(cond(c), project(grad), 0)
        pre, pstate = precond.update(g_face, c.pstate, c.z)
        d = -project(pre)
        step, hit, W = d, jnp.asarray(False), c.W
        if m:
            # Ratio test: the longest step along d that keeps every other constraint satisfied.
            rate = n_z @ d
            slack = jnp.maximum(d_z - n_z @ c.z, 0)
            # (A rate at round-off level is a constraint parallel to the face, e.g. −n for n in W.)
            free = bounded & ~c.W & (rate > 8 * eps * jnp.linalg.norm(d))
            alpha = jnp.where(free, slack / jnp.where(free, rate, 1), jnp.inf)
            j_block = jnp.argmin(alpha)
            a_max = alpha[j_block]
            step = d * jnp.minimum(1, a_max)
        noise = _noise(value, s, tol)
        updates, lstate = _linesearch(_rtol(noise, value), max_lr).update(
            step, c.lstate, c.z, value=value, grad=grad, value_fn=L)
        z_new = c.z + updates
        v_new = optax.tree.get(lstate, "value")
        improved = _accept(value, v_new, z_new, noise)
        if m:
            # A constraint blocks if the step went all the way to it, or if it is within round-off
            # of z already (then the step is too short to change L measurably).
            eta = optax.tree.get(lstate, "learning_rate")
            at_it = a_max * jnp.linalg.norm(d) <= 8 * eps * (1 + jnp.linalg.norm(c.z))
            hit = (a_max <= 1) & ((improved & (eta >= 1 - 1e-3)) | at_it)
            W = c.W | (hit & onehot[j_block])  # a blocking constraint joins the working set
        # A rejected step (non-finite, or uphill beyond noise) is undone.
        z_new = jnp.where(improved, z_new, c.z)
        lstate = _select(improved, lstate, c.lstate)
        g = optax.tree.get(lstate, "grad")

        project, lam_fn = _face(n_z, W)
        g_norm = jnp.linalg.norm(project(g))
        halved = g_norm <= 0.5 * jnp.linalg.norm(project(grad))
        progress = improved & ((value - v_new > noise) | halved)
        stall = jnp.where(progress | hit, 0, c.stall + 1)
        v = optax.tree.get(lstate, "value")
        face_done = ~hit & ((stall >= _PATIENCE) | (g_norm <= g_noise) | (v <= f_atol))
        lam = lam_fn(g)
        drop = jnp.asarray(False)
        if m:
            # At the end of a face's solve, the constraint with the most negative multiplier leaves
            # the working set if that multiplier (a slope of L in z) is beyond the gradient's round-off.
            j_drop = jnp.argmin(jnp.where(W, lam, jnp.inf))
            drop = face_done & W[j_drop] & (lam[j_drop] < -2 * g_noise)
            W = W & ~(drop & onehot[j_drop])
        # L-BFGS restarts from z_new after a rejected step or a change of the working set.
        pstate = _select(hit | drop | ~improved, precond.init(z_new), pstate)
        return Carry(z_new, pstate, lstate, W, lam, c.it + 1, jnp.where(hit | drop, 0, stall),
                     face_done & ~drop)

    z0 = jnp.zeros_like(w0)
    v0, g0 = jax.value_and_grad(L)(z0)
    ls_init = optax.tree.set(_linesearch(max_learning_rate=max_lr).init(z0), value=v0, grad=g0)
    # Constraints the start lies on (within round-off) form the first working set.
    W0 = bounded & (offset - normals @ w_start <= 8 * eps * (offset + jnp.max(jnp.abs(w_start))))
    zero = jnp.zeros((), jnp.int32)
    init = Carry(z0, precond.init(z0), ls_init, W0, jnp.zeros_like(d_z), zero, zero, jnp.asarray(False))
    out = lax.while_loop(cond, body, init)
    return w_start + P @ out.z, out.lam / con_scale, out.W, out.it, out.done


@jax.custom_vjp
def _attach(q_d, Q, normals, offset, w, lam, W):
    """w, with the derivatives of the solution map (q_d, Q, normals, offset) ↦ w* (reverse mode).

    Implicit differentiation of the optimality conditions F(x, θ) = 0 for x = (w, λ): ∇_w f + N_Wᵀλ = 0
    and N_W·w = d_W on the working set W (λ_j = 0 off it; no constraints when unbounded). The
    cotangent is θ̄ = −∇_θ(u·F) with u = K⁺·(w̄, 0) for the symmetric KKT matrix
    K = [[H, N_Wᵀ], [N_W, diag(1 − W)]], H = ∇²_w f; the pseudo-inverse keeps rank-deficient Ψ
    (repeated or identity observations) finite.
    """
    return w


def _attach_fwd(q_d, Q, normals, offset, w, lam, W):
    return w, (q_d, Q, normals, offset, w, lam, W)


def _attach_bwd(res, w_bar):
    q_d, Q, normals, offset, w, lam, W = res
    k, m = w.shape[0], lam.shape[0]
    H = jax.hessian(_objective_loop(q_d, Q))(w)
    H = 0.5 * (H + H.T)
    N_W = jnp.where(W[:, None], normals, 0)
    K = jnp.block([[H, N_W.T], [N_W, jnp.diag(jnp.where(W, 0, 1).astype(H.dtype))]])
    u = jnp.linalg.pinv(K, hermitian=True) @ jnp.concatenate([w_bar, jnp.zeros(m, w.dtype)])
    u_w, u_l = u[:k], u[k:]
    lam_w = jnp.where(W, lam, 0)

    def u_dot_F(q_d, Q, normals, offset):
        _, du = jax.jvp(_objective(q_d, Q), (w,), (u_w,))  # u_w·∇_w f
        N_W = jnp.where(W[:, None], normals, 0)
        return du + u_w @ (N_W.T @ lam_w) + u_l @ jnp.where(W, normals @ w - offset, 0)

    grads = jax.grad(u_dot_F, argnums=(0, 1, 2, 3))(q_d, Q, normals, offset)
    return (*(-g for g in grads), None, None, None)


_attach.defvjp(_attach_fwd, _attach_bwd)


@functools.partial(jax.jit, static_argnames=("max_iter",))
def dqreg(q_d: Array, Q: Array, A: Array | None = None, tau_max: Array | None = None, *,
          max_iter: int = MAX_ITER, tol: float | None = None) -> DQRegResult:
    """DQreg(q_d, Q) = argmin_w DQdist(q_d, DQLC(Q, w)) (eqs. 16–17, 23), optionally with |A·w| ≤ τ.

    Args:
      q_d: (8,) desired displacement (a unit dual quaternion).
      Q: (k, 8) observed displacements Ψ (eq. 20), unit dual quaternions (either sign).
      A: (n_joints, k) actuation matrix (eq. 21); only used with ``tau_max``.
      tau_max: bound on the combined torque, |(A·w)_j| ≤ tau_max_j: a scalar or (n_joints,), entries
        ≥ 0 (``inf`` leaves a joint unbounded). ``None``: no bound.
      max_iter: bound on the L-BFGS iterations (line-search steps not counted).
      tol: relative tolerance of the stopping tests (the ``tol`` of ``noise`` in the module
        docstring); default, and floor, 4·eps of the dtype (so 1e-10 means 4.8e-7 in float32).

    Returns:
      :class:`DQRegResult` ``(w (k,), residual (), iterations (), converged ())``: use
      ``w, residual = dqreg(...)[:2]`` or the field names. ``converged`` is False only when
      ``max_iter`` ran out (w is then the best iterate, and feasible). One problem per call:
      ``jax.vmap`` it for batches (over any of q_d, Q, A, tau_max). The dtype is that of Q (float32
      by default, float64 under ``JAX_ENABLE_X64``); reverse-mode gradients flow to q_d, Q, A and
      tau_max by implicit differentiation.

    Jitted (``max_iter`` static): a process traces the solver once per shape and dtype, however many
    programs call it.
    """
    Q = jnp.asarray(Q)
    if not jnp.issubdtype(Q.dtype, jnp.floating):
        Q = Q.astype(jnp.zeros(()).dtype)
    dtype = Q.dtype
    q_d = jnp.asarray(q_d, dtype)
    eps = float(jnp.finfo(dtype).eps)
    # A tolerance below the dtype's round-off cannot be tested; it is raised to 4·eps.
    tol = 4 * eps if tol is None else jnp.maximum(jnp.asarray(tol, dtype), 4 * eps)

    k = Q.shape[0]
    if tau_max is None:  # no constraint rows: the unbounded problem
        rows = jnp.zeros((0, k), dtype), jnp.zeros((0,), dtype), jnp.zeros((0,), bool)
    elif A is None:
        raise ValueError("tau_max needs the actuation matrix A")
    else:
        rows = _bound_rows(jnp.asarray(A, dtype), jnp.asarray(tau_max, dtype))

    sg = lax.stop_gradient
    w0 = initial_guess(sg(q_d), sg(Q))
    w_star, lam, W, it, conv = _solve(sg(q_d), sg(Q), jax.tree.map(sg, rows), w0, max_iter, tol)
    w = _attach(q_d, Q, rows[0], rows[1], sg(w_star), sg(lam), W)
    residual = dq.dist(q_d, dq.lc(Q, w))
    return DQRegResult(w, residual, it, conv)
