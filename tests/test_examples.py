"""The examples run as a user runs them, and say what they should (the README's snippets are these files)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import jax
import pytest

ROOT = Path(__file__).resolve().parents[1]

EXPECTED = {
    "dq_ops.py": [r"^dist\(a, b\) = 0\.2819, halfway 0\.1410, path \(11, 8\)$"],
    "own_controller.py": [r"^random_walk: \d+% reached, final DQdist \[.*\]$"],
    "grid_from_python.py": [rf"^00{i}-sigma=0\.0[12]-surprise_ratio=[12]\.0: \d+% reached, rollout of 4 cells$"
                            for i in range(4)],
    "real_robot_loop.py": [r"^reached after \d+ primitives, DQdist 0\.00\d+$"],
}


def test_every_example_is_checked():
    assert sorted(p.name for p in (ROOT / "examples").glob("*.py")) == sorted(EXPECTED)


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_example_runs(name):
    env = {**os.environ, "JAX_COMPILATION_CACHE_DIR": jax.config.jax_compilation_cache_dir}
    env.pop("XLA_FLAGS", None)  # a user's fresh process: the example (or kmfdq.run) sets what it needs
    p = subprocess.run([sys.executable, str(ROOT / "examples" / name)], cwd=ROOT, env=env, capture_output=True,
                       text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    lines = p.stdout.strip().splitlines()
    assert len(lines) == len(EXPECTED[name]), p.stdout
    for line, pattern in zip(lines, EXPECTED[name]):
        assert re.match(pattern, line), (line, pattern)
