"""A study's jitted programs kept on disk, compiled (``jax.experimental.serialize_executable``) and as
serialized StableHLO (``jax.export``), so that a process which finds them skips tracing, lowering and
XLA: a warm start then costs the load of the compiled code, not the seconds of Python tracing an MJX
step takes.

``stored(fn, name, key, donate)`` wraps a jitted function of pytrees. At its first call for a given
input structure, shapes and shardings it looks for its files under the store (``directory()``). The
executable (``.exe``) found: it is loaded and called. Else the StableHLO (``.bin``) found: it is
deserialized and compiled. Neither: ``fn`` is exported (traced once, as jit would), then compiled; both
files are written (the executable only from a fresh XLA compile, see ``_load_or_export``). ``key`` must name everything the program depends on besides its inputs (the study's program
key, the controller, ...); :func:`source_key` adds kmfdq's own source, the library versions and the
JAX settings, so an edit or an upgrade never runs a stale program. Typed PRNG keys cross the boundary
as their raw key data.
"""

from __future__ import annotations

import functools
import hashlib
import os
import pickle
import re
import time
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
from jax.experimental import serialize_executable

__all__ = ["stored", "directory", "source_key"]

_SOURCE: str | None = None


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
        from kmfdq import provenance

        h = hashlib.sha256()
        for path in sorted(Path(__file__).resolve().parent.glob("*.py")):
            h.update(path.name.encode() + path.read_bytes())
        h.update(repr(sorted(provenance.versions().items())).encode())
        _SOURCE = h.hexdigest()
    h = hashlib.sha256(_SOURCE.encode())
    h.update(repr((bool(jax.config.jax_enable_x64), os.environ.get("XLA_FLAGS", ""), jax.default_backend(),
                   jax.device_count())).encode())
    return h.hexdigest()


def _signature(leaves) -> str:
    """Shapes, dtypes and shardings of the flat inputs."""
    parts = []
    for x in leaves:
        sharding = getattr(x, "sharding", None)
        parts.append((tuple(x.shape), str(x.dtype), repr(getattr(sharding, "spec", None))))
    return hashlib.sha256(repr(parts).encode()).hexdigest()[:16]


def _is_key(x) -> bool:
    return jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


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
        # per call (the chunk loop's hot path): hashable avals and shardings, no hashing of reprs
        sig = (tree, tuple((x.shape, x.dtype, getattr(x, "sharding", None)) for x in leaves))
        if sig not in programs:
            programs[sig] = _load_or_export(fn, name, key, args, leaves, tree, store, donate)
        run, out_tree, keys_out = programs[sig]
        raw = [jax.random.key_data(x) if _is_key(x) else x for x in leaves]
        flat = run(*raw)
        flat = [jax.random.wrap_key_data(x, impl=impl) if impl else x for x, impl in zip(flat, keys_out)]
        return jax.tree.unflatten(out_tree, flat)

    # as jit's: how many programs (input structures, shapes and shardings) it holds
    call._cache_size = lambda: len(programs) if programs else fn._cache_size()
    return call


def _load_or_export(fn, name, key, args, leaves, tree, store: Path, donate):
    impls_in = [jax.random.key_impl(x) if _is_key(x) else None for x in leaves]
    tree_text = re.sub(r" at 0x[0-9a-f]+", "", repr(tree))  # MJX's contact node prints object addresses
    ident = hashlib.sha256(f"{key}|{source_key()}|{tree_text}|{_signature(leaves)}".encode()).hexdigest()[:24]
    path = store / f"{name}-{ident}.bin"
    exe = path.with_suffix(".exe")
    if exe.is_file():
        try:
            return _load_executable(exe)
        except Exception:  # an interrupted write, another version: compile it afresh
            exe.unlink(missing_ok=True)
    raw_specs = [jax.ShapeDtypeStruct(jax.random.key_data(x).shape if _is_key(x) else x.shape,
                                      jax.random.key_data(x).dtype if _is_key(x) else x.dtype,
                                      sharding=getattr(x, "sharding", None)) for x in leaves]
    if path.is_file():
        try:
            blob = pickle.loads(path.read_bytes())
            exported = jax.export.deserialize(blob["hlo"])
            out_tree, keys_out = blob["out_tree"], blob["keys_out"]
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

        exported = jax.export.export(jax.jit(flat_fn))(*raw_specs)
        out_tree, keys_out = box["out_tree"], box["keys_out"]
        _write(path, {"hlo": exported.serialize(), "out_tree": out_tree, "keys_out": keys_out})

    def program(*raw):
        return exported.call(*raw)

    # A name of its own gives the program a persistent-cache key of its own (the key starts with it), so
    # the compile below is a fresh one unless this very file was lost; a cache hit is not written as an
    # executable, since jaxlib re-serializes a cache-loaded CPU executable without some of its kernels.
    program.__name__ = program.__qualname__ = f"stored_{name}_{ident}"
    donated = tuple(i for i, d in enumerate(donate(args) if donate else []) if d)
    compiled, fresh = _compile_fresh(program, donated, raw_specs)
    if fresh:
        try:
            _write_executable(exe, compiled, out_tree, keys_out)
        except Exception:  # a backend that cannot serialize its executables: the StableHLO file serves
            pass
    return compiled, out_tree, keys_out


def _write_executable(path: Path, compiled, out_tree, keys_out) -> None:
    payload, in_tree, out_flat = serialize_executable.serialize(compiled)
    devices = [d.id for d in compiled.input_shardings[0][0]._device_assignment]
    _write(path, {"exe": payload, "in_tree": in_tree, "out_flat": out_flat, "devices": devices,
                  "out_tree": out_tree, "keys_out": keys_out})


def _load_executable(path: Path):
    """A compiled program from its file: no tracing, lowering, XLA or cache-key hashing (counted as XLA
    time in ``provenance``, as a persistent-cache load is)."""
    t = time.perf_counter()
    _linalg_ready()
    blob = pickle.loads(path.read_bytes())
    by_id = {d.id: d for d in jax.devices()}
    compiled = serialize_executable.deserialize_and_load(blob["exe"], blob["in_tree"], blob["out_flat"],
                                                         execution_devices=[by_id[i] for i in blob["devices"]])
    jax.monitoring.record_event_duration_secs("/jax/core/compile/backend_compile_duration", time.perf_counter() - t)
    return compiled, blob["out_tree"], blob["keys_out"]


def _compile_fresh(program, donated, specs):
    """``program`` compiled, and whether XLA compiled it (not a persistent-cache load)."""
    hits = []

    def on_event(event: str, **_) -> None:
        if event == "/jax/compilation_cache/cache_hits":
            hits.append(event)

    jax.monitoring.register_event_listener(on_event)
    try:
        return jax.jit(program, donate_argnums=donated).lower(*specs).compile(), not hits
    finally:
        jax.monitoring.unregister_event_listener(on_event)


@functools.cache
def _linalg_ready() -> None:
    """Lower one small linear-algebra program: jaxlib binds its LAPACK kernels at the first such lowering,
    and an executable loaded without any would call them unbound (a segmentation fault, not an error)."""
    jax.jit(jnp.linalg.cholesky).lower(jax.ShapeDtypeStruct((1, 1), jnp.float32))


def _write(path: Path, blob: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(pickle.dumps(blob))
    os.replace(tmp, path)
