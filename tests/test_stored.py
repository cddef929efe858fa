"""Stored programs (``kmfdq._runtime.stored``): a program exported once is served from its file by every later
wrapper, with the same results, pytrees, PRNG keys and donation as the jitted function."""

from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from kmfdq._runtime import stored

from support import as_another_process, compiles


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
    as_another_process()
    again = stored.stored(step_counting(traces), "step", "k")  # a fresh wrapper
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
    as_another_process()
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
    from kmfdq._runtime import compile_cache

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


def _prefetched(name: str, key: str):
    """Starts ``prefetch`` as a fresh process would (nothing loaded yet) and waits for its load (the
    futures it left for the store's programs)."""
    as_another_process()
    before = set(stored._AHEAD)
    stored.prefetch(name, key)
    new = [f for p, f in list(stored._AHEAD.items()) if p not in before]
    for f in new:
        f.result()
    return new


def test_a_prefetched_program_serves_the_next_call_with_the_inputs_it_ran_with_last(store):
    """``prefetch`` loads, in the background, the program a name and key ran last (``<name>-*.last``):
    the next call with those inputs takes it, traced by no one and read from no file, with the same
    results and donation; a call with other inputs gets its own program."""
    traces = []
    pair = lambda: Pair(jax.random.key(1), jnp.arange(6.0).reshape(3, 2))
    donate = lambda args: [True] * len(jax.tree.leaves(args[0])) + [False] * len(jax.tree.leaves(args[1:]))
    want = stored.stored(step_counting(traces), "step", "k", donate)(pair(), 2.0)
    assert len(list(store.glob("step-*.last"))) == 1
    assert len(_prefetched("step", "k")) == 1
    for path in store.glob("step-*.bin"):
        path.unlink()  # served from the prefetched load, not from the file
    again = stored.stored(step_counting(traces), "step", "k", donate)
    got = again(pair(), 2.0)
    mine = lambda: [p for p in stored._AHEAD if p.parent == store]  # (other tests' loads may be pending)
    assert len(traces) == 1 and not mine()
    assert jnp.issubdtype(got[0].key.dtype, jax.dtypes.prng_key)
    np.testing.assert_array_equal(jax.random.key_data(got[0].key), jax.random.key_data(want[0].key))
    np.testing.assert_array_equal(got[0].x, want[0].x)
    np.testing.assert_array_equal(got[1]["sum"], want[1]["sum"])
    np.testing.assert_array_equal(again(pair(), 2.0)[0].x, want[0].x)  # called again: the same program
    assert again._cache_size() == 1
    stored.prefetch("step", "k")  # loaded in this process: not loaded again
    assert not mine()
    # the index now names the program of (4, 2) inputs: a prefetch loads that one, which (3, 2) inputs do not take
    stored.stored(step_counting(traces), "step", "k", donate)(Pair(jax.random.key(1), jnp.ones((4, 2))), 2.0)
    assert len(traces) == 2
    assert len(_prefetched("step", "k")) == 1
    fresh = stored.stored(step_counting(traces), "step", "k", donate)
    np.testing.assert_array_equal(fresh(pair(), 2.0)[0].x, want[0].x)
    assert len(traces) == 3  # its file was deleted above: exported afresh
    for p in mine():
        stored._AHEAD.pop(p)


def test_prefetch_without_an_index_or_a_store_does_nothing(store, monkeypatch):
    assert _prefetched("never ran", "k") == []
    (store / "step-x.last").write_bytes(b"not an index")
    monkeypatch.setattr(stored, "_index", lambda *a: store / "step-x.last")
    assert _prefetched("step", "k") == []
    monkeypatch.setattr(stored, "directory", lambda: None)
    assert _prefetched("step", "k") == []


