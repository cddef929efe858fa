"""A study's jitted programs kept on disk as serialized StableHLO (``jax.export``), so that a process
which finds them skips tracing and lowering them: a warm start then costs XLA's load of the compiled
code from the persistent cache, not the seconds of Python tracing an MJX step takes.

``stored(fn, name, key, donate)`` wraps a jitted function of pytrees. At its first call for a given
input structure, shapes and shardings it looks for its file under the store (``directory()``). Found:
the program is deserialized and called. Not found: ``fn`` is exported (traced once, as jit would) and
written. ``key`` must name everything the program depends on besides its inputs (the study's program
key, the controller, ...); :func:`source_key` adds kmfdq's own source, the library versions and the
JAX settings, so an edit or an upgrade never runs a stale program. Typed PRNG keys cross the boundary
as their raw key data.

Loading a stored program still costs XLA's load of its executable from the persistent cache (a second
and more for a study's chunk program on a 2-core CPU). ``prefetch()`` starts that load in a background
thread, from an index of the program each name and key ran last, so that it overlaps the host's own
work (drawing trials, FK, the start) instead of following it. Where nothing is stored yet, a wrapper's
``ahead(*specs)`` exports the program for inputs of those shapes and leaves XLA's compile of it to the
same thread. Inputs are matched by placement (``_place``), not by sharding object, so that a program
made from shapes serves arrays whose shardings are equivalent. A program compiled once serves every later
wrapper of its file in the process (a rollout made afresh), compiled for inputs of the sharding it met first.
"""

from __future__ import annotations

import concurrent.futures
import functools
import hashlib
import os
import pickle
import re
import threading
import time
from pathlib import Path
from typing import Callable

import jax
import jax.monitoring
import jax.numpy as jnp
import numpy as np

__all__ = ["stored", "prefetch", "directory", "source_key"]

_SOURCE: str | None = None
_AHEAD: dict[Path, concurrent.futures.Future] = {}  # program file → its load started by prefetch()
_LOADED: set[Path] = set()  # program files this process loaded or wrote (not prefetched again)
_COMPILED: dict[Path, tuple] = {}  # program file → (file, compiled program, output tree, key impls), this process
_LOCK = threading.RLock()
_POOL: concurrent.futures.ThreadPoolExecutor | None = None


def directory() -> Path | None:
    """Where stored programs live: ``<cache>-exported/`` beside JAX's persistent compilation cache; None
    while that cache is off or under ``jax.distributed`` (then programs are traced as usual)."""
    cache = jax.config.jax_compilation_cache_dir
    if not cache or jax.process_count() > 1:  # several processes: each traces (their meshes are their own)
        return None
    return Path(cache).parent / (Path(cache).name + "-exported")


def source_key() -> str:
    """A hash of kmfdq's source files, the versions of the libraries they run on and JAX's numeric settings."""
    global _SOURCE
    if _SOURCE is None:
        from kmfdq._runtime.versions import versions

        h = hashlib.sha256(source_hash(Path(__file__).resolve().parents[1]).encode())
        h.update(repr(sorted(versions().items())).encode())
        _SOURCE = h.hexdigest()
    h = hashlib.sha256(_SOURCE.encode())
    h.update(repr((bool(jax.config.jax_enable_x64), os.environ.get("XLA_FLAGS", ""), jax.default_backend(),
                   jax.device_count())).encode())
    return h.hexdigest()


def source_hash(root: Path) -> str:
    """A hash of every Python file under the package folder ``root``, subpackages included, with its path."""
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


def _signature(leaves) -> str:
    """Shapes, dtypes and placements (``_place``) of the flat inputs."""
    parts = [(tuple(x.shape), str(x.dtype), _place(getattr(x, "sharding", None))) for x in leaves]
    return hashlib.sha256(repr(parts).encode()).hexdigest()[:16]


