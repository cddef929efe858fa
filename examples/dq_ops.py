"""The DQ ops in your own JAX code: jit, vmap and grad work on every op, broadcasting over leading axes."""
import jax
import jax.numpy as jnp

from kmfdq import dq, quat

a = dq.from_rt(quat.from_axis_angle(jnp.array([0.0, 0.0, 1.0]), 0.3), jnp.array([0.5, 0.0, 0.1]))
b = dq.from_rt(quat.from_euler_xyz(jnp.array([0.1, -0.2, 0.4])), jnp.array([0.2, 0.4, 0.0]))

mid = jax.jit(dq.sclerp)(a, b, 0.5)                                  # eq. 8, the shortest path
ts = jnp.linspace(0, 1, 11)
path = jax.vmap(dq.sclerp, in_axes=(None, None, 0))(a, b, ts)        # (11, 8)
g = jax.grad(lambda x: dq.dist(x, b))(a)                             # eq. 10, d dist / d a
w = jnp.array([0.5, 1.5])
combo = dq.lc(jnp.stack([dq.rel(a, b), dq.rel(b, a)]), w)            # eqs. 12-15
print(f"dist(a, b) = {float(dq.dist(a, b)):.4f}, halfway {float(dq.dist(a, mid)):.4f}, path {path.shape}")
