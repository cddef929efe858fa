"""The CLIs' answer to a user's mistake: one line on stderr naming the problem, exit status 2, no traceback."""

import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from kmfdq.cli import common as cli
from kmfdq import errors
from kmfdq.output import report, rundir
from support import compare, polygon, robustness  # the CLIs under test

ROOT = Path(__file__).resolve().parents[1]


def fails(main, argv, capsys):
    """stderr of ``cli.guarded(main(argv))``, which must exit 2 with exactly one line."""
    with pytest.raises(SystemExit) as e:
        cli.guarded(lambda: main(argv), argv0="prog.py")
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("prog.py: error: "), err
    return err


@pytest.fixture
def good(tmp_path):
    path = tmp_path / "good.yaml"
    path.write_text(yaml.safe_dump({"trials": {"n": 2, "budget": 1}}))
    return path


@pytest.mark.parametrize("main", [robustness.main, compare.main, polygon.main],
                         ids=["robustness", "compare", "polygon"])
def test_config_file_problems_are_one_line(main, tmp_path, capsys):
    assert "no such file" in fails(main, ["--config", str(tmp_path / "missing.yaml")], capsys)
    assert "is a directory" in fails(main, ["--config", str(tmp_path)], capsys)
    broken = tmp_path / "broken.yaml"
    broken.write_text("trials: {n: 2\nbudget: [\n")
    assert "not valid YAML at line" in fails(main, ["--config", str(broken)], capsys)
    scalar = tmp_path / "scalar.yaml"
    scalar.write_text("3\n")
    assert "a mapping at the top level" in fails(main, ["--config", str(scalar)], capsys)
    unknown = tmp_path / "unknown.yaml"
    unknown.write_text(yaml.safe_dump({"controler": {"k": 3}}))
    assert "controler" in fails(main, ["--config", str(unknown)], capsys)


def test_bad_out_is_one_line_and_nothing_runs(good, tmp_path, capsys):
    a_file = tmp_path / "a_file"
    a_file.write_text("keep me")
    assert "is a file" in fails(robustness.main, ["--config", str(good), "--out", str(a_file)], capsys)
    assert "cannot be written" in fails(robustness.main, ["--config", str(good), "--out", str(a_file / "run")], capsys)
    assert a_file.read_text() == "keep me"
    full = tmp_path / "full"
    full.mkdir()
    (full / "metrics.json").write_text("{}")
    assert "--overwrite" in fails(robustness.main, ["--config", str(good), "--out", str(full)], capsys)


def test_read_only_run_directory_is_refused(tmp_path, monkeypatch):
    def read_only(self, *a, **k):
        raise PermissionError(errno.EACCES, "Permission denied", str(self))

    monkeypatch.setattr(Path, "mkdir", read_only)
    with pytest.raises(errors.RunDirError, match="cannot be written .Permission denied"):
        rundir.create(tmp_path / "ro" / "run", "x")


