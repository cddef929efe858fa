"""A warm start: a study's stored programs (``kmfdq.stored``) start loading in a background thread as
soon as its config is known, before the simulator is even imported.

With a warm cache a short study's start-up is mostly XLA loading compiled programs, the chunk program's
above all. ``prefetch(cfg, controller)`` needs only the config and the controller's name (no MJX, no
arm model), so a CLI calls it right after validating its config, and ``sweep.run`` calls it again for
callers that did not (a program already loading or loaded is not loaded twice).
"""

from __future__ import annotations

from kmfdq import config, stored
from kmfdq.config import SweepConfig

STUDY_PROGRAMS = ("run_chunk", "take", "put", "start", "summary", "rest")
"""The stored programs a study calls besides FK, in the order the background thread loads them: the
chunk's, the largest, first (the host meanwhile draws the trials and loads FK itself)."""


def store_key(arm, prim, ident: str, chunk: int, devices: int | None, events: tuple, obs) -> str:
    """The key of a rollout's stored programs (``rollout.make_rollout``): every setting that shapes them."""
    return repr((arm, prim, ident, chunk, devices, events, obs))


def prefetch(cfg: SweepConfig, controller: str = "kmfdq") -> None:
    """Starts loading the stored programs a study of the named controller on ``cfg`` ran last
    (``stored.prefetch``); nothing for a store that is off or programs never stored."""
    from kmfdq import registry  # the controllers (JAX and optax, no simulator)

    ident = registry.family(controller, cfg).ident
    if ident is None:
        return
    key = config.program_key(cfg)
    at = store_key(key.arm, key.primitive, ident, key.run.chunk, None, key.events, key.observation)
    for name in STUDY_PROGRAMS:
        stored.prefetch(name, at)
