"""What produced a result: package versions, git commit, devices, a config hash, and where the time went.

Every metrics.json carries ``provenance`` (``collect``), so a figure in a table can be traced to the
code, libraries and machine that measured it. ``timing`` splits a study's wall time into JAX's
compilation work (tracing, lowering to StableHLO, and XLA compiling or loading from the persistent
cache, as JAX's own monitoring events report them) and the rest (stepping, host packing, writing).
Compilation on another thread (``kmfdq._runtime.stored.prefetch``) overlaps the study's own work and is
reported apart, as ``background_s``; the study's wait for it counts as XLA time.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import platform
import subprocess
import threading
import time
from pathlib import Path

import jax
import jax.monitoring

from kmfdq._runtime import xla_flags
from kmfdq._runtime.versions import PACKAGES, versions  # noqa: F401  (part of this module's surface)

__all__ = ["collect", "timing", "versions", "git_commit", "config_hash", "process_age_s"]

_COMPILE_EVENTS = {
    "/jax/core/compile/jaxpr_trace_duration": "trace_s",
    "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower_s",
    "/jax/core/compile/backend_compile_duration": "xla_s",  # an XLA compile or a persistent-cache load
    "/kmfdq/stored/prefetch_wait_duration": "xla_s",  # waiting for a program loading in the background
}


def git_commit(path: Path = Path(__file__).resolve().parent) -> dict | None:
    """The commit of the checkout this package runs from, and whether its tracked files differ; None outside git."""
    try:
        run = lambda *a: subprocess.run(["git", *a], cwd=path, capture_output=True, text=True, timeout=10, check=True)
        commit = run("rev-parse", "HEAD").stdout.strip()
        dirty = bool(run("status", "--porcelain", "--untracked-files=no").stdout.strip())
    except (OSError, subprocess.SubprocessError):
        return None
    return {"commit": commit, "dirty": dirty}


def config_hash(config_yaml: str) -> str:
    """sha256 of the config as written to config.yaml (every field resolved), so equal hashes mean equal settings."""
    return hashlib.sha256(config_yaml.encode()).hexdigest()


def process_age_s() -> float | None:
    """Seconds since this process started (Linux /proc), else None: the start-up before a study began."""
    try:
        with open("/proc/self/stat") as f:
            start_ticks = int(f.read().rsplit(")", 1)[1].split()[19])
        with open("/proc/uptime") as f:
            uptime = float(f.read().split()[0])
        return max(uptime - start_ticks / os.sysconf("SC_CLK_TCK"), 0.0)
    except (OSError, ValueError, IndexError, AttributeError):
        return None


@contextlib.contextmanager
def timing():
    """Yields a dict that, on exit, holds wall_s, compile_s (trace_s + lower_s + xla_s), run_s, compiles,
    cache_hits, and background_s: compilation on other threads, overlapping the wall time (not in compile_s)."""
    out = {"trace_s": 0.0, "lower_s": 0.0, "xla_s": 0.0, "background_s": 0.0, "compiles": 0, "cache_hits": 0}
    me = threading.get_ident()

    def on_duration(event: str, secs: float, **_) -> None:
        if event in _COMPILE_EVENTS:
            out[_COMPILE_EVENTS[event] if threading.get_ident() == me else "background_s"] += secs
            out["compiles"] += event.endswith("backend_compile_duration")

    def on_event(event: str, **_) -> None:
        out["cache_hits"] += event == "/jax/compilation_cache/cache_hits"

    jax.monitoring.register_event_duration_secs_listener(on_duration)
    jax.monitoring.register_event_listener(on_event)
    t0 = time.perf_counter()
    try:
        yield out
    finally:
        out["wall_s"] = time.perf_counter() - t0
        jax.monitoring.unregister_event_duration_listener(on_duration)
        jax.monitoring.unregister_event_listener(on_event)
        out["compile_s"] = out["trace_s"] + out["lower_s"] + out["xla_s"]
        out["run_s"] = out["wall_s"] - out["compile_s"]


def collect(config_yaml: str, timed: dict, started_after_s: float | None) -> dict:
    """The provenance block of a metrics.json: versions, commit, devices, XLA flags (and those of kmfdq's that
    this jaxlib does not know, left out), config hash and the time split."""
    devices = jax.devices()
    return {
        "versions": versions(),
        "git": git_commit(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "device_kind": devices[0].device_kind,
        "device_count": len(devices),
        "x64": bool(jax.config.jax_enable_x64),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),  # this process's (JAX's backend reads them when it starts)
        "xla_flags_unknown": xla_flags.unknown(),  # kmfdq's flags this jaxlib does not know: never set
        "config_sha256": config_hash(config_yaml),
        "time": {"process_age_at_start_s": started_after_s,
                 **{k: timed[k] for k in ("wall_s", "compile_s", "trace_s", "lower_s", "xla_s", "run_s",
                                           "background_s", "compiles", "cache_hits")}},
    }
