"""Stored programs (``kmfdq.stored``): a program exported once is served from its file by every later
wrapper, with the same results, pytrees, PRNG keys and donation as the jitted function."""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from kmfdq import stored


class Pair(NamedTuple):
    key: jax.Array
    x: jax.Array


@pytest.fixture
def store(tmp_path, monkeypatch):
    monkeypatch.setattr(stored, "directory", lambda: tmp_path)
    return tmp_path


def step_counting(traces: list):
    def step(p: Pair, scale):
        traces.append(1)  # runs only while JAX traces
        key, sub = jax.random.split(p.key)
        return Pair(key, p.x * scale + jax.random.uniform(sub, p.x.shape, p.x.dtype)), {"sum": p.x.sum()}
    return jax.jit(step, donate_argnums=0)


def test_a_stored_program_is_exported_once_and_then_loaded_with_the_same_results(store):
    traces = []
    pair = lambda: Pair(jax.random.key(1), jnp.arange(6.0).reshape(3, 2))
    want = step_counting([])(pair(), 2.0)
    donate = lambda args: [True] * len(jax.tree.leaves(args[0])) + [False] * len(jax.tree.leaves(args[1:]))
    first = stored.stored(step_counting(traces), "step", "k", donate)
    got = first(pair(), 2.0)
    assert len(traces) == 1 and len(list(store.glob("step-*.bin"))) == 1
    again = stored.stored(step_counting(traces), "step", "k")  # as another process would: a fresh wrapper
    got2 = again(pair(), 2.0)
    assert len(traces) == 1  # loaded, not traced
    for out in (got, got2):
        assert jax.tree.structure(out) == jax.tree.structure(want)
        assert jnp.issubdtype(out[0].key.dtype, jax.dtypes.prng_key)
        np.testing.assert_array_equal(jax.random.key_data(out[0].key), jax.random.key_data(want[0].key))
        np.testing.assert_array_equal(out[0].x, want[0].x)
        np.testing.assert_array_equal(out[1]["sum"], want[1]["sum"])
    other = stored.stored(step_counting(traces), "step", "another key")
    other(pair(), 2.0)
    assert len(traces) == 2 and len(list(store.glob("step-*.bin"))) == 2  # another key: its own program
    other(Pair(jax.random.key(1), jnp.ones((4, 2))), 2.0)
    assert len(traces) == 3 and other._cache_size() == 2  # other shapes: their own program too


def test_a_damaged_file_is_exported_afresh(store):
    traces = []
    x = Pair(jax.random.key(0), jnp.ones((2, 2)))
    stored.stored(step_counting(traces), "step", "k")(x, 1.0)
    (path,) = store.glob("step-*.bin")
    path.write_bytes(b"not a program")
    out = stored.stored(step_counting(traces), "step", "k")(x, 1.0)
    assert len(traces) == 2 and np.all(np.isfinite(out[0].x))


def test_without_a_store_the_function_is_called_as_it_is(monkeypatch):
    monkeypatch.setattr(stored, "directory", lambda: None)
    traces = []
    f = stored.stored(step_counting(traces), "step", "k")
    x = Pair(jax.random.key(0), jnp.ones((2, 2)))
    f(x, 1.0)
    f(Pair(jax.random.key(0), jnp.ones((2, 2))), 1.0)
    assert len(traces) == 1  # jit's own cache


def test_an_entry_point_keeps_the_compilation_cache_its_process_already_uses(monkeypatch, tmp_path):
    """``compile_cache.enable()`` without a path (what the experiments call) leaves a cache this process
    set, as the test session's: before, a study run in-process moved every later compile to
    ~/.cache/kmfdq/jax, and stored programs with it; a path or $JAX_COMPILATION_CACHE_DIR still wins."""
    from kmfdq import compile_cache

    before = jax.config.jax_compilation_cache_dir
    assert before
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    try:
        assert str(compile_cache.enable()) == before and jax.config.jax_compilation_cache_dir == before
        monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "env"))
        assert compile_cache.enable() == tmp_path / "env"
        assert compile_cache.enable(tmp_path / "arg") == tmp_path / "arg"
    finally:
        jax.config.update("jax_compilation_cache_dir", before)
