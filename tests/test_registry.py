"""The registry, the one place a controller's name is resolved, and the ProgramKey, the one key of a
compiled program."""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest

import kmfdq
from kmfdq import config
from kmfdq.config import ProgramKey
from kmfdq.controllers import registry
from kmfdq.errors import ConfigError
from kmfdq.harness import family
from support import SMALL, TRAJECTORY


@pytest.fixture
def registered():
    """Registers controllers for one test and removes them afterwards."""
    names = []

    def add(name, factory, **kw):
        names.append(name)
        return kmfdq.register_controller(name, factory, **kw)

    yield add
    for name in names:
        registry._REGISTRY.pop(name, None)


def test_the_built_in_controllers_come_through_the_same_door():
    assert registry.names()[:5] == registry.BUILTIN == ("kmfdq", "broyden", "kmf_linear", "model_based", "calibrating")
    assert kmfdq.controller_names()[:5] == registry.BUILTIN
    assert [registry.get(n).knows_arm for n in registry.BUILTIN] == [False, False, False, True, True]
    assert registry.resolve(None) is registry.get("kmfdq") and registry.resolve("broyden") is registry.get("broyden")


def test_unknown_and_taken_names_are_refused(registered):
    with pytest.raises(ValueError, match=r"unknown controller 'nope'; expected one of \['kmfdq'"):
        registry.get("nope")
    with pytest.raises(ValueError, match="registered already"):
        kmfdq.register_controller("kmfdq", registry.get("kmf_linear").factory)
    with pytest.raises(ValueError, match="an identifier"):
        kmfdq.register_controller("not a name", registry.get("kmf_linear").factory)
    first = registered("mine_twice", registry.get("kmf_linear").factory)
    again = registered("mine_twice", registry.get("broyden").factory, replace=True)
    assert registry.get("mine_twice") is again and again != first  # (the factory tells them apart)
    assert not again.builtin and registry.get("broyden").builtin


def test_a_comparison_lists_registered_controllers_by_name(registered):
    registered("mine_listed", registry.get("kmf_linear").factory)
    cfg = config.from_dict(config.CompareConfig, {**SMALL, "controllers": ["kmfdq", "mine_listed"]})
    assert cfg.controllers == ("kmfdq", "mine_listed")
    with pytest.raises(ConfigError, match=r"^controllers\[1\]: expected a registered controller"):
        config.from_dict(config.CompareConfig, {**SMALL, "controllers": ["kmfdq", "unregistered"]})


def test_a_registered_controller_runs_by_name_with_its_factorys_trials(registered):
    """Registered under a new name, kmf_linear's factory gives kmf_linear's trials, bit for bit."""
    registered("linear_again", registry.get("kmf_linear").factory)
    cfg = config.from_dict(config.SweepConfig, SMALL)
    mine = kmfdq.run(cfg, controller="linear_again", progress=False)
    ref = kmfdq.run(cfg, controller="kmf_linear", progress=False)
    assert mine.metrics["controller"] == "linear_again" and ref.metrics["controller"] == "kmf_linear"
    assert mine.metrics["provenance"]["xla_flags"] == os.environ.get("XLA_FLAGS", "")
    for k in TRAJECTORY:
        np.testing.assert_array_equal(mine.arrays[k], ref.arrays[k], err_msg=k)
    # a user's factory is outside kmfdq's source hash: its programs are traced afresh, never stored
    assert family.family(registry.get("linear_again"), cfg).ident is None
    assert family.family(registry.get("kmf_linear"), cfg).ident is not None


def test_one_program_key_for_studies_that_share_programs():
    base = config.from_dict(config.SweepConfig, SMALL)
    kmf, mb = registry.get("kmfdq"), registry.get("model_based")
    traced_only = config.replace(base, {"task.sigma": 0.02, "controller.surprise_ratio": 0.5,
                                        "arm.damping": (0.5, 0.5, 0.5), "seed": 9,
                                        "trials": dataclasses.replace(base.trials, n=3, budget=7)})
    key = ProgramKey.of(base, kmf)
    assert ProgramKey.of(traced_only, kmf) == key and hash(ProgramKey.of(traced_only, kmf)) == hash(key)
    assert key.text() == ProgramKey.of(traced_only, kmf).text()
    # the arm's numbers are constants for a controller that knows the arm
    assert ProgramKey.of(traced_only, mb) != ProgramKey.of(base, mb)
    # what shapes a program: another key
    for other in ({"controller.memory": 64}, {"run.lanes": 4}, {"run.chunk": 4}, {"controller.step_cap": 0.05}):
        assert ProgramKey.of(config.replace(base, other), kmf) != key, other
    assert ProgramKey.of(base, registry.get("broyden")) != key
