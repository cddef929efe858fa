"""XLA's CPU flags, which must be set before JAX's backend starts: code generation, and ``--host-devices N``.

``import kmfdq`` sets nothing. The ``kmfdq`` command, the scripts in ``experiments/`` and ``kmfdq.run``
(and its siblings) call :func:`apply_if_unstarted`, which sets the code-generation flag below only if
JAX's backend has not started yet and neither the user (a ``--xla_cpu_use_fusion_emitters`` of their own
in XLA_FLAGS, which wins) nor ``KMFDQ_XLA_FLAGS=0`` says otherwise; a study's provenance records the
XLA_FLAGS it ran with.

``cpu_codegen``: XLA's newer CPU fusion emitters turned off. With them,
MJX's steps of the 6- and 7-joint arms run orders of magnitude slower, the paper arm's barely
(``scripts/codegen.py`` measures it; figures in docs/performance.md). Setting the flag yourself
(``--xla_cpu_use_fusion_emitters=true`` in XLA_FLAGS) wins.

``--host-devices N``: split a CPU host into N XLA devices; by default one fewer than the cores (at
least one). Why not one per core: XLA runs each CPU device's program on its intra-op thread pool,
one thread per core, and the batched LAPACK kernels that MJX (Cholesky of the mass matrix) and DQreg
(eigh, solve) call every step split their batch over that same pool and wait for it. With as many
devices as pool threads, both threads can wait at once for work that no thread is left to run: a
study on 2 devices on this 2-core machine hung so, at 0 % CPU, both pool threads in
``ParallelBatchMap``'s wait inside ``lapack_ssyevd_ffi`` (gdb). With fewer devices than threads, one
thread is always free. Asking for more (``--host-devices 2`` on 2 cores) still works, at that risk.

XLA fixes the CPU device count when JAX starts, so ``apply`` runs before ``import jax`` (this
module imports nothing of JAX). The trial axis of a sweep is split over every device, so N devices
use N cores; each device steps the same lane batches, so results depend on N only through float32
round-off (docs/reproducibility.md). On a GPU host the GPUs are the devices and this changes nothing.
A device count already set in XLA_FLAGS (``--xla_force_host_platform_device_count``) wins.
"""

from __future__ import annotations

import os

FLAG = "--xla_force_host_platform_device_count"
CODEGEN_FLAG = "--xla_cpu_use_fusion_emitters"


def _add_flag(flag: str, value) -> None:
    """Appends ``flag=value`` to XLA_FLAGS unless the flag is there already (the user's setting wins)."""
    flags = os.environ.get("XLA_FLAGS", "")
    if flag not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {flag}={value}".strip()


def cpu_codegen() -> None:
    """Adds ``--xla_cpu_use_fusion_emitters=false`` to XLA_FLAGS unless it is there already (see above)."""
    _add_flag(CODEGEN_FLAG, "false")


def apply_if_unstarted() -> bool:
    """Sets the code-generation flag (``cpu_codegen``) if JAX's backend has not started and
    ``KMFDQ_XLA_FLAGS`` is not ``0``; returns whether the flag is now in effect for this process."""
    import sys

    if os.environ.get("KMFDQ_XLA_FLAGS", "1") == "0":
        return False
    if "jax" in sys.modules:
        from jax._src import xla_bridge

        if xla_bridge.backends_are_initialized():
            return CODEGEN_FLAG + "=false" in os.environ.get("XLA_FLAGS", "")
    cpu_codegen()
    return CODEGEN_FLAG + "=false" in os.environ.get("XLA_FLAGS", "")


def requested(argv: list[str], default: int) -> int:
    """The N of ``--host-devices N`` / ``--host-devices=N`` in argv, else default."""
    for i, arg in enumerate(argv):
        if arg == "--host-devices" and i + 1 < len(argv):
            return int(argv[i + 1])
        if arg.startswith("--host-devices="):
            return int(arg.split("=", 1)[1])
    return default


def default_count() -> int:
    """CPU devices by default: one fewer than the cores, at least one (see above)."""
    return max(1, (os.cpu_count() or 1) - 1)


def apply(argv: list[str], default: int | None = None) -> int:
    """What a command line sets before JAX starts: XLA_FLAGS for ``--host-devices`` (default:
    ``default_count()``) and the code-generation flag (:func:`apply_if_unstarted`); returns the count."""
    n = requested(argv, default_count() if default is None else default)
    if n > 1:
        _add_flag(FLAG, n)
    apply_if_unstarted()
    return n
