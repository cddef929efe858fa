"""Several processes on one study (jax.distributed): two local processes of one CPU device each give
the trials' outcomes of one process; only process 0 writes the run directory."""

import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import yaml

from kmfdq.harness import processes
from kmfdq.studies import study

from support import SMALL

ROOT = Path(__file__).resolve().parents[1]
CONTROLLER = "kmf_linear"


def test_blocks_cover_the_trials_once_in_order():
    for n, procs in ((8, 2), (8, 3), (100, 7), (5, 5)):
        blocks = [processes.block(n, procs, i) for i in range(procs)]
        assert [lo for lo, _ in blocks] == [sum(s for _, s in blocks[:i]) for i in range(procs)]
        assert sum(s for _, s in blocks) == n and all(s >= 1 for _, s in blocks)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cli(args, **kw):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.setdefault("JAX_COMPILATION_CACHE_DIR", str(ROOT / ".jax_cache"))
    return subprocess.Popen([sys.executable, str(ROOT / "experiments" / "robustness.py"), "--host-devices", "1", *args],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **kw)


def test_two_processes_give_the_trials_of_one(tmp_path):
    cfg = tmp_path / "small.yaml"
    cfg.write_text(yaml.safe_dump(SMALL))
    # The cheapest model-free controller to compile (no DQreg): which trials a process runs and how its
    # arrays reach process 0 do not depend on the controller, and the second process compiles every
    # program on every run (on CPU the cache key holds the device, and only process 0 writes the
    # cache). Its programs for this config are test_compare's, compiled once and cached.
    a = study.run(str(cfg), CONTROLLER, progress=False).arrays  # one process (this one, one device)
    group = ["--coordinator", f"127.0.0.1:{free_port()}", "--num-processes", "2"]
    procs = [cli(["--config", str(cfg), "--controller", CONTROLLER, "--out", str(tmp_path / "two"), *group,
                  "--process-id", str(i)])
             for i in (0, 1)]
    outs = [p.communicate(timeout=600)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [o[-3000:] for o in outs]
    assert "in 2 process(es)" in outs[0] and "process 1: 4 trials sent to process 0" in outs[1]
    b = np.load(tmp_path / "two" / "arrays.npz")
    for key in ("q_start", "q_target", "link_scale"):  # every trial drawn where it ran, as in one process
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    np.testing.assert_allclose(a["target"], b["target"], atol=1e-6)
    explore = SMALL["controller"]["initial_explore"]  # the exploration: no fit yet, the same primitives
    np.testing.assert_allclose(a["tau_trace"][:, :explore], b["tau_trace"][:, :explore], atol=1e-5)
    # The outcomes. A program compiled under jax.distributed can round differently from the one
    # process's (the first model-based torques differed by 1e-5 in 5 of the default study's
    # 100 trials), and the closed loop may amplify that.
    same = (a["steps"] == b["steps"]) & (a["reason"] == b["reason"]) & (a["reached"] == b["reached"])
    assert same.sum() >= 7, (a["steps"], b["steps"], a["reason"], b["reason"])
    m = yaml.safe_load((tmp_path / "two" / "metrics.json").read_text())
    assert m["processes"] == 2 and m["devices"] == 2 and m["trials"] == 8 and m["controller"] == CONTROLLER


def test_a_group_needs_all_three_flags(tmp_path):
    p = cli(["--config", str(ROOT / "configs" / "robustness.yaml"), "--coordinator", "127.0.0.1:1"])
    out = p.communicate(timeout=120)[0]
    assert p.returncode == 2 and "go together" in out