@functools.lru_cache(maxsize=256)
def _place(sharding) -> tuple | None:
    """Where a sharding puts an input, alike for equivalent shardings: on one device, the device (a
    1-device mesh's ``P()`` and ``P("trials")`` are one placement: a stored program's outputs come back
    as the one, a shard_map's as the other); on a mesh, its devices and the spec without trailing Nones."""
    if sharding is None:
        return None
    devices = sorted(d.id for d in sharding.device_set)
    mesh = getattr(sharding, "mesh", None)
    if len(devices) == 1 or not hasattr(mesh, "devices"):
        return ("devices", tuple(devices))
    spec = tuple(sharding.spec)
    while spec and spec[-1] is None:
        spec = spec[:-1]
    return ("mesh", tuple(d.id for d in mesh.devices.flat), mesh.devices.shape, tuple(mesh.axis_names), spec)


def _sig(tree, leaves) -> tuple:
    """What tells a wrapper's programs apart, per call (the chunk loop's hot path): the input structure and
    each input's shape, dtype and placement, hashable, with no hashing of reprs."""
    return tree, tuple((x.shape, x.dtype, _place(getattr(x, "sharding", None))) for x in leaves)


def _is_key(x) -> bool:
    return jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def _key_impl(x):
    """The PRNG implementation of a key array, or of a ShapeDtypeStruct of keys (from its dtype, whose
    ``_impl`` is the only public-facing way there: ``jax.random.key_impl`` takes arrays alone)."""
    return jax.random.key_impl(x) if isinstance(x, jax.Array) else x.dtype._impl


def _raw(x) -> jax.ShapeDtypeStruct:
    """A flat input (an array or a ShapeDtypeStruct) as the program takes it: a key as its raw data."""
    r = jax.eval_shape(jax.random.key_data, x) if _is_key(x) else x
    return jax.ShapeDtypeStruct(r.shape, r.dtype, sharding=getattr(x, "sharding", None))


def stored(fn: Callable, name: str, key: str, donate: Callable[[tuple], list[bool]] | None = None) -> Callable:
    """``fn`` (jitted, of pytrees) served from the store when its file exists (see the module docstring).

    ``donate(args)`` says, per flat input leaf, whether its buffer may be reused for the outputs (as
    jit's ``donate_argnums``)."""
    programs: dict = {}

    def call(*args):
        store = directory()
        if store is None:
            return fn(*args)
        leaves, tree = jax.tree.flatten(args)
        leaves = [x if hasattr(x, "shape") else jnp.asarray(x) for x in leaves]  # a Python number: an array
        sig = _sig(tree, leaves)
        if sig not in programs:
            programs[sig] = _load_or_export(fn, name, key, args, leaves, tree, store, donate)
        path, run, out_tree, keys_out = programs[sig]
        raw = [jax.random.key_data(x) if _is_key(x) else x for x in leaves]
        if not isinstance(run, jax.stages.Compiled):
            if isinstance(run, tuple):  # compiling in the background (``ahead``): wait for it
                run = _wait(*run)
            if not isinstance(run, jax.stages.Compiled):  # compiled here, for these inputs
                run = run.lower(*map(_raw, raw)).compile()
            programs[sig] = _COMPILED[path] = path, run, out_tree, keys_out
        flat = run(*raw)
        flat = [jax.random.wrap_key_data(x, impl=impl) if impl else x for x, impl in zip(flat, keys_out)]
        return jax.tree.unflatten(out_tree, flat)

    def ahead(*specs, background: bool = True) -> None:
        """Gets the program for inputs shaped as ``specs`` (arrays, or ShapeDtypeStructs with shardings)
        ready before its call: exported (or read from its file) here, and compiled by XLA in the background
        thread, the caller going on (a call with such inputs waits for it), or here with ``background=False``."""
        store = directory()
        if store is None:
            return
        leaves, tree = jax.tree.flatten(specs)
        sig = _sig(tree, leaves)
        if sig in programs:
            return
        path, run, out_tree, keys_out = _load_or_export(fn, name, key, specs, leaves, tree, store, donate)
        if not isinstance(run, jax.stages.Compiled):  # (a prefetched load is compiled already)
            jitted, raw = run, [_raw(x) for x in leaves]
            compile_ = lambda: jitted.lower(*raw).compile()
            run = (_pool().submit(compile_), jitted) if background else compile_()
        programs[sig] = path, run, out_tree, keys_out
        if isinstance(run, jax.stages.Compiled):
            _COMPILED[path] = programs[sig]

    # as jit's: how many programs (input structures, shapes and shardings) it holds
    call._cache_size = lambda: len(programs) if programs else fn._cache_size()
    call.ahead, call.jitted = ahead, fn
    return call


