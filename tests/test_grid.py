"""Grids: cells from a ``grid:`` section or ``--set``, validated before any work; a small grid end to end."""

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from kmfdq import config, errors
from kmfdq.studies import grids, study
from kmfdq.controllers import registry
from kmfdq.harness import family, sweep
from support import SMALL, TRAJECTORY
from support import robustness  # the CLI under test

ROOT = Path(__file__).resolve().parents[1]


def test_product_and_zip_expand_and_each_cell_is_a_validated_config():
    data = {**SMALL, "grid": {"axes": {"task.sigma": [0.01, 0.02], "controller.k": [2, 3, 4]}}}
    cells = grids.cells(data)
    assert len(cells) == 6 and len({c.id for c in cells}) == 6
    assert [(c.config.task.sigma, c.config.controller.k) for c in cells][:3] == [(0.01, 2), (0.01, 3), (0.01, 4)]
    assert cells[4].settings == {"task.sigma": 0.02, "controller.k": 3}
    assert all(c.config.trials.n == SMALL["trials"]["n"] for c in cells)  # the rest of the config is kept
    zipped = grids.cells({**SMALL, "grid": {"mode": "zip", "axes": {"task.sigma": [0.01, 0.02],
                                                                   "controller.k": [3, 4]}}})
    assert [(c.config.task.sigma, c.config.controller.k) for c in zipped] == [(0.01, 3), (0.02, 4)]


def test_set_on_the_command_line_overrides_and_adds_axes():
    cells = grids.cells(SMALL, ["seed=7", "controller.k=3,4", "arm.tool=[0,0,0.1],[0,0,0.2]"])
    assert len(cells) == 4 and all(c.config.seed == 7 for c in cells)
    assert {c.config.arm.tool for c in cells} == {(0.0, 0.0, 0.1), (0.0, 0.0, 0.2)}


@pytest.mark.parametrize("spec, sets, match", [
    ({"axes": {"controller.sigm": [0.1]}}, [], r"^controller\.sigm: expected a setting of the config \(controller has"),
    ({"axes": {"nothing.k": [1]}}, [], r"^nothing\.k: expected a setting of the config \(top level has"),
    ({"axes": {"controller.k": []}}, [], r"^grid\.axes\.controller\.k: expected a non-empty list"),
    ({"axes": {"controller.k": 3}}, [], r"^grid\.axes\.controller\.k: expected a non-empty list"),
    ({"axes": {"controller.k": [3, "four"]}}, [], r"^grid cell 001-k=four: controller\.k: expected"),
    ({"axes": {"controller.k": [3, 0]}}, [], r"^grid cell 001-k=0: controller\.k: expected k ≥ 1"),
    ({"mode": "zip", "axes": {"controller.k": [3, 4], "task.sigma": [0.01]}}, [],
     r"^grid\.axes: expected lists of one length"),
    ({"mode": "cross", "axes": {"controller.k": [3]}}, [], r"^grid\.mode: expected one of"),
    ({"axes": {"controller.k": [3]}, "extra": 1}, [], r"^grid\.extra: expected one of"),
    ({"max_cells": 4, "axes": {"controller.k": [3, 4, 5], "task.sigma": [0.01, 0.02]}}, [],
     r"^grid: 6 cells exceed grid\.max_cells \(4\); set grid\.max_cells: 6"),
    ({}, ["controller.k"], r"^--set controller\.k: expected KEY=VALUE"),
])
def test_bad_grids_are_config_errors_naming_the_key(spec, sets, match):
    with pytest.raises(errors.ConfigError, match=match):
        grids.cells({**SMALL, "grid": spec}, sets)


def test_a_grid_runs_each_cell_as_its_own_study(tmp_path, capsys):
    path = tmp_path / "grid.yaml"
    # The budget is a traced setting, so the two cells run as one rollout of the SMALL programs.
    path.write_text(yaml.safe_dump({**SMALL, "grid": {"axes": {"trials.budget": [10, 30]}}}))
    rows = robustness.main(["--config", str(path), "--out", str(tmp_path / "out")])
    out = tmp_path / "out"
    assert list(rows) == [c.id for c in grids.cells(config.read(path))]
    saved = json.loads((out / "grid.json").read_text())
    assert saved.keys() == rows.keys() and (out / "grid.md").is_file() and (out / "grid.png").is_file()
    short, full = (saved[k]["metrics"] for k in rows)
    assert short["budget"] == 10 and full["budget"] == 30
    assert short["success_rate"] <= full["success_rate"]
    for cid in rows:
        assert (out / "cells" / cid / "metrics.json").is_file()
    # Each cell is exactly the plain study with its setting, its traces as long as its own horizon.
    for cid, budget in zip(rows, (10, 30)):
        assert saved[cid]["metrics"]["provenance"]["rollout"] == list(rows)
        plain = study.run({**SMALL, "trials": {**SMALL["trials"], "budget": budget}}, progress=False)
        cell = np.load(out / "cells" / cid / "arrays.npz")
        for k in TRAJECTORY:
            np.testing.assert_array_equal(cell[k], plain.arrays[k], err_msg=f"{cid}: {k}")
    assert "| trials.budget |" in capsys.readouterr().out


