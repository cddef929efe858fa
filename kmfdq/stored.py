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
"""

from __future__ import annotations

import hashlib
import os
import pickle
import re
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp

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

        raw_specs = [jax.ShapeDtypeStruct(jax.random.key_data(x).shape if _is_key(x) else x.shape,
                                          jax.random.key_data(x).dtype if _is_key(x) else x.dtype,
                                          sharding=getattr(x, "sharding", None)) for x in leaves]
        exported = jax.export.export(jax.jit(flat_fn))(*raw_specs)
        out_tree, keys_out = box["out_tree"], box["keys_out"]
        store.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_bytes(pickle.dumps({"hlo": exported.serialize(), "out_tree": out_tree, "keys_out": keys_out}))
        os.replace(tmp, path)
    donated = tuple(i for i, d in enumerate(donate(args) if donate else []) if d)
    return jax.jit(exported.call, donate_argnums=donated), out_tree, keys_out