def _pool() -> concurrent.futures.ThreadPoolExecutor:
    """The one background thread that loads and compiles programs ahead of their calls."""
    global _POOL
    with _LOCK:
        if _POOL is None:
            _POOL = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="kmfdq-prefetch")
        return _POOL


def _wait(fut: concurrent.futures.Future, fallback):
    """The compiled program a background compile gives (its wait reported to ``provenance.timing``);
    ``fallback`` (the jitted program, compiled at its call) if that compile failed."""
    t = time.perf_counter()
    try:
        return fut.result()
    except Exception:
        return fallback
    finally:
        jax.monitoring.record_event_duration_secs("/kmfdq/stored/prefetch_wait_duration", time.perf_counter() - t)


def _index(store: Path, name: str, key: str) -> Path:
    """The file naming the program ``name`` under ``key`` ran last (its inputs' shapes are not known before the
    call)."""
    return store / f"{name}-{hashlib.sha256(f'{key}|{source_key()}'.encode()).hexdigest()[:24]}.last"


def _specs(leaves) -> list[tuple]:
    """Per flat input (raw key data for keys): shape, dtype and its mesh sharding as it was (devices, mesh
    shape, axes, partition spec), not its ``_place``: the persistent cache keys a compile by the exact
    shardings, and a prefetch that lowered for an equivalent one (a single device for a 1-device mesh)
    would compile the chunk program afresh (docs/performance.md)."""
    out = []
    for r in map(_raw, leaves):
        mesh = getattr(r.sharding, "mesh", None)
        place = None
        if mesh is not None and hasattr(mesh, "devices"):
            place = ("mesh", [d.id for d in mesh.devices.flat], mesh.devices.shape, mesh.axis_names, r.sharding.spec)
        out.append((tuple(r.shape), str(r.dtype), place))
    return out


def prefetch(name: str, key: str) -> bool:
    """Starts loading, in a background thread, the program ``name`` under ``key`` ran last in any process
    (the index ``_index``), compiled for the inputs it had then. A later call with those inputs takes it
    (waiting if the load is under way, doing it itself if the load has not begun); other inputs, a missing
    or unreadable index, or a store that is off: nothing happens. True when the program is loading or
    was loaded in this process."""
    store = directory()
    if store is None:
        return False
    try:
        info = pickle.loads(_index(store, name, key).read_bytes())
        path = store / info["file"]
    except Exception:
        return False
    pool = _pool()
    with _LOCK:
        if path in _AHEAD or path in _LOADED:
            return True
        if not path.is_file():
            return False
        _AHEAD[path] = pool.submit(_compile_ahead, path, info)
        return True


def _compile_ahead(path: Path, info: dict):
    blob = pickle.loads(path.read_bytes())
    exported = jax.export.deserialize(blob["hlo"])
    devices = {d.id: d for d in jax.devices()}
    specs = []
    for shape, dtype, place in info["specs"]:
        sharding = None
        if place is not None:
            _, ids, mesh_shape, axes, spec = place
            mesh = jax.sharding.Mesh(np.array([devices[i] for i in ids]).reshape(mesh_shape), axes)
            sharding = jax.sharding.NamedSharding(mesh, spec)
        specs.append(jax.ShapeDtypeStruct(shape, dtype, sharding=sharding))
    compiled = jax.jit(exported.call, donate_argnums=tuple(info["donated"])).lower(*specs).compile()
    return compiled, blob["outputs"]


