"""A float64 numpy reference for DQ regression (eqs. 9–17, 23), written independently of kmfdq: the
objective and its gradient, an SLSQP driver and a generator of the controller's regression problems.
``tests/test_regression*.py`` check DQreg against it; ``benchmarks/bench_regression.py`` times against it."""

from __future__ import annotations

import time

import numpy as np

# ---------------------------------------------------------------------------------------------
# A float64 numpy reference, written independently of kmfdq (same conventions: quaternions
# [w, x, y, z], DQ [real, dual], pose r + ε/2·t·r, lc = ∏ r_i^{w_i} (w ≥ 0 hemisphere) with
# Σ w_i t_i, dist² = (1 − |b_w|)² + |b_v|² + |Δt|²/4 for b = r_d* r', Δt = t' − t_d (eqs. 9–15).
# ---------------------------------------------------------------------------------------------


def qmul(p, q):
    pw, px, py, pz = np.moveaxis(p, -1, 0)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    return np.stack([
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    ], axis=-1)


def qconj(q):
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def qexp_vec(u):
    """exp of the pure quaternion (0, u)."""
    th = np.linalg.norm(u, axis=-1, keepdims=True)
    sinc = np.where(th > 1e-8, np.sin(th) / np.where(th > 1e-8, th, 1.0), 1.0 - th**2 / 6)
    return np.concatenate([np.cos(th), u * sinc], axis=-1)


def qlog_vec(q):
    """Vector part of ln q for a unit quaternion with w ≥ 0."""
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    phi = np.arctan2(s, q[..., :1])
    return v * np.where(s > 1e-12, phi / np.where(s > 1e-12, s, 1.0), 1.0)


def from_rt(r, t):
    tq = np.concatenate([np.zeros_like(t[..., :1]), t], axis=-1)
    return np.concatenate([r, 0.5 * qmul(tq, r)], axis=-1)


def translation(x):
    return 2 * qmul(x[..., 4:], qconj(x[..., :4]))[..., 1:]


def canonical_rotation(x):
    r = x[..., :4]
    return np.where(r[..., :1] < 0, -r, r)


def random_rotation(rng, n, max_angle):
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = rng.uniform(0, max_angle, size=(n, 1))
    return np.concatenate([np.cos(angle / 2), np.sin(angle / 2) * axis], axis=-1)


def random_translation(rng, n, max_norm):
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return d * max_norm * rng.uniform(0, 1, size=(n, 1)) ** (1 / 3)


def np_lc(Q, w):
    """DQLC(Q, w) for one problem: Q (k, 8), w (k,)."""
    logs = qlog_vec(canonical_rotation(Q))
    r = np.array([1.0, 0, 0, 0])
    for i in range(Q.shape[0]):
        r = qmul(r, qexp_vec(w[i] * logs[i]))
    return from_rt(r, w @ translation(Q))


class Objective:
    """dist²(q_d, lc(Q, w)) and its analytic gradient in float64 for one problem."""

    def __init__(self, q_d, Q):
        self.Q = np.asarray(Q, np.float64)
        q_d = np.asarray(q_d, np.float64)
        self.logs = qlog_vec(canonical_rotation(self.Q))  # (k, 3)
        self.trans = translation(self.Q)  # (k, 3)
        self.rd_conj = qconj(q_d[:4])
        self.t_d = translation(q_d)
        self.k = self.Q.shape[0]

    def value_and_grad(self, w):
        w = np.asarray(w, np.float64)
        k = self.k
        E = qexp_vec(w[:, None] * self.logs)  # (k, 4)
        pure = np.concatenate([np.zeros((k, 1)), self.logs], axis=-1)
        prefix = [np.array([1.0, 0, 0, 0])]
        for i in range(k):
            prefix.append(qmul(prefix[-1], E[i]))
        suffix = [np.array([1.0, 0, 0, 0])]
        for i in reversed(range(k)):
            suffix.append(qmul(E[i], suffix[-1]))
        suffix = suffix[::-1]  # suffix[i] = E_i ... E_{k-1}
        r = prefix[k]
        b = qmul(self.rd_conj, r)
        bw, bv = b[0], b[1:]
        v2 = bv @ bv
        den = 1 + abs(bw)
        s = v2 / den
        dt = w @ self.trans - self.t_d
        F = s * s + v2 + 0.25 * (dt @ dt)
        dF_dbv = 2 * s * (2 * bv / den) + 2 * bv
        dF_dbw = -2 * s * v2 / den**2 * np.sign(bw)
        dF_db = np.concatenate([[dF_dbw], dF_dbv])
        grad = np.empty(k)
        for i in range(k):
            dr = qmul(qmul(prefix[i], qmul(E[i], pure[i])), suffix[i + 1])
            grad[i] = dF_db @ qmul(self.rd_conj, dr) + 0.5 * (dt @ self.trans[i])
        return F, grad

    def dist(self, w):
        return float(np.sqrt(max(self.value_and_grad(w)[0], 0.0)))


def tangent_guess(q_d, Q, ridge=1e-7):
    """The same initial guess as dqreg (ridge least squares in (ω/2, t/2)), in numpy."""
    def tan(x):
        return np.concatenate([qlog_vec(canonical_rotation(x)), 0.5 * translation(x)], axis=-1)
    psi = tan(np.asarray(Q, np.float64)).T
    y = tan(np.asarray(q_d, np.float64))
    g = psi.T @ psi
    return np.linalg.solve(g + ridge * np.trace(g) / g.shape[0] * np.eye(g.shape[0]) + 1e-300 * np.eye(g.shape[0]),
                           psi.T @ y)


