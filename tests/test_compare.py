"""``kmfdq.compare`` and ``experiments/compare.py``: every controller on identical trials."""

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from kmfdq import config
from kmfdq.harness import results
from kmfdq.studies import comparison, study
from support import SMALL, TRAJECTORY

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


def test_unknown_controller_is_a_config_error_naming_the_key(tmp_path):
    from support import compare

    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({**SMALL, "controllers": ["kmfdq", "pid"]}))
    with pytest.raises(config.ConfigError,
                       match=r"^controllers\[1\]: expected a registered controller, one of .*'pid'"):
        compare.main(["--config", str(bad), "--out", str(tmp_path / "never")])
    assert not (tmp_path / "never").exists()
