"""Shared pytest setup for kmfdq: compilation cache, hypothesis profiles, a metrics summary.

Kept generic on purpose (the DQ algebra, MJX arm and regression tests all share it):

* JAX's persistent compilation cache, so a second test session skips most XLA compiles. The folder
  is ``$JAX_COMPILATION_CACHE_DIR`` when set, else ``<repo>/.jax_cache`` (git-ignored).
* Hypothesis profiles ``default`` (moderate), ``ci`` (more examples, derandomised) and ``dev``
  (few examples), picked with ``$HYPOTHESIS_PROFILE``. All have ``deadline=None``: the first call
  of a jitted function compiles, which would otherwise trip hypothesis' per-example deadline.
* A session-wide ``record_metric`` fixture: tests report measured numbers (largest oracle errors,
  timings, ...) with a bound, and pytest prints one summary table at the end of the run, with or
  without ``-s``; under pytest-xdist (``-n``, the default in pyproject.toml) each worker sends its
  numbers to the controller, which merges them into the one table.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from kmfdq._runtime import xla_flags

xla_flags.apply_if_unstarted()  # the XLA flags a study sets, so that this process computes as the CLI's children do

import jax  # noqa: E402
import pytest  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402

from kmfdq._runtime import compile_cache  # noqa: E402

REPO = Path(__file__).resolve().parents[1]

# Every program is cached (the suite is many small compiles), in $JAX_COMPILATION_CACHE_DIR or
# the git-ignored <repo>/.jax_cache.
compile_cache.enable(os.environ.get("JAX_COMPILATION_CACHE_DIR") or REPO / ".jax_cache")

_common = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("default", max_examples=60, **_common)
settings.register_profile("ci", max_examples=200, derandomize=True, print_blob=True, **_common)
settings.register_profile("dev", max_examples=15, **_common)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))


# name -> (value, bound, comparison, note); the worst value per name is kept.
_METRICS: dict[str, tuple[float, float | None, str, str]] = {}


def _record(name: str, value: float, bound: float | None = None, *, worse: str = "max", note: str = "") -> float:
    """Record ``value`` under ``name``; with ``worse="max"`` the largest value seen is kept."""
    value = float(value)
    old = _METRICS.get(name)
    if old is None or (value > old[0] if worse == "max" else value < old[0]):
        _METRICS[name] = (value, bound, worse, note)
    return value


@pytest.fixture(scope="session")
def record_metric():
    """``record_metric(name, value, bound=None, worse="max", note="")``: report a number in the summary."""
    return _record


# The order files start in, longest first (measured), for ``--dist loadfile --no-loadscope-reorder``
# (pyproject.toml; without the second flag xdist sorts files by test count): each worker takes two files
# at the start and then the next one whenever it finishes one. test_events compiles the small study's
# programs first and test_sweep follows it on the same worker; the other worker's files that run those
# programs start after both, so they load them from the cache instead of compiling them a second time
# (test_hosts runs test_compare's kmf_linear programs, so it comes later).
SLOW_FILES = ("test_events.py", "test_robot.py", "test_sweep.py", "test_gravity.py", "test_examples.py",
              "test_compare.py", "test_grid.py", "test_model_based.py", "test_hosts.py", "test_regression_edges.py",
              "test_dq.py", "test_regression.py", "test_controller.py", "test_arm.py", "test_quat.py",
              "test_checkpoint.py", "test_baselines.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(SLOW_FILES)}
    items.sort(key=lambda item: rank.get(Path(str(item.fspath)).name, len(SLOW_FILES)))  # stable: order kept within


def pytest_sessionfinish(session):
    if hasattr(session.config, "workeroutput"):  # an xdist worker: hand the metrics to the controller
        session.config.workeroutput["kmfdq_metrics"] = json.dumps(_METRICS)


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error):
    for name, (value, bound, worse, note) in json.loads(node.workeroutput.get("kmfdq_metrics", "{}")).items():
        _record(name, value, bound, worse=worse, note=note)


def pytest_terminal_summary(terminalreporter):
    if not _METRICS:
        return
    x64 = bool(jax.config.jax_enable_x64)
    terminalreporter.section(f"recorded metrics (ambient x64={x64})")
    width = max(len(k) for k in _METRICS)
    for name in sorted(_METRICS):
        value, bound, worse, note = _METRICS[name]
        lim = "" if bound is None else f"  ({'<=' if worse == 'max' else '>='} {bound:.1e})"
        terminalreporter.write_line(f"{name:<{width}}  {value:.3e}{lim}{'  ' + note if note else ''}")
