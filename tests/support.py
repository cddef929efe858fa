"""What the DQ and quaternion test modules share."""

import jax
import jax.numpy as jnp
import numpy as np


def ambient_dtype():
    """The ambient float dtype (float32, or float64 under JAX_ENABLE_X64=1)."""
    return jnp.zeros(()).dtype


def check_derivatives(name, f, args):
    """Values, jax.grad (of a fixed random projection), jacfwd and jacrev of f w.r.t. all args are
    finite at every point (one jitted, vmapped program per op); f may return a pytree."""
    args = tuple(jnp.asarray(np.asarray(a), ambient_dtype()) for a in args)
    argnums = tuple(range(len(args)))
    proj = jax.tree_util.tree_map(
        lambda s: jnp.asarray(np.random.default_rng(0).normal(size=s.shape), ambient_dtype()), jax.eval_shape(f, *(a[0] for a in args))
    )
    scalar = lambda *a: sum(jnp.sum(p * o) for p, o in zip(jax.tree_util.tree_leaves(proj), jax.tree_util.tree_leaves(f(*a))))  # noqa: E731
    transforms = {"value": f, "grad": jax.grad(scalar, argnums), "jacfwd": jax.jacfwd(f, argnums), "jacrev": jax.jacrev(f, argnums)}

    @jax.jit
    def all_finite(*a):
        def point(*b):
            return {k: jnp.all(jnp.array([jnp.all(jnp.isfinite(l)) for l in jax.tree_util.tree_leaves(tr(*b))])) for k, tr in transforms.items()}

        return jax.vmap(point)(*a)

    res = all_finite(*args)
    bad = {k: np.nonzero(~np.asarray(v))[0].tolist() for k, v in res.items() if not np.all(np.asarray(v))}
    assert not bad, f"{name}: non-finite at point indices {bad}"