def test_cells_differing_in_traced_settings_share_one_rollout_and_one_compiled_program():
    """σ, the surprise rule and the re-exploration cap are traced: the four cells run as one rollout of
    one chunk program (settings that shape arrays make rollouts of their own: ``run_cells`` below).
    Here every cell's trials are those of its plain study, bit for bit (in general only up to float32
    round-off from the lane positions a trial gets: docs/reproducibility.md)."""
    axes = {"task.sigma": [0.01, 0.03], "controller.surprise_ratio": [2.0, 0.5], "controller.reexplore_max": [4]}
    cells = grids.cells({**SMALL, "grid": {"axes": axes}})
    runs = grids.grid({**SMALL, "grid": {"axes": axes}}, progress=False)
    ids = [c.id for c in cells]
    assert all(r.metrics["provenance"]["rollout"] == ids for r in runs.values())
    fam = family.family(registry.get("kmfdq"), cells[0].config)
    # one compile for the four cells
    assert sweep.programs(cells[0].config, fam, registry.get("kmfdq")).run_chunk._cache_size() == 1
    for cell in (cells[3],):  # σ 0.03, ratio 0.5
        plain = study.run(cell.config, progress=False)
        for k in TRAJECTORY:
            np.testing.assert_array_equal(runs[cell.id].arrays[k], plain.arrays[k], err_msg=f"{cell.id}: {k}")
    # The traced σ is the one used: σ only decides when to hold, so with 0.03 each trial holds where it
    # first comes within 0.03, no later than it would hold within 0.01.
    tight, loose = runs[cells[0].id].arrays, runs[cells[2].id].arrays
    assert np.all(loose["reached"][tight["reached"]])
    assert np.all(loose["done_step"][tight["reached"]] <= tight["done_step"][tight["reached"]])
    assert np.any(loose["done_step"][tight["reached"]] < tight["done_step"][tight["reached"]])


def test_cells_differing_in_the_arms_numbers_share_one_program_and_each_arm_is_its_own():
    """Damping, link masses and the brake are traced too (``config.PHYSICS``): two cells in one rollout
    of one chunk program, each the study it is alone, on the arm it names."""
    axes = {"arm.damping": [0.05, 0.5], "arm.link_masses": [[1.0, 1.0, 1.0], [1.0, 2.0, 0.5]],
            "primitive.brake_damping": [50.0, 20.0]}
    data = {**SMALL, "grid": {"mode": "zip", "axes": axes}}
    cells = grids.cells(data)
    runs = grids.grid(data, progress=False)
    assert all(r.metrics["provenance"]["rollout"] == [c.id for c in cells] for r in runs.values())
    fam = family.family(registry.get("kmfdq"), cells[0].config)
    assert sweep.programs(cells[1].config, fam, registry.get("kmfdq")).run_chunk._cache_size() == 1
    a, b = (runs[c.id].arrays for c in cells)
    plain = study.run(cells[1].config, progress=False).arrays
    for k in TRAJECTORY:
        np.testing.assert_array_equal(b[k], plain[k], err_msg=k)
    np.testing.assert_array_equal(b["link_masses"], np.tile([1.0, 2.0, 0.5], (8, 1)))
    # The same first primitive (an exploratory draw: the controller is told none of these numbers)
    # moves each cell's arm otherwise.
    np.testing.assert_array_equal(b["tau_trace"][:, 0], a["tau_trace"][:, 0])
    moved = np.abs(b["pose_trace"][:, 0] - a["pose_trace"][:, 0]).max(-1)
    assert np.all(moved > 1e-4), moved


def test_run_cells_refuses_studies_that_need_different_programs():
    a, b = (config.from_dict(config.SweepConfig, {**SMALL, "controller": {**SMALL["controller"], "k": k}})
            for k in (3, 4))
    with pytest.raises(ValueError, match="shape the compiled programs"):
        sweep.run_cells([a, b])


def test_the_model_based_baseline_keeps_the_arms_numbers_as_constants():
    """It is built on the nominal arm, so studies of it on other arms need programs of their own; a
    model-free controller's studies share one, whatever the arm's numbers, the brake or the events' primitives."""
    base = config.from_dict(config.SweepConfig, SMALL)
    other = config.replace(base, {"arm.damping": (0.5, 0.5, 0.5), "primitive.brake_damping": 20.0})
    assert config.ProgramKey.of(base, registry.get("kmfdq")) == config.ProgramKey.of(other, registry.get("kmfdq"))
    assert (config.ProgramKey.of(base, registry.get("model_based"))
            != config.ProgramKey.of(other, registry.get("model_based")))
    late = [config.from_dict(config.SweepConfig, {**SMALL, "events": [{"at": at, "mass_scale": [1, 1, 2]}]})
            for at in (3, 9)]
    assert config.ProgramKey.of(late[0], registry.get("kmfdq")) == config.ProgramKey.of(late[1], registry.get("kmfdq"))
    with pytest.raises(ValueError, match="shape the compiled programs"):
        sweep.run_cells([base, other], "model_based")