def _taken(path: Path):
    """The program prefetch() loaded for ``path`` (its name says the inputs' shapes and placements, so
    the inputs it was compiled for are these, up to equivalent shardings); None: load it here."""
    with _LOCK:
        fut = _AHEAD.pop(path, None)
        _LOADED.add(path)
    if fut is None or fut.cancel():
        return None
    got = _wait(fut, None)
    if got is None:
        return None
    compiled, outputs = got
    # the output structure is unpickled here: in the background thread it would import MJX's types
    # while this thread imports them, and wait for the GIL at every step
    return compiled, *pickle.loads(outputs)


def _load_or_export(fn, name, key, args, leaves, tree, store: Path, donate):
    impls_in = [_key_impl(x) if _is_key(x) else None for x in leaves]
    tree_text = re.sub(r" at 0x[0-9a-f]+", "", repr(tree))  # MJX's contact node prints object addresses
    ident = hashlib.sha256(f"{key}|{source_key()}|{tree_text}|{_signature(leaves)}".encode()).hexdigest()[:24]
    path = store / f"{name}-{ident}.bin"
    # A program this process compiled already, for a wrapper made afresh (a rollout's cache evicted or
    # cleared): compiling it again from its file, for inputs of an equivalent but other sharding, would be
    # another module to XLA's persistent cache, so a full compile.
    if path in _COMPILED:
        return _COMPILED[path]
    ahead = _taken(path)
    if ahead is not None:
        _COMPILED[path] = path, *ahead
        return _COMPILED[path]
    if path.is_file():
        try:
            blob = pickle.loads(path.read_bytes())
            exported = jax.export.deserialize(blob["hlo"])
            out_tree, keys_out = pickle.loads(blob["outputs"])
        except Exception:  # a file from an interrupted write or another version: export afresh
            path.unlink(missing_ok=True)
            return _load_or_export(fn, name, key, args, leaves, tree, store, donate)
    else:
        box = {}

        def flat_fn(*raw):
            xs = [jax.random.wrap_key_data(x, impl=impl) if impl else x for x, impl in zip(raw, impls_in)]
            out = fn(*jax.tree.unflatten(tree, xs))
            out_leaves, box["out_tree"] = jax.tree.flatten(out)
            box["keys_out"] = [jax.random.key_impl(x) if _is_key(x) else None for x in out_leaves]
            return [jax.random.key_data(x) if _is_key(x) else x for x in out_leaves]

        exported = jax.export.export(jax.jit(flat_fn))(*[_raw(x) for x in leaves])
        out_tree, keys_out = box["out_tree"], box["keys_out"]
        store.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        outputs = pickle.dumps((out_tree, keys_out))
        tmp.write_bytes(pickle.dumps({"hlo": exported.serialize(), "outputs": outputs}))
        os.replace(tmp, path)
    donated = tuple(i for i, d in enumerate(donate(args) if donate else []) if d)
    _write_index(_index(store, name, key), {"file": path.name, "specs": _specs(leaves), "donated": donated})
    return path, jax.jit(exported.call, donate_argnums=donated), out_tree, keys_out


def _write_index(index: Path, info: dict) -> None:
    """Records the program a name and key ran (unless the index says so already)."""
    blob = pickle.dumps(info)
    try:
        if index.is_file() and index.read_bytes() == blob:
            return
        tmp = index.with_name(f".{index.name}.{os.getpid()}.tmp")
        tmp.write_bytes(blob)
        os.replace(tmp, index)
    except OSError:  # an index is an optimisation: a store that cannot take it still serves programs
        pass
