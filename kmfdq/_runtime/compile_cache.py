"""JAX's persistent compilation cache, on by default for kmfdq's experiments and tests."""

from __future__ import annotations

import os
from pathlib import Path

import jax


def enable(path: str | os.PathLike | None = None) -> Path:
    """Caches compiled XLA programs across processes in ``path``, else $JAX_COMPILATION_CACHE_DIR, else
    the cache this process already uses, else ~/.cache/kmfdq/jax.

    An entry point calls it with no path: in a process that set its own cache (a test session, a
    notebook), running a study keeps that cache instead of moving every later compile to the default.
    """
    path = Path(path or os.environ.get("JAX_COMPILATION_CACHE_DIR") or jax.config.jax_compilation_cache_dir
                or Path.home() / ".cache" / "kmfdq" / "jax")
    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path
