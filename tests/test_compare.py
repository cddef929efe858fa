"""``kmfdq.compare`` and ``experiments/compare.py``: every controller on identical trials."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from kmfdq import config, errors
from kmfdq.harness import checkpoint, results, sweep
from kmfdq.studies import comparison, study
from support import SMALL, TRAJECTORY, lapack_calls

ROOT = Path(__file__).resolve().parents[1]


def test_compare_runs_each_controller_on_identical_trials(tmp_path):
    # The model-free three; model_based's own end-to-end study is in test_model_based (one compile
    # fewer of the heaviest program, for the same assertions).
    names = ["kmfdq", "broyden", "kmf_linear"]
    runs = comparison.compare({**SMALL, "controllers": names}, out=tmp_path / "cmp", progress=False)
    assert list(runs) == names
    for name in ("compare.json", "compare.md", "compare.png", "config.yaml"):
        assert (tmp_path / "cmp" / name).is_file(), name
    saved = json.loads((tmp_path / "cmp" / "compare.json").read_text())
    assert list(saved) == names and all(saved[n]["controller"] == n for n in names)
    table = (tmp_path / "cmp" / "compare.md").read_text()
    assert all(f"| {n} |" in table for n in names)
    # Same seed: the same starts, targets and arms for every controller; KMF-DQ's run is the plain study's.
    r8 = study.run(SMALL, progress=False).arrays
    for name, r in runs.items():
        assert (tmp_path / "cmp" / name / "arrays.npz").is_file()
        for key in ("q_start", "q_target", "target", "link_scale"):
            np.testing.assert_array_equal(r.arrays[key], r8[key], err_msg=f"{name}: {key}")
        assert not np.any(r.arrays["reason"] == results.Reason.NAN), name
        assert r.metrics["success_rate_control_steps"] > 0, name
    for key in TRAJECTORY:
        np.testing.assert_array_equal(runs["kmfdq"].arrays[key], r8[key], err_msg=key)
    for name in names:  # no LAPACK kernel in their programs, so two CPU devices cannot deadlock in one
        assert not lapack_calls(SMALL, name), name


def test_unknown_controller_is_a_config_error_naming_the_key(tmp_path):
    from support import compare

    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({**SMALL, "controllers": ["kmfdq", "pid"]}))
    with pytest.raises(config.ConfigError,
                       match=r"^controllers\[1\]: expected a registered controller, one of .*'pid'"):
        compare.main(["--config", str(bad), "--out", str(tmp_path / "never")])
    assert not (tmp_path / "never").exists()


# Resume: 2 trials of SMALL's programs (the budget is a run-time argument, so nothing new compiles).
TINY = {**SMALL, "trials": {"n": 2, "budget": 10}, "controllers": ["kmfdq", "broyden"]}
strip = lambda m: {k: v for k, v in m.items() if k not in ("wall_s", "provenance")}  # noqa: E731


@pytest.fixture(scope="module")
def fresh(tmp_path_factory):
    out = tmp_path_factory.mktemp("fresh") / "cmp"
    return out, comparison.compare(TINY, out=out, progress=False)


def spy(monkeypatch):
    """Records (controller, resume) of every study the comparison runs."""
    calls = []

    def recorded(cfg, name, out=None, progress=True, overwrite=False, resume=False):
        calls.append((name, resume))
        return study.run(cfg, name, out, progress, overwrite, resume)

    monkeypatch.setattr(comparison, "run", recorded)
    return calls


def cut_after(fresh_out: Path, out: Path, keep: list[str]) -> None:
    """``out`` as a comparison killed after its ``keep`` studies: their run directories and the config."""
    out.mkdir()
    shutil.copy(fresh_out / "config.yaml", out)
    for name in keep:
        shutil.copytree(fresh_out / name, out / name)


def test_resumed_compare_runs_only_the_missing_controller(fresh, tmp_path, monkeypatch):
    fresh_out, ref = fresh
    out = tmp_path / "cut"
    cut_after(fresh_out, out, ["kmfdq"])
    calls = spy(monkeypatch)
    runs = comparison.compare(TINY, out=out, progress=False, resume=True)
    assert calls == [("broyden", False)]  # kmfdq's complete run directory was read back
    saved, want = (json.loads((p / "compare.json").read_text()) for p in (out, fresh_out))
    assert saved["kmfdq"] == want["kmfdq"]  # as stored, provenance included
    assert {k: strip(v) for k, v in saved.items()} == {k: strip(v) for k, v in want.items()}
    assert (out / "compare.md").read_text() == (fresh_out / "compare.md").read_text()
    assert (out / "compare.png").is_file()
    for name in TINY["controllers"]:
        assert runs[name].arrays.keys() == ref[name].arrays.keys()
        for key in runs[name].arrays:
            np.testing.assert_array_equal(runs[name].arrays[key], ref[name].arrays[key], err_msg=f"{name}: {key}")
    with pytest.raises(errors.RunDirError, match="complete compare"):  # now there is nothing to resume
        comparison.compare(TINY, out=out, progress=False, resume=True)


def test_resumed_compare_continues_the_study_that_was_cut_off(fresh, tmp_path, monkeypatch):
    fresh_out, ref = fresh
    out = tmp_path / "cut"
    cut_after(fresh_out, out, ["kmfdq"])
    real = sweep.Saver.maybe_save

    def stop_at_first_checkpoint(self, *a):  # as a Ctrl-C would: checkpoint at this chunk boundary, then stop
        self.stop = True
        real(self, *a)

    monkeypatch.setattr(sweep.Saver, "maybe_save", stop_at_first_checkpoint)
    with pytest.raises(sweep.Interrupted):
        study.run(config.from_dict(config.SweepConfig, {**SMALL, "trials": TINY["trials"]}), "broyden",
                  out / "broyden", progress=False)
    monkeypatch.setattr(sweep.Saver, "maybe_save", real)
    assert checkpoint.load(out / "broyden" / checkpoint.NAME)["meta"]["t"] == SMALL["run"]["chunk"]
    calls = spy(monkeypatch)
    runs = comparison.compare(TINY, out=out, progress=False, resume=True)
    assert calls == [("broyden", True)]
    assert runs["broyden"].metrics["provenance"]["resumed_at_primitive"] == SMALL["run"]["chunk"]
    for key in ref["broyden"].arrays:
        np.testing.assert_array_equal(runs["broyden"].arrays[key], ref["broyden"].arrays[key], err_msg=key)
    assert strip(json.loads((out / "compare.json").read_text())["broyden"]) == strip(ref["broyden"].metrics)


def test_resume_refuses_another_config_in_one_line_naming_the_key(fresh, tmp_path, monkeypatch):
    from support import compare as cli

    fresh_out, _ = fresh
    out = tmp_path / "cut"
    cut_after(fresh_out, out, ["kmfdq"])
    other = tmp_path / "other.yaml"
    other.write_text(yaml.safe_dump({**TINY, "seed": 4}))
    calls = spy(monkeypatch)
    with pytest.raises(config.ConfigError) as e:
        cli.main([str(other), "--out", str(out), "--resume"])
    assert str(e.value).startswith("cannot resume: ") and "seed (stored 3, now 4)" in str(e.value)
    assert "\n" not in str(e.value) and calls == []
    with pytest.raises(errors.RunDirError, match="exists and is not empty"):  # without --resume: refused as before
        cli.main([str(other), "--out", str(out)])


def test_resumed_adaptation_runs_only_the_missing_scenario(tmp_path, monkeypatch):
    cfg = {**{k: v for k, v in TINY.items() if k != "controllers"}, "controllers": ["kmfdq"],
           "scenarios": [{"name": "none"}, {"name": "payload",
                                             "events": [{"at": 6, "mass_scale": [1.0, 1.0, 3.0]}]}]}
    ref = comparison.adaptation(cfg, out=tmp_path / "fresh", progress=False)
    out = tmp_path / "cut"
    out.mkdir()
    shutil.copy(tmp_path / "fresh" / "config.yaml", out)
    shutil.copytree(tmp_path / "fresh" / "none", out / "none")
    calls = spy(monkeypatch)
    runs = comparison.adaptation(cfg, out=out, progress=False, resume=True)
    assert calls == [("kmfdq", False)] and (out / "payload" / "kmfdq" / "metrics.json").is_file()
    saved, want = (json.loads((p / "adaptation.json").read_text()) for p in (out, tmp_path / "fresh"))
    assert {s: {c: strip(m) for c, m in ms.items()} for s, ms in saved.items()} == \
        {s: {c: strip(m) for c, m in ms.items()} for s, ms in want.items()}
    for key in TRAJECTORY:
        np.testing.assert_array_equal(runs["payload"]["kmfdq"].arrays[key], ref["payload"]["kmfdq"].arrays[key],
                                      err_msg=key)