def test_interrupted_write_leaves_no_file_under_the_real_name(tmp_path, monkeypatch):
    target = tmp_path / "metrics.json"
    target.write_text("earlier")

    def disk_full(self, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(Path, "write_bytes", disk_full)
    with pytest.raises(OSError, match="No space"):
        rundir.write_atomic(target, "new")
    assert target.read_text() == "earlier" and sorted(p.name for p in tmp_path.iterdir()) == ["metrics.json"]


def test_bench_out_is_checked_first(tmp_path):
    with pytest.raises(errors.UsageError, match="is a directory"):
        cli.out_file(str(tmp_path))
    assert cli.out_file(str(tmp_path / "sub" / "r.json")) == tmp_path / "sub" / "r.json"


def test_no_traceback_from_the_real_command(tmp_path):
    p = subprocess.run([sys.executable, "experiments/robustness.py", "--config", str(tmp_path / "nope.yaml")],
                       cwd=ROOT, capture_output=True, text=True)
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    assert p.stderr.strip() == f"robustness.py: error: config file {tmp_path / 'nope.yaml'}: no such file"
    assert "warp" not in p.stdout + p.stderr


def test_a_cli_exits_at_once_and_still_under_a_profiler(tmp_path):
    """``cli.run``: atexit handlers run and output is flushed before the quick exit; under cProfile the
    normal exit, so that the profile is written."""
    script = tmp_path / "cli_main.py"
    script.write_text("import atexit, sys\nfrom kmfdq.cli import common as cli\n"
                      "atexit.register(lambda: print('atexit ran', flush=True))\n"
                      "cli.run(lambda: print('main ran', end='; '))\n")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    plain = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=env)
    assert (plain.returncode, plain.stdout) == (0, "main ran; atexit ran\n"), plain.stderr
    prof = tmp_path / "out.prof"
    profiled = subprocess.run([sys.executable, "-m", "cProfile", "-o", str(prof), str(script)], capture_output=True,
                              text=True, env=env)
    assert profiled.returncode == 0 and "main ran" in profiled.stdout, profiled.stderr
    assert prof.stat().st_size > 0


MESH_MODEL = """<mujoco><asset><mesh name="tet" vertex="0 0 0 1 0 0 0 1 0 0 0 1"/></asset>
<worldbody><geom type="plane" size="1 1 .1"/><body><freejoint/><geom type="mesh" mesh="tet"/></body></worldbody>
</mujoco>"""


def test_mjx_mesh_libraries_load_on_first_use():
    """``kmfdq.sim.engine`` imports MJX without trimesh and scipy.spatial, and a mesh still converts (they load
    then)."""
    code = f"""import sys, importlib.util
from kmfdq.sim.engine import mujoco, mjx
from mujoco.mjx._src import mesh
lazy = [isinstance(m, importlib.util._LazyModule) for m in (sys.modules["trimesh"], sys.modules["scipy.spatial"])]
model = mjx.put_model(mujoco.MjModel.from_xml_string({MESH_MODEL!r}))
import trimesh, scipy.spatial
print(lazy, mesh.trimesh is trimesh, mesh.spatial is scipy.spatial, trimesh.Trimesh.__module__,
      model._impl.mesh_convex[0].vert.shape)"""
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["[True,", "True]", "True", "True", "trimesh.base", "(4,", "3)"], p.stdout


def test_progress_is_silent_off_a_terminal(capsys):
    bar = report.Progress()
    for steps, done in ((0, 0), (10, 1), (20, 2)):
        bar(steps, 40, done, 2)
    bar(40, 40, 2, 2)  # after the end: ignored
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("command", [["--help"], ["run", "--help"], ["compare", "--help"], ["adapt", "--help"],
                                     ["polygon", "--help"]], ids=lambda c: c[0] if c[0] != "--help" else "kmfdq")
def test_kmfdq_and_each_subcommand_say_what_they_do(command):
    p = subprocess.run([sys.executable, "-m", "kmfdq", *command], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.startswith("usage: kmfdq") and len(p.stdout.splitlines()) > 5
    if command == ["--help"]:
        assert all(f"    {name}" in p.stdout for name in ("run", "compare", "adapt", "polygon"))


def test_the_kmfdq_command_reports_bad_input_in_one_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"controller": {"k": 0}}))
    for argv, expected in ((["run", str(bad)], "kmfdq: error: controller.k: expected k ≥ 1"),
                           (["run", str(bad), "--set", "trials.n=0"], "kmfdq: error: trials.n: expected at least 1"),
                           (["run"], "error: a config file is required")):
        p = subprocess.run([sys.executable, "-m", "kmfdq", *argv], cwd=ROOT, capture_output=True, text=True,
                           timeout=120)
        assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
        assert expected in p.stderr.strip().splitlines()[-1], p.stderr