@pytest.mark.parametrize("background", [True, False])
def test_a_program_made_ahead_from_shapes_serves_the_call_with_such_inputs(store, background):
    """``ahead(*specs)``: the program for inputs of those shapes and placements is exported now and compiled
    in the background (or now); the call with such arrays takes it, also when their sharding is an
    equivalent one (a 1-device mesh's ``P()`` for ``P("trials")``), with the jitted function's results."""
    from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

    traces = []
    mesh = Mesh(np.array(jax.devices()[:1]), ("trials",))
    on = lambda spec: NamedSharding(mesh, spec)
    donate = lambda args: [True] * len(jax.tree.leaves(args[0])) + [False] * len(jax.tree.leaves(args[1:]))
    f = stored.stored(step_counting(traces), "step", "k", donate)
    key = jax.random.key(3)
    spec = Pair(jax.ShapeDtypeStruct((), key.dtype, sharding=on(P())),
                jax.ShapeDtypeStruct((3, 2), jnp.float32, sharding=on(P("trials"))))
    f.ahead(spec, jax.ShapeDtypeStruct((), jnp.float32, sharding=on(P())), background=background)
    assert len(traces) == 1 and f._cache_size() == 1
    pair = lambda: Pair(jax.device_put(jax.random.key(3), on(P())),  # fresh buffers: the call donates them
                        jax.device_put(jnp.arange(6.0).reshape(3, 2), on(P())))
    want = step_counting([])(pair(), 2.0)
    got = f(pair(), jnp.float32(2.0))
    assert len(traces) == 1 and f._cache_size() == 1  # the program made ahead
    np.testing.assert_array_equal(got[0].x, want[0].x)
    np.testing.assert_array_equal(jax.random.key_data(got[0].key), jax.random.key_data(want[0].key))
    np.testing.assert_array_equal(f(pair(), jnp.float32(2.0))[1]["sum"], want[1]["sum"])


def test_a_cli_can_prefetch_before_the_simulator_is_imported():
    """``warm.prefetch`` needs the config and the controller's name only: a CLI starts the loads before
    importing MJX (the point of calling it early), so it must not import MJX itself."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    code = ("import sys; from kmfdq import config; from kmfdq.harness import prefetch; "
            "from kmfdq.controllers import registry; prefetch.start(config.SweepConfig(), registry.get(\"kmfdq\")); "
            "assert 'mujoco' not in sys.modules, sorted(m for m in sys.modules if 'mujoco' in m)")
    root = Path(__file__).resolve().parents[1]
    p = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=300,
                       env={**os.environ, "PYTHONPATH": str(root)})
    assert p.returncode == 0, p.stderr[-2000:]


def test_the_source_key_covers_every_subpackage(tmp_path):
    """An edit anywhere in the package, a subpackage's module included, changes what names a stored program."""
    import shutil

    root = Path(stored.__file__).resolve().parents[1]
    copy = tmp_path / "kmfdq"
    shutil.copytree(root, copy, ignore=shutil.ignore_patterns("__pycache__"))
    before = stored.source_hash(copy)
    assert stored.source_hash(copy) == before and stored.source_hash(root) == before
    deep = copy / "sim" / "primitives.py"
    deep.write_text(deep.read_text() + "\n# an edit\n")
    edited = stored.source_hash(copy)
    assert edited != before
    (copy / "harness" / "new_module.py").write_text("X = 1\n")
    assert stored.source_hash(copy) not in (before, edited)


def test_a_fresh_wrapper_in_the_same_process_takes_the_program_compiled_there(store):
    """A rollout made afresh (its cache evicted) wraps the same files again: it neither reads nor compiles them
    (a compile for inputs of an equivalent but other sharding would miss XLA's persistent cache)."""
    traces = []
    pair = lambda: Pair(jax.random.key(1), jnp.arange(6.0).reshape(3, 2))
    want = stored.stored(step_counting(traces), "step", "k")(pair(), 2.0)
    for path in store.glob("step-*.bin"):
        path.unlink()  # not read again
    with compiles() as compiled:
        got = stored.stored(step_counting(traces), "step", "k")(pair(), 2.0)
    assert len(traces) == 1 and not compiled
    np.testing.assert_array_equal(got[0].x, want[0].x)
