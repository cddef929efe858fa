"""A study's progress on disk between chunks, so that a killed run resumes where it was.

Between chunks the sweep's whole state is a few arrays: the per-trial carry (MJX data, controller
state, pose, stats), the host traces filled so far, the lane-steps run, and the chunk index.
Everything else (draws, arms, targets, the compiled programs) follows from the config, so a resumed
run rebuilds it and continues; it ends with the same arrays as a run never interrupted, bit for bit
(same config, ``lanes`` and device count; those are checked). The file is written under a temporary
name and renamed, so a kill during the write leaves the previous checkpoint whole.
"""

from __future__ import annotations

import io
import json
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from kmfdq.config import migrate, to_dict
from kmfdq.config.loader import KeyRenamed
from kmfdq.errors import ConfigError, RunDirError
from kmfdq.output.rundir import CHECKPOINT as NAME, write_atomic

__all__ = ["NAME", "meta", "save", "load", "restore", "check_matches", "check_same_config"]


def meta(cfg, controller: str, devices: int) -> dict:
    """What a resumed run must share with the run that wrote the checkpoint: every setting that can
    change a result (the whole config but ``run.checkpoint_s``), the controller and the device count."""
    settings = to_dict(cfg)
    settings["run"] = {**settings["run"], "checkpoint_s": None}
    return {"config": settings, "controller": controller, "devices": devices}


def _is_key(x) -> bool:
    return isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def _host(tree) -> list[np.ndarray]:
    """The leaves of tree as numpy arrays (typed PRNG keys as their raw key data)."""
    return [np.asarray(jax.random.key_data(x) if _is_key(x) else x) for x in jax.tree.leaves(tree)]


def save(path: Path, t: int, carry, traces: dict[str, np.ndarray], lane_steps: int, meta: dict) -> None:
    """Writes the sweep's state at chunk boundary t (primitives stepped) to ``path`` atomically."""
    leaves = _host(carry)
    arrays = {f"carry_{i}": x for i, x in enumerate(leaves)}
    arrays.update({f"trace_{k}": v for k, v in traces.items()})
    arrays["meta"] = np.frombuffer(json.dumps({**meta, "t": t, "lane_steps": lane_steps,
                                               "n_carry": len(leaves)}).encode(), np.uint8)
    buf = io.BytesIO()
    np.savez(buf, **arrays)  # uncompressed: written every few seconds, read once
    write_atomic(path, buf.getvalue())


def load(path: Path) -> dict:
    """The checkpoint at ``path``: meta (dict with t, lane_steps, config, ...), carry leaves, traces."""
    try:
        with np.load(path) as z:
            meta = json.loads(bytes(z["meta"]).decode())
            carry = [z[f"carry_{i}"] for i in range(meta["n_carry"])]
            traces = {k[len("trace_"):]: z[k] for k in z.files if k.startswith("trace_")}
    except (OSError, ValueError, KeyError) as e:
        raise RunDirError(f"checkpoint {path}: cannot be read ({e})") from None
    return {"meta": meta, "carry": carry, "traces": traces}


def restore(like, leaves: list[np.ndarray]):
    """``like``'s pytree with its leaves replaced by the saved ones, on the same devices and shardings."""
    ref, treedef = jax.tree.flatten(like)
    if len(ref) != len(leaves):
        raise RunDirError(f"checkpoint holds {len(leaves)} state arrays, this run has {len(ref)}")
    out = []
    for r, x in zip(ref, leaves):
        if _is_key(r):
            x = jax.random.wrap_key_data(jax.device_put(x, r.sharding), impl=jax.random.key_impl(r))
        else:
            if x.shape != r.shape or x.dtype != r.dtype:
                raise RunDirError(f"checkpoint array {x.dtype}{list(x.shape)} does not fit this run's "
                                  f"{r.dtype}{list(r.shape)}")
            x = jax.device_put(x, r.sharding)
        out.append(x)
    return jax.tree.unflatten(treedef, out)


def _flat(d, prefix=""):
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        out.update(_flat(v, key + ".") if isinstance(v, dict) else {key: v})
    return out


def check_matches(meta: dict, expected: dict) -> None:
    """Refuses (ConfigError naming what differs) a checkpoint from another config, controller or device count."""
    run = meta["run"]
    with warnings.catch_warnings():  # a checkpoint written under renamed keys resumes (the keys moved)
        warnings.simplefilter("ignore", KeyRenamed)
        run = {**run, "config": migrate(run.get("config", {}))}
    _refuse_differences(_flat(run), _flat(expected), "the checkpoint was written by another run", "checkpoint")


def check_same_config(stored: dict, cfg, source: str) -> None:
    """Refuses (ConfigError naming the differing keys) to resume output whose stored config (``source``, a
    config.yaml read as a mapping) is not ``cfg``'s; ``run.checkpoint_s`` may differ, as for a checkpoint."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", KeyRenamed)
        stored = migrate(stored if isinstance(stored, dict) else {})
    now = to_dict(cfg)
    saved, now = _flat(stored), _flat(now)
    for flat in (saved, now):
        flat.pop("run.checkpoint_s", None)
    _refuse_differences(saved, now, f"{source} holds another run's config", "stored")


def _refuse_differences(saved: dict, now: dict, why: str, label: str) -> None:
    differ = sorted(k for k in saved.keys() | now.keys() if saved.get(k) != now.get(k))
    if differ:
        shown = ", ".join(f"{k} ({label} {_short(saved.get(k))}, now {_short(now.get(k))})" for k in differ[:6])
        more = f" and {len(differ) - 6} more" if len(differ) > 6 else ""
        raise ConfigError(f"cannot resume: {why}; {shown}{more}")


def _short(v, width: int = 80) -> str:
    text = repr(v)
    return text if len(text) <= width else text[:width - 3] + "..."
