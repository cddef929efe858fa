"""Run directories: a config copy, metrics JSON, arrays and figures; never overwritten silently."""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import numpy as np
import yaml

from kmfdq.config import to_dict


def default(name: str) -> Path:
    """``runs/<name>-<timestamp>``: where a CLI writes when given no ``--out``."""
    return Path("runs") / f"{name}-{time.strftime('%Y%m%d-%H%M%S')}"


def create(out: str | Path | None, name: str, overwrite: bool = False) -> Path:
    """The run directory ``out`` (or ``default(name)``), refusing to reuse a non-empty one."""
    path = Path(out) if out else default(name)
    if path.exists() and any(path.iterdir()):
        if not overwrite:
            raise FileExistsError(f"run directory {path} exists and is not empty; pass --overwrite to replace it")
        shutil.rmtree(path)
    path.mkdir(parents=True, exist_ok=True)
    return path


def config_yaml(cfg) -> str:
    """The config as YAML text, loadable again with ``config.load``."""
    return yaml.safe_dump(to_dict(cfg), sort_keys=False)


def save(path: Path, cfg, metrics: dict, arrays: dict) -> None:
    """Writes config.yaml, metrics.json and arrays.npz into the run directory."""
    (path / "config.yaml").write_text(config_yaml(cfg))
    (path / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    np.savez_compressed(path / "arrays.npz", **{k: np.asarray(v) for k, v in arrays.items()})
