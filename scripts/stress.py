"""Stress: the main command run many times, counting aborts and hangs, with native backtraces.

    python scripts/stress.py [--runs 100] [--devices 1,2] [--concurrent 2] [--timeout 300]
                                 [--set trials.n=1000] [--out runs/stress.json]

Each run is ``experiments/robustness.py --config CONFIG --host-devices D`` in a fresh process with
PYTHONFAULTHANDLER=1 (a crash prints every thread's Python stack), sharing the persistent compile
cache. The device counts take turns, so machine load hits them alike. A run that outlives
``--timeout`` is a hang: its threads' native stacks are saved (``gdb -p``, when gdb is there), then it
is killed. ``--concurrent N`` keeps N runs going at once (they share the cores and the cache, as two
users' runs would). The counts per device count: ok, abort (killed by a signal, e.g. SIGABRT), hang, other
failure (exit status ≠ 0). Each abnormal run's stderr tail and backtrace go into ``--out``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from kmfdq.cli import common as cli

ROOT = Path(__file__).resolve().parents[1]


def backtrace(pid: int) -> str:
    """Every thread's native stack of a running process (gdb), or why there is none."""
    if shutil.which("gdb") is None:
        return "gdb not installed"
    p = subprocess.run(["gdb", "-p", str(pid), "-batch", "-ex", "thread apply all bt 20"],
                       capture_output=True, text=True, timeout=120)
    return p.stdout[-20000:]


def one(config: str, devices: int, sets: list[str], out: Path, timeout: float) -> dict:
    cmd = [sys.executable, "experiments/robustness.py", "--config", config, "--host-devices", str(devices),
           "--out", str(out), *(a for s in sets for a in ("--set", s))]
    env = {**os.environ, "PYTHONFAULTHANDLER": "1"}
    t = time.perf_counter()
    with tempfile.TemporaryFile("w+") as err:
        p = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=err, text=True)
        try:
            rc = p.wait(timeout=timeout)
            bt = None
        except subprocess.TimeoutExpired:
            bt = backtrace(p.pid)
            p.kill()
            rc = p.wait()
        err.seek(0)
        tail = err.read()[-4000:]
    kind = "hang" if bt is not None else "ok" if rc == 0 else "abort" if rc < 0 or rc == 134 else "failure"
    row = {"devices": devices, "kind": kind, "rc": rc, "wall_s": time.perf_counter() - t}
    if kind != "ok":
        row.update(stderr_tail=tail, backtrace=bt)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="configs/robustness.yaml")
    ap.add_argument("--runs", type=int, default=100, help="runs per device count")
    ap.add_argument("--devices", default="1,2", help="device counts, taking turns")
    ap.add_argument("--timeout", type=float, default=300.0, help="seconds after which a run counts as hung")
    ap.add_argument("--concurrent", type=int, default=1, help="runs going at once")
    ap.add_argument("--set", action="append", default=[], help="passed to each run (e.g. trials.n=1000)")
    ap.add_argument("--out", default=None, help="JSON file for the counts and every abnormal run")
    args = ap.parse_args()
    args.out = cli.out_file(args.out)
    devices = [int(d) for d in args.devices.split(",")]
    jobs = [(i, d) for i in range(args.runs) for d in devices]

    def job(i: int, d: int) -> dict:
        out = Path(tmp) / f"{i}-{d}"
        row = one(args.config, d, args.set, out, args.timeout)
        print(f"run {i + 1}/{args.runs}, {d} device(s): {row['kind']} (rc {row['rc']}, {row['wall_s']:.0f} s)",
              flush=True)
        shutil.rmtree(out, ignore_errors=True)
        return row

    with tempfile.TemporaryDirectory() as tmp, ThreadPoolExecutor(max(1, args.concurrent)) as pool:
        rows = list(pool.map(lambda j: job(*j), jobs))
    counts = {d: {k: sum(r["kind"] == k for r in rows if r["devices"] == d) for k in ("ok", "abort", "hang", "failure")}
              for d in devices}
    for d, c in counts.items():
        print(f"{d} device(s): " + ", ".join(f"{k} {v}" for k, v in c.items()))
    cli.write_json(args.out, {"config": args.config, "set": args.set, "timeout_s": args.timeout,
                              "concurrent": args.concurrent,
                              "counts": {str(d): c for d, c in counts.items()},
                              "abnormal": [r for r in rows if r["kind"] != "ok"]})


if __name__ == "__main__":
    cli.run(main)
