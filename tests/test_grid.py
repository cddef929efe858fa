"""Grids: cells from a ``grid:`` section or ``--set``, validated before any work; a small grid end to end."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from kmfdq import config, errors, grid, study
from support import SMALL

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))
import robustness  # noqa: E402


def test_product_and_zip_expand_and_each_cell_is_a_validated_config():
    data = {**SMALL, "grid": {"axes": {"controller.sigma": [0.01, 0.02], "controller.k": [2, 3, 4]}}}
    cells = grid.cells(data)
    assert len(cells) == 6 and len({c.id for c in cells}) == 6
    assert [(c.config.controller.sigma, c.config.controller.k) for c in cells][:3] == [(0.01, 2), (0.01, 3), (0.01, 4)]
    assert cells[4].settings == {"controller.sigma": 0.02, "controller.k": 3}
    assert all(c.config.trials.n == SMALL["trials"]["n"] for c in cells)  # the rest of the config is kept
    zipped = grid.cells({**SMALL, "grid": {"mode": "zip", "axes": {"controller.sigma": [0.01, 0.02],
                                                                   "controller.k": [3, 4]}}})
    assert [(c.config.controller.sigma, c.config.controller.k) for c in zipped] == [(0.01, 3), (0.02, 4)]


def test_set_on_the_command_line_overrides_and_adds_axes():
    cells = grid.cells(SMALL, ["seed=7", "controller.k=3,4", "arm.tool=[0,0,0.1],[0,0,0.2]"])
    assert len(cells) == 4 and all(c.config.seed == 7 for c in cells)
    assert {c.config.arm.tool for c in cells} == {(0.0, 0.0, 0.1), (0.0, 0.0, 0.2)}


@pytest.mark.parametrize("spec, sets, match", [
    ({"axes": {"controller.sigm": [0.1]}}, [], r"^controller\.sigm: expected a setting of the config \(controller has"),
    ({"axes": {"nothing.k": [1]}}, [], r"^nothing\.k: expected a setting of the config \(top level has"),
    ({"axes": {"controller.k": []}}, [], r"^grid\.axes\.controller\.k: expected a non-empty list"),
    ({"axes": {"controller.k": 3}}, [], r"^grid\.axes\.controller\.k: expected a non-empty list"),
    ({"axes": {"controller.k": [3, "four"]}}, [], r"^grid cell 001-k=four: controller\.k: expected"),
    ({"axes": {"controller.k": [3, 0]}}, [], r"^grid cell 001-k=0: controller\.k: expected k ≥ 1"),
    ({"mode": "zip", "axes": {"controller.k": [3, 4], "controller.sigma": [0.01]}}, [], r"^grid\.axes: expected lists of one length"),
    ({"mode": "cross", "axes": {"controller.k": [3]}}, [], r"^grid\.mode: expected one of"),
    ({"axes": {"controller.k": [3]}, "extra": 1}, [], r"^grid\.extra: expected one of"),
    ({"max_cells": 4, "axes": {"controller.k": [3, 4, 5], "controller.sigma": [0.01, 0.02]}}, [],
     r"^grid: 6 cells exceed grid\.max_cells \(4\); set grid\.max_cells: 6"),
    ({}, ["controller.k"], r"^--set controller\.k: expected KEY=VALUE"),
])
def test_bad_grids_are_config_errors_naming_the_key(spec, sets, match):
    with pytest.raises(errors.ConfigError, match=match):
        grid.cells({**SMALL, "grid": spec}, sets)


def test_a_grid_runs_each_cell_as_its_own_study(tmp_path, capsys):
    path = tmp_path / "grid.yaml"
    # The budget is a run-time argument, so the two cells share the SMALL programs' compile.
    path.write_text(yaml.safe_dump({**SMALL, "grid": {"axes": {"trials.budget": [10, 30]}}}))
    rows = robustness.main(["--config", str(path), "--out", str(tmp_path / "out")])
    out = tmp_path / "out"
    assert list(rows) == [c.id for c in grid.cells(config.read(path))]
    saved = json.loads((out / "grid.json").read_text())
    assert saved.keys() == rows.keys() and (out / "grid.md").is_file() and (out / "grid.png").is_file()
    short, full = (saved[k]["metrics"] for k in rows)
    assert short["budget"] == 10 and full["budget"] == 30
    assert short["success_rate"] <= full["success_rate"]
    for cid in rows:
        assert (out / "cells" / cid / "metrics.json").is_file()
    # Cell 2 is exactly the plain study with that setting.
    plain = study.run({**SMALL, "trials": {**SMALL["trials"], "budget": 30}}, progress=False)
    cell = np.load(out / "cells" / list(rows)[1] / "arrays.npz")
    np.testing.assert_array_equal(cell["steps"], plain.arrays["steps"])
    assert "| trials.budget |" in capsys.readouterr().out
