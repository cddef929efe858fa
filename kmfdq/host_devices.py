"""XLA's CPU flags, which must be set before JAX starts: code generation, and ``--host-devices N``.

``cpu_codegen`` (applied by ``import kmfdq``): XLA's newer CPU fusion emitters turned off. With them,
MJX's steps of the 6- and 7-joint arms run orders of magnitude slower, the paper arm's barely
(``experiments/bench_codegen.py`` measures it; figures in the README). Setting the flag yourself
(``--xla_cpu_use_fusion_emitters=true`` in XLA_FLAGS) wins.

``--host-devices N``: split a CPU host into N XLA devices, one per core by default.

XLA fixes the CPU device count when JAX starts, so ``apply`` runs before ``import jax`` (this
module imports nothing of JAX). The trial axis of a sweep is split over every device, so N devices
use N cores; each device steps the same lane batches, so results depend on N only through float32
round-off (the README's reproducibility note). On a GPU host the GPUs are the devices and this changes nothing. A device count already set
in XLA_FLAGS (``--xla_force_host_platform_device_count``) wins.
"""

from __future__ import annotations

import os

FLAG = "--xla_force_host_platform_device_count"
CODEGEN_FLAG = "--xla_cpu_use_fusion_emitters"


def cpu_codegen() -> None:
    """Adds ``--xla_cpu_use_fusion_emitters=false`` to XLA_FLAGS unless it is there already (see above)."""
    flags = os.environ.get("XLA_FLAGS", "")
    if CODEGEN_FLAG not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {CODEGEN_FLAG}=false".strip()


def requested(argv: list[str], default: int) -> int:
    """The N of ``--host-devices N`` / ``--host-devices=N`` in argv, else default."""
    for i, arg in enumerate(argv):
        if arg == "--host-devices" and i + 1 < len(argv):
            return int(argv[i + 1])
        if arg.startswith("--host-devices="):
            return int(arg.split("=", 1)[1])
    return default


def apply(argv: list[str], default: int | None = None) -> int:
    """Sets XLA_FLAGS for ``--host-devices`` (default: one device per CPU core); returns the count asked for."""
    n = requested(argv, (os.cpu_count() or 1) if default is None else default)
    flags = os.environ.get("XLA_FLAGS", "")
    if n > 1 and FLAG not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {FLAG}={n}".strip()
    return n
