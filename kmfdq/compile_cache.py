"""JAX's persistent compilation cache, on by default for kmfdq's experiments and tests."""

from __future__ import annotations

import os
from pathlib import Path

import jax


def enable(path: str | os.PathLike | None = None) -> Path:
    """Caches compiled XLA programs across processes in ``path``, else $JAX_COMPILATION_CACHE_DIR,
    else ~/.cache/kmfdq/jax."""
    path = Path(path or os.environ.get("JAX_COMPILATION_CACHE_DIR") or Path.home() / ".cache" / "kmfdq" / "jax")
    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path