def test_a_renamed_key_warns_in_one_line_on_the_command_line(tmp_path):
    cfg = tmp_path / "old.yaml"
    cfg.write_text(yaml.safe_dump({"controller": {"sigma": 0}}))
    p = subprocess.run([sys.executable, "-m", "kmfdq", "run", str(cfg)], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 2
    assert p.stderr.splitlines() == ["kmfdq: warning: controller.sigma is deprecated: use task.sigma",
                                     "kmfdq: error: task.sigma: expected a termination accuracy σ > 0"], p.stderr


XLA_PROBE = """import os
before = os.environ.get("XLA_FLAGS", "")
import kmfdq, kmfdq.studies.study, jax
after_import = os.environ.get("XLA_FLAGS", "")
from kmfdq._runtime import xla_flags
print(repr(before), repr(after_import), xla_flags.apply_if_unstarted(), repr(os.environ.get("XLA_FLAGS", "")))
"""


@pytest.mark.parametrize("env, expected", [
    ({}, ["''", "''", "True", "'--xla_cpu_use_fusion_emitters=false'"]),
    ({"KMFDQ_XLA_FLAGS": "0"}, ["''", "''", "False", "''"]),
    ({"XLA_FLAGS": "--xla_cpu_use_fusion_emitters=true"},
     ["'--xla_cpu_use_fusion_emitters=true'"] * 2 + ["False", "'--xla_cpu_use_fusion_emitters=true'"]),
], ids=["default", "opted-out", "users-own-flag"])
def test_importing_kmfdq_sets_no_xla_flag_and_a_study_sets_it_before_jax_starts(env, expected):
    clean = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "KMFDQ_XLA_FLAGS")}
    p = subprocess.run([sys.executable, "-c", XLA_PROBE], cwd=ROOT, capture_output=True, text=True, timeout=120,
                       env={**clean, **env})
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == expected


ENTRY_PROBE = """import os
import kmfdq
for name in ("run", "grid", "compare", "adaptation"):
    os.environ.pop("XLA_FLAGS", None)
    try:
        getattr(kmfdq, name)({"no_such_key": 1})
    except kmfdq.errors.ConfigError:
        pass
    print(name, repr(os.environ.get("XLA_FLAGS", "")))
"""


def test_every_study_entry_point_sets_the_flag_before_jax_starts():
    # (kmfdq.grid ran with the emitters on once: it reaches the sweep without kmfdq.run's line.)
    clean = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "KMFDQ_XLA_FLAGS")}
    p = subprocess.run([sys.executable, "-c", ENTRY_PROBE], cwd=ROOT, capture_output=True, text=True, timeout=120,
                       env=clean)
    assert p.returncode == 0, p.stderr
    assert p.stdout.splitlines() == [f"{n} '--xla_cpu_use_fusion_emitters=false'"
                                     for n in ("run", "grid", "compare", "adaptation")]


def test_a_study_after_jax_started_leaves_the_flags_alone():
    code = ("import os, jax; jax.numpy.zeros(1).block_until_ready()\n"
            "from kmfdq._runtime import xla_flags\n"
            "print(xla_flags.apply_if_unstarted(), repr(os.environ.get('XLA_FLAGS', '')))")
    clean = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "KMFDQ_XLA_FLAGS")}
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120, env=clean)
    assert p.returncode == 0 and p.stdout.split() == ["False", "''"], p.stderr


@pytest.fixture
def no_flags(monkeypatch):
    """XLA_FLAGS empty, the once-per-process note forgotten."""
    from kmfdq._runtime import xla_flags

    monkeypatch.delenv("XLA_FLAGS", raising=False)
    xla_flags._note.cache_clear()
    yield xla_flags
    xla_flags._note.cache_clear()