def slsqp(q_d, Q, w0, A=None, tau=None, *, formulation="dist", ftol=1e-10, maxiter=500):
    """One SLSQP solve; returns (w, dist, nit, seconds)."""
    from scipy.optimize import minimize

    obj = Objective(q_d, Q)
    if formulation == "dist":
        def fun(w):
            F, g = obj.value_and_grad(w)
            d = np.sqrt(max(F, 0.0))
            return d, (g / (2 * d) if d > 0 else np.zeros_like(g))
    elif formulation == "dist_sq":
        F0 = obj.value_and_grad(w0)[0]
        scale = 1.0 / F0 if F0 > 0 else 1.0

        def fun(w):
            F, g = obj.value_and_grad(w)
            return F * scale, g * scale
    else:
        raise ValueError(formulation)
    cons = ()
    if tau is not None:
        A = np.asarray(A, np.float64)
        tau = np.broadcast_to(np.asarray(tau, np.float64), (A.shape[0],))
        A, tau = A[np.isfinite(tau)], tau[np.isfinite(tau)]
        cons = ({"type": "ineq", "fun": lambda w: np.concatenate([tau - A @ w, tau + A @ w]),
                 "jac": lambda w: np.concatenate([-A, A])},)
    t0 = time.perf_counter()
    res = minimize(fun, np.asarray(w0, np.float64), jac=True, method="SLSQP", constraints=cons,
                   options={"ftol": ftol, "maxiter": maxiter})
    dt = time.perf_counter() - t0
    return res.x, obj.dist(res.x), int(res.nit), dt


def make_problems(seed, n, k=4, kinds=("reachable", "near", "unreachable"), max_rot=0.1,
                  max_trans=0.05):
    """n problems (q_d (n, 8), Q (n, k, 8), kind (n,) str) in float64, the kinds in equal shares.

    reachable: q_d = lc(Ψ, w*) with w* ~ U[−2, 2]^k; near: the same moved by a random displacement
    of ≤ 1 mrad / 1 mm; unreachable: an unrelated random displacement (≤ 0.2 rad, ≤ 10 cm), almost
    never in the 4-dimensional span of the 6-dimensional tangent space.
    """
    rng = np.random.default_rng(seed)
    Q = from_rt(random_rotation(rng, n * k, max_rot), random_translation(rng, n * k, max_trans))
    Q = Q.reshape(n, k, 8)
    # Random signs: dqreg must not depend on the quaternion double cover.
    Q = Q * rng.choice([-1.0, 1.0], size=(n, k, 1))
    kind = np.array([kinds[i % len(kinds)] for i in range(n)])
    w_star = rng.uniform(-2, 2, size=(n, k))
    q_d = np.empty((n, 8))
    noise = from_rt(random_rotation(rng, n, 1e-3), random_translation(rng, n, 1e-3))
    other = from_rt(random_rotation(rng, n, 2 * max_rot), random_translation(rng, n, 2 * max_trans))
    for i in range(n):
        if kind[i] == "unreachable":
            q_d[i] = other[i]
        else:
            q_d[i] = np_lc(Q[i], w_star[i])
            if kind[i] == "near":
                x = q_d[i]
                r = qmul(noise[i, :4], x[:4])
                q_d[i] = from_rt(r, translation(x) + translation(noise[i]))
    return q_d, Q, kind, w_star


def feasible_guess(q_d, Q, A, tau):
    """The tangent guess scaled back into |A·w| ≤ τ (as dqreg starts)."""
    w0 = tangent_guess(q_d, Q)
    b = np.abs(A @ w0)
    return w0 * min(1.0, np.min(np.where(b > tau, tau / np.where(b > tau, b, 1), 1)))


def slsqp_reference(q_d, Q, A=None, tau=None, formulations=("dist", "dist_sq"), starts=("guess", "zero")):
    """Best SLSQP residual per problem over formulations × starts; also the runs themselves.

    With a bound, a run whose answer violates it by more than 1e-8 (relative) does not count.
    """
    n, k = Q.shape[:2]
    runs = {}
    for form in formulations:
        for start in starts:
            ws, ds, its, ts = [], [], [], []
            for i in range(n):
                if start == "zero":
                    w0 = np.zeros(k)
                elif tau is None:
                    w0 = tangent_guess(q_d[i], Q[i])
                else:
                    w0 = feasible_guess(q_d[i], Q[i], A[i], tau[i])
                w, d, it, t = slsqp(q_d[i], Q[i], w0, None if A is None else A[i],
                                    None if tau is None else tau[i], formulation=form)
                if tau is not None and np.any(np.abs(A[i] @ w) > tau[i] * (1 + 1e-8)):
                    d = np.inf
                ws.append(w), ds.append(d), its.append(it), ts.append(t)
            runs[(form, start)] = dict(w=np.array(ws), dist=np.array(ds), nit=np.array(its),
                                       seconds=np.array(ts))
    best = np.min(np.stack([r["dist"] for r in runs.values()]), axis=0)
    return best, runs


# ---------------------------------------------------------------------------------------------
