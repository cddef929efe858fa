"""A warm start: a study's stored programs (``kmfdq._runtime.stored``) start loading in a background thread as
soon as its config is known, before the simulator is even imported.

With a warm cache a short study's start-up is mostly XLA loading compiled programs, the chunk program's
above all. ``start(cfg, controller)`` needs only the config and the registered controller (no MJX, no arm model),
so a CLI calls it right after validating its config, and ``sweep.run`` calls it again for callers that
did not (a program already loading or loaded is not loaded twice).

On a cold start there is nothing to load: ``chunk_ahead`` then exports the chunk program as soon as its
inputs' shapes are known and leaves XLA's compile of it, the longest by far, to the background thread
while the host compiles and runs FK and the start, and ``loop_ahead`` compiles the loop's other programs
while that compile goes on, instead of after it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.sharding import NamedSharding, PartitionSpec as P

from kmfdq._runtime import stored
from kmfdq.config import SweepConfig
from kmfdq.config.keys import ProgramKey
from kmfdq.controllers.registry import Registered

STUDY_PROGRAMS = ("run_chunk", "take", "take_into", "put", "start", "summary", "rest")
"""The stored programs a study calls besides FK, in the order the background thread loads them: the
chunk's, the largest, first (the host meanwhile draws the trials and loads FK itself)."""


def start(cfg: SweepConfig, controller: Registered) -> set[str]:
    """Starts loading the stored programs a study of the registered ``controller`` on ``cfg`` ran last
    (``stored.prefetch``, under the study's ``ProgramKey.text()``); nothing for a store that is off or
    programs never stored. Returns the names of those loading or loaded."""
    if not controller.builtin:  # a user's controller's programs are not kept on disk
        return set()
    at = ProgramKey.of(cfg, controller).text()
    unused = {"take_into"} if cfg.trials.n <= cfg.run.lanes else set()  # the trials fit one block (sweep.run)
    return {name for name in STUDY_PROGRAMS if name not in unused and stored.prefetch(name, at)}


def chunk_ahead(ro, setup, q_start, keys, lanes: int) -> None:
    """Exports the chunk program for lane batches of ``lanes`` trials and compiles it in the background
    (``stored`` programs' ``ahead``), from the shapes of the study's setup, starts and keys alone: the
    carry's come from tracing the start (``jax.eval_shape``)."""
    if not hasattr(ro.run_chunk, "ahead"):  # not stored (a controller without a name)
        return
    spec = lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype)
    carry = jax.eval_shape(ro.start.jitted, *jax.tree.map(spec, (setup, q_start, keys)))
    targets = jax.ShapeDtypeStruct((q_start.shape[0], 8), q_start.dtype)
    ro.run_chunk.ahead(*jax.tree.map(_lanes(ro, lanes), (setup, targets, carry)))


def loop_ahead(ro, block, lanes: int) -> None:
    """Compiles, here and now, the programs the chunk loop calls besides the chunk's and the first take
    (``take_into``, ``put``, and the controller's ``summary`` after the loop) for a block of the study's
    trials, ``(setup, targets, carry)``: while the background thread compiles the chunk program, this
    thread would otherwise only wait for it."""
    if not hasattr(ro.put, "ahead"):
        return
    setup, _, carry = block
    lane = _lanes(ro, lanes)
    idx = lane(jax.ShapeDtypeStruct((lanes,), jnp.int32))
    ro.take_into.ahead(jax.tree.map(lane, block), block, idx, background=False)
    ro.put.ahead(carry, idx, jax.tree.map(lane, carry), background=False)
    ro.summary.ahead(setup, carry.cstate, background=False)


def _lanes(ro, lanes: int):
    """A study-wide array's spec as a lane batch of ``lanes`` rows, split over the trial mesh."""
    sharded = NamedSharding(ro.mesh, P("trials"))
    return lambda x: jax.ShapeDtypeStruct((lanes,) + tuple(x.shape[1:]), x.dtype, sharding=sharded)