def test_a_flag_this_jaxlib_does_not_know_is_not_set_and_said_in_one_line(no_flags, monkeypatch, capsys):
    xla_flags = no_flags
    monkeypatch.setattr(xla_flags, "known", lambda flags=xla_flags.KMFDQ_FLAGS, cache=None:
                        {f: f != xla_flags.CODEGEN_FLAG for f in flags})
    xla_flags.cpu_codegen()
    xla_flags.cpu_codegen()  # said once per process
    assert os.environ.get("XLA_FLAGS", "") == ""
    assert capsys.readouterr().err == ("kmfdq: note: this jaxlib does not know --xla_cpu_use_fusion_emitters; "
                                       "not set\n")
    xla_flags._add_flag(xla_flags.FLAG, 3)  # a flag it knows is set
    assert os.environ["XLA_FLAGS"] == "--xla_force_host_platform_device_count=3"
    assert xla_flags.unknown() == [xla_flags.CODEGEN_FLAG] and capsys.readouterr().err == ""


def test_the_flag_check_reads_jaxlib_without_starting_it_and_caches_its_answer(no_flags, tmp_path, monkeypatch):
    xla_flags = no_flags
    cache = tmp_path / "flags.json"
    # The installed jaxlib knows the flags kmfdq sets (else this suite's processes would abort)
    assert xla_flags.known(cache=cache) == {xla_flags.CODEGEN_FLAG: True, xla_flags.FLAG: True}
    assert xla_flags.known(("--xla_no_such_flag_kmfdq",), cache=None) == {"--xla_no_such_flag_kmfdq": False}
    # A registered flag is a C string; a removed one only a reserved name in the protobuf descriptor.
    lib = tmp_path / "libjax_common.so"
    lib.write_bytes(b"\x7fELF\0xla_cpu_use_fusion_emitters\0Dump LLVM IR.\0"
                    b"R\x1cxla_force_host_platform_device_countR\x05other\0")
    monkeypatch.setattr(xla_flags, "libraries", lambda: [lib])
    assert xla_flags.known(cache=cache) == {xla_flags.CODEGEN_FLAG: True, xla_flags.FLAG: False}
    monkeypatch.setattr(xla_flags, "_scan", lambda *a: pytest.fail("scanned again"))
    assert xla_flags.known(cache=cache) == {xla_flags.CODEGEN_FLAG: True, xla_flags.FLAG: False}
    assert len(json.loads(cache.read_text())) == 2  # the real jaxlib's answer and the fake's, each by its key


def test_a_study_larger_than_the_memory_stops_at_once_in_one_line(good, tmp_path, monkeypatch, capsys):
    from kmfdq._runtime import memory

    monkeypatch.setattr(memory, "available", lambda: 3 << 30)
    for main, argv in ((robustness, ["--set", "trials.n=100000"]), (compare, ["--set", "trials.n=100000"]),
                       (robustness, ["--set", "trials.n=50000,60000"])):  # the last a grid
        err = fails(main.main, ["--config", str(good), "--out", str(tmp_path / "never"), *argv], capsys)
        assert "trials would need about" in err and "and 3 GiB is available" in err, err
        assert not (tmp_path / "never").exists()


def test_the_memory_estimate_grows_with_trials_and_budget_and_lets_10000_trials_run():
    from kmfdq import config
    from kmfdq.controllers import registry
    from kmfdq.harness import sweep

    spec = registry.resolve(None)

    def need(n, budget, **controller):
        cfg = config.from_dict(config.SweepConfig, {"trials": {"n": n, "budget": budget}, "controller": controller})
        return sweep.memory_needed([cfg], [spec.build(cfg)])

    assert need(100, 5) < need(1000, 5) < need(1000, 50) < need(1000, 50, memory=512)
    per_trial = need(2000, 5) - need(1000, 5)
    assert 40e3 * 1000 < per_trial < 200e3 * 1000  # peak RSS grew by about 40 kB a trial (docs/performance.md)
    assert need(10_000, 100) < 8 << 30  # the default study at 10,000 trials fits a small machine
