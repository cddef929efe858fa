"""The marks on config fields: which settings the compiled programs take as traced per-trial values.

A field made with :func:`traced` is a number the programs receive per trial instead of compiling it in,
so studies that differ only in such settings share one compiled program (and a grid's cells share lane
batches). ``physics=True`` marks the arm's and the brake's numbers: no model-free controller is told
them, but the model-based baseline knows the nominal arm, so for it they stay compile-time constants.
:func:`traced_keys` reads the marks; nothing else lists traced settings. No JAX here.
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Any

MARK = "kmfdq.traced"


def traced(default: Any, *, physics: bool = False) -> Any:
    """A dataclass field with ``default`` that compiled programs take as a per-trial value."""
    return dataclasses.field(default=default, metadata={MARK: "physics" if physics else "setting"})


def traced_keys(cls: type, prefix: str = "") -> tuple[tuple[str, str], ...]:
    """(dotted key, "setting" or "physics") of every traced field of the config class ``cls`` and its
    sections, in field order."""
    out = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        key = f"{prefix}{f.name}"
        if MARK in f.metadata:
            out.append((key, f.metadata[MARK]))
            continue
        section = next((a for a in (hints[f.name], *typing.get_args(hints[f.name]))
                        if dataclasses.is_dataclass(a)), None)
        if section is not None and typing.get_origin(hints[f.name]) is not tuple:
            out.extend(traced_keys(section, key + "."))
    return tuple(out)
