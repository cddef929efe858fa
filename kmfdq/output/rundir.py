"""Run directories: a config copy, metrics JSON, arrays and figures; never overwritten silently."""

from __future__ import annotations

import io
import json
import os
import shutil
import time
from pathlib import Path

import numpy as np
import yaml

from kmfdq.config import to_dict
from kmfdq.config.loader import parse as config_parse
from kmfdq.errors import RunDirError


CHECKPOINT = "checkpoint.npz"
"""A run directory's checkpoint of an unfinished run (``kmfdq.harness.checkpoint``)."""


def default(name: str) -> Path:
    """``runs/<name>-<timestamp>``: where a CLI writes when given no ``--out``."""
    return Path("runs") / f"{name}-{time.strftime('%Y%m%d-%H%M%S')}"


def create(out: str | Path | None, name: str, overwrite: bool = False) -> Path:
    """The run directory ``out`` (or ``default(name)``), made and checked writable before any work.

    Refuses (``RunDirError``) a non-empty directory unless ``overwrite``, a path that is a file, and a
    directory that cannot be made or written (a read-only path, a parent that is a file).
    """
    path = Path(out) if out else default(name)
    if path.exists() and not path.is_dir():
        raise RunDirError(f"run directory {path}: is a file, expected a directory (or a path that does not exist)")
    if path.is_dir() and any(path.iterdir()):
        if not overwrite:
            raise RunDirError(f"run directory {path} exists and is not empty; pass --overwrite to replace it")
        shutil.rmtree(path)
    try:
        make_writable(path)
    except OSError as e:
        raise RunDirError(f"run directory {path}: cannot be written ({e.strerror or e})") from None
    return path


def make_writable(folder: Path) -> None:
    """Makes ``folder`` (and its parents) and proves a file can be written in it; OSError otherwise."""
    folder.mkdir(parents=True, exist_ok=True)
    probe = folder / ".write-test"
    probe.write_bytes(b"")
    probe.unlink()


def claim(out: str | Path | None, name: str, overwrite: bool = False, resume: bool = False) -> Path:
    """``create``, or with ``resume`` the existing run directory ``out`` holding an unfinished run's checkpoint."""
    if not resume:
        return create(out, name, overwrite)
    if not out:
        raise RunDirError("--resume needs the run directory to resume (--out)")
    path = Path(out)
    if (path / "metrics.json").exists():
        raise RunDirError(f"run directory {path} holds a complete run (metrics.json): nothing to resume")
    if not (path / CHECKPOINT).is_file():
        raise RunDirError(f"run directory {path}: no {CHECKPOINT} to resume from")
    return path


def claim_group(out: str | Path | None, name: str, summary: str, overwrite: bool = False,
                resume: bool = False) -> Path:
    """``create``, or with ``resume`` the existing output directory ``out`` of an unfinished comparison or
    adaptation study (one without its ``summary`` file, which is written last)."""
    if not resume:
        return create(out, name, overwrite)
    if overwrite:
        raise RunDirError("--resume continues an output directory and --overwrite replaces it: give one of them")
    if not out:
        raise RunDirError("--resume needs the output directory to resume (--out)")
    path = Path(out)
    if not path.is_dir():
        raise RunDirError(f"output directory {path}: not a directory, nothing to resume")
    if (path / summary).exists():
        raise RunDirError(f"output directory {path} holds a complete {name} ({summary}): nothing to resume")
    try:
        make_writable(path)
    except OSError as e:
        raise RunDirError(f"output directory {path}: cannot be written ({e.strerror or e})") from None
    return path


def read(path: Path) -> tuple[dict, dict, dict]:
    """A complete run directory's (config mapping, metrics, arrays), as ``save`` wrote them."""
    stored = read_config(path / "config.yaml")
    try:
        metrics = json.loads((path / "metrics.json").read_text())
        with np.load(path / "arrays.npz") as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError) as e:
        raise RunDirError(f"run directory {path}: cannot be read ({e})") from None
    return stored, metrics, arrays


def read_config(path: Path) -> dict:
    """A stored config.yaml as a mapping (empty when it holds none)."""
    try:
        stored = config_parse(path.read_text())
    except (OSError, yaml.YAMLError) as e:
        raise RunDirError(f"{path}: cannot be read ({e})") from None
    return stored if isinstance(stored, dict) else {}


def write_atomic(path: Path, data: bytes | str) -> None:
    """Writes ``path`` via a temporary name and a rename, so a crash or a full disk never leaves half a file under the
    real name."""
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        tmp.write_bytes(data.encode() if isinstance(data, str) else data)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def config_yaml(cfg) -> str:
    """The config as YAML text, loadable again with ``config.load``."""
    return yaml.safe_dump(to_dict(cfg), sort_keys=False)


def save(path: Path, cfg, metrics: dict, arrays: dict) -> None:
    """Writes config.yaml, arrays.npz and, last, metrics.json: a run directory with metrics.json is complete."""
    write_atomic(path / "config.yaml", config_yaml(cfg))
    buf = io.BytesIO()
    np.savez_compressed(buf, **{k: np.asarray(v) for k, v in arrays.items()})
    write_atomic(path / "arrays.npz", buf.getvalue())
    write_atomic(path / "metrics.json", json.dumps(metrics, indent=2) + "\n")
