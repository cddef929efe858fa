"""The CLIs' answer to a user's mistake: one line on stderr naming the problem, exit status 2, no traceback."""

import errno
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from kmfdq.cli import common as cli
from kmfdq import errors
from kmfdq.output import report, rundir

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))
import compare  # noqa: E402  (the CLIs under test)
import polygon  # noqa: E402
import robustness  # noqa: E402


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


@pytest.mark.parametrize("main", [robustness.main, compare.main, polygon.main], ids=["robustness", "compare", "polygon"])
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
    script.write_text("import atexit, sys\nfrom kmfdq import cli\n"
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
    """``kmfdq.sim.engine`` imports MJX without trimesh and scipy.spatial, and a mesh still converts (they load then)."""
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
