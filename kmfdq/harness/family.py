"""A registered controller as a :class:`~kmfdq.controllers.contract.Family` of its traced settings.

The harness passes the traced settings (``kmfdq.settings.traced``) to its compiled programs as per-trial
values; :func:`family` turns a registered controller into the function of them that the programs call,
one per :class:`~kmfdq.config.keys.ProgramKey`, so studies that differ only in traced settings share it.
"""

from __future__ import annotations

import functools

from kmfdq.config import overrides
from kmfdq.config.keys import ProgramKey, knobs as _knobs
from kmfdq.controllers.contract import Controller, Family
from kmfdq.controllers.registry import Registered

__all__ = ["family", "knobs"]


def family(spec: Registered, cfg) -> Family:
    """The registered controller ``spec`` as a function of the traced settings of a study config ``cfg``;
    ``knobs(family, cfg)`` are their values in ``cfg``."""
    return _family(spec, ProgramKey.of(cfg, spec))


@functools.lru_cache(maxsize=32)
def _family(spec: Registered, key: ProgramKey) -> Family:
    def make(values: dict) -> Controller:
        return spec.factory(overrides.replace(key.settings, values))

    # kmfdq's own controllers name their programs (kept on disk under the key); a user's are traced afresh
    return Family(make, _knobs(), key.text() if spec.builtin else None)


def knobs(fam: Family, cfg) -> dict:
    """{dotted key: value in ``cfg``} of the family's traced settings."""
    return {k: overrides.get(cfg, k) for k in fam.knobs}
