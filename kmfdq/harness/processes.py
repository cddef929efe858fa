"""Several processes on one study (``jax.distributed``): each steps its own block of trials on its own
devices, and process 0 gathers the per-trial arrays and alone writes the run directory.

No compiled program spans processes: a process shards its block over its local devices only, exactly
as a one-process study does. So programs need no cross-process collectives and no lock step. Trial
``i`` draws from ``fold_in(key(seed), i)`` wherever it runs, so each trial's result is the one a
single process with the same per-process device count gives. The arrays travel to process 0 through
the coordinator's key-value store.
"""

from __future__ import annotations

import io
import itertools
import math

import jax
import numpy as np

__all__ = ["initialize", "count", "index", "block", "gather"]

GATHER_TIMEOUT_MS = 3_600_000
"""How long process 0 waits for another process's trials (an hour: a study's blocks end at about the same time)."""

_gathers = itertools.count()  # the n-th gather of this process: every process runs the same studies in order


def initialize(coordinator: str, num_processes: int, process_id: int) -> None:
    """Joins the group (``jax.distributed.initialize``); before any other JAX work. Arrays made without
    a device then go to this process's first device, not the group's (another process's)."""
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes, process_id=process_id)
    jax.config.update("jax_default_device", jax.local_devices()[0])


def count() -> int:
    """Processes in the group (1 without ``jax.distributed``)."""
    return jax.process_count()


def index() -> int:
    """This process's index (0: the one that writes)."""
    return jax.process_index()


def block(n: int, processes: int, i: int) -> tuple[int, int]:
    """(first trial, trial count) of process i's contiguous block of n trials."""
    per = math.ceil(n / processes)
    lo = min(n, i * per)
    return lo, min(n, lo + per) - lo


def _pack(arrays: dict) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _unpack(data: bytes) -> dict:
    with np.load(io.BytesIO(data)) as z:
        return {k: z[k] for k in z.files}


def gather(arrays: dict) -> dict | None:
    """Process 0: every process's per-trial arrays (leading axis: trials) concatenated in process order,
    scalars summed; the others: None, once theirs are sent."""
    if count() == 1:
        return arrays
    from jax._src import distributed  # the coordinator's key-value store (jax.distributed has no public API for it)

    client = distributed.global_state.client
    tag = f"kmfdq/gather/{next(_gathers)}"
    if index() != 0:
        client.key_value_set_bytes(f"{tag}/{index()}", _pack(arrays))
        return None
    parts = [arrays] + [_unpack(client.blocking_key_value_get_bytes(f"{tag}/{i}", GATHER_TIMEOUT_MS))
                        for i in range(1, count())]
    for i in range(1, count()):
        client.key_value_delete(f"{tag}/{i}")
    return {k: np.sum([p[k] for p in parts], axis=0) if np.ndim(arrays[k]) == 0
            else np.concatenate([p[k] for p in parts]) for k in arrays}
