"""Checkpoint and resume: a run killed (SIGKILL) or stopped (Ctrl-C) mid-way continues to the same arrays."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from kmfdq.harness import checkpoint
from kmfdq import config, errors
from kmfdq.studies import study
from support import SMALL

ROOT = Path(__file__).resolve().parents[1]
CFG = {**SMALL, "run": {**SMALL["run"], "checkpoint_s": 0}}  # every chunk; same programs as SMALL


def child(script: str, tmp_path: Path) -> subprocess.CompletedProcess:
    """Runs ``script`` in a fresh Python on one XLA device, sharing this session's compile cache."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.setdefault("JAX_COMPILATION_CACHE_DIR", str(ROOT / ".jax_cache"))
    return subprocess.run([sys.executable, "-c", script], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=600)


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("full")
    path = tmp / "cfg.yaml"
    path.write_text(yaml.safe_dump(CFG))
    return path, study.run(path, out=tmp / "run", progress=False)


def same_run(a: study.Result, b: study.Result) -> None:
    assert a.arrays.keys() == b.arrays.keys()
    for k in a.arrays:
        np.testing.assert_array_equal(a.arrays[k], b.arrays[k], err_msg=k)
    strip = lambda m: {k: v for k, v in m.items() if k not in ("wall_s", "provenance")}
    assert strip(a.metrics) == strip(b.metrics)


def test_sigkilled_run_resumes_to_the_same_arrays(full, tmp_path):
    cfg_path, ref = full
    out = tmp_path / "killed"
    # The run kills itself (SIGKILL: no handler, no cleanup) when primitive 16 is reached.
    p = child(f"""
import os, signal
from kmfdq.output import report
from kmfdq.studies import study
def progress(t, h, done, n):
    if t >= 16:
        os.kill(os.getpid(), signal.SIGKILL)
report.Progress = lambda: progress
study.run({str(cfg_path)!r}, out={str(out)!r})
""", tmp_path)
    assert p.returncode == -9, p.stderr[-2000:]
    assert not (out / "metrics.json").exists()
    meta = checkpoint.load(out / checkpoint.NAME)["meta"]
    assert meta["t"] == 8  # the last chunk boundary before the kill
    resumed = study.run(cfg_path, out=out, progress=False, resume=True)
    same_run(resumed, ref)
    assert resumed.metrics["provenance"]["resumed_at_primitive"] == 8
    assert not (out / checkpoint.NAME).exists() and (out / "metrics.json").is_file()
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["success_rate"] == ref.metrics["success_rate"]


def test_ctrl_c_checkpoints_and_prints_how_to_resume(full, tmp_path):
    cfg_path, ref = full
    out = tmp_path / "stopped"
    p = child(f"""
import os, signal
from kmfdq.cli import common as cli
from kmfdq.cli.main import main
from kmfdq.output import report
def progress(t, h, done, n):
    if t == 8:
        os.kill(os.getpid(), signal.SIGINT)  # as a Ctrl-C would
report.Progress = lambda: progress
cli.guarded(lambda: main(["run", {str(cfg_path)!r}, "--out", {str(out)!r}]), argv0="kmfdq")
""", tmp_path)
    assert p.returncode == 130, p.stderr[-2000:]
    assert "Traceback" not in p.stderr and f"--out {out} --resume" in p.stderr, p.stderr
    assert checkpoint.load(out / checkpoint.NAME)["meta"]["t"] == 8  # saved at the next chunk boundary
    same_run(study.run(cfg_path, out=out, progress=False, resume=True), ref)


def test_resume_refuses_another_config_naming_what_differs(full, tmp_path):
    cfg_path, _ = full
    out = tmp_path / "run"
    out.mkdir()
    other = config.from_dict(config.SweepConfig, {**CFG, "seed": 99, "run": {**CFG["run"], "checkpoint_s": 5}})
    checkpoint.save(out / checkpoint.NAME, 8, [np.zeros(3)], {}, 0, {"run": checkpoint.meta(other, "kmfdq", 1)})
    with pytest.raises(errors.ConfigError, match=r"config\.seed \(checkpoint 99, now 3\)"):
        study.run(cfg_path, out=out, progress=False, resume=True)


def test_resume_needs_an_unfinished_run(full, tmp_path):
    cfg_path, _ = full
    with pytest.raises(errors.RunDirError, match="no checkpoint"):
        study.run(cfg_path, out=tmp_path, progress=False, resume=True)
    (tmp_path / "metrics.json").write_text("{}")
    with pytest.raises(errors.RunDirError, match="complete run"):
        study.run(cfg_path, out=tmp_path, progress=False, resume=True)


def test_a_checkpoint_written_under_renamed_keys_still_resumes():
    """A run directory from before ``task:`` (σ and confirm under ``controller:``) matches the same config now."""
    cfg = config.from_dict(config.SweepConfig, {**CFG, "task": {"sigma": 0.02}})
    now = checkpoint.meta(cfg, "kmfdq", 1)
    old = {**now, "config": {k: v for k, v in now["config"].items() if k != "task"}}
    old["config"]["controller"] = {**now["config"]["controller"], "sigma": 0.02, "confirm": 1}
    checkpoint.check_matches({"run": old}, now)
    old["config"]["controller"]["sigma"] = 0.03
    with pytest.raises(errors.ConfigError, match=r"config\.task\.sigma \(checkpoint 0\.03, now 0\.02\)"):
        checkpoint.check_matches({"run": old}, now)
