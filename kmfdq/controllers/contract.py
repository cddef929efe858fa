"""The controller contract: what the harness runs, whatever the controller.

A controller is a :class:`Controller`: pure, single-trial, jittable and vmappable functions over a
state that is any pytree (optax's discipline: the harness never looks inside it),

* ``init(key, pose) -> state``
* ``decide(state, pose, target) -> (tau, state, Decision(done, exploring))``
* ``record(state, pose_before, tau, pose_after) -> state``
* ``summary(state) -> {name: per-trial scalar}``, reported by the harness, never interpreted
* ``retarget(state) -> state``, called when a new target is given with the memory kept (polygon)
* ``actuation(state) -> Actuation``, optional: the holding torque the primitive just decided adds
* ``watch(state, settled, looks) -> state``, optional: the poses seen while the arm, braked, is left at the
  hold after the primitive settled: one look phase at the hold, then one per row of ``Actuation.probe``
  and ``Actuation.brake`` (an offset on the hold, each joint's brake in multiples of the first phase's)

What the harness needs to know comes back as data (:class:`Decision`). A :class:`Family` is a
controller as a function of its numeric settings, given to the compiled programs as traced values
(``kmfdq.harness.family`` makes them for registered controllers). Nothing here imports the simulator.
"""

from __future__ import annotations

from typing import Callable, Generic, NamedTuple, TypeVar

import jax.numpy as jnp

Array = jnp.ndarray


class Actuation(NamedTuple):
    """What a primitive adds to its square wave (per-trial arrays): the torque is ``hold + eq. 18``
    (``primitives.execute``), and for a controller that ``watch``-es, the offsets on the hold and the
    brakes of the look phases after the first."""

    hold: Array  # (n,) holding torque, kept through the primitive and its look phases
    probe: Array  # (P, n) added to the hold in each look phase after the first (P = 0: a look at the hold only)
    brake: Array  # (P, n) each joint's brake damping in those phases, in multiples of the first's


S = TypeVar("S")  # a controller's state: any pytree


class Decision(NamedTuple):
    """What ``decide`` tells the harness about the primitive it returns (per-trial arrays)."""

    done: Array  # () bool: the controller holds (target reached); the harness stops the trial
    exploring: Array  # () bool: this primitive is not model-based (not counted as a control step)


def _same(state):
    return state


class Controller(NamedTuple, Generic[S]):
    """A controller as pure single-trial functions of arrays (see the module docstring).

    ``explore_max`` is the most exploratory primitives it sends in one trial: with the control
    budget it bounds a trial's length, so the harness can size its traces.
    """

    init: Callable[[Array, Array], S]  # (key, pose) -> state
    decide: Callable[[S, Array, Array], tuple[Array, S, Decision]]  # (state, pose, target)
    record: Callable[[S, Array, Array, Array], S]  # (state, pose_before, tau, pose_after)
    summary: Callable[[S], dict[str, Array]]  # per-trial scalars to report
    retarget: Callable[[S], S] = _same  # a new target, memory kept
    explore_max: int = 0
    actuation: Callable[[S], Actuation] | None = None  # None: square waves alone
    watch: Callable[[S, Array, Array], S] | None = None  # (state, settled (8,), looks (P + 1, 8)); None: no looks


class Family(NamedTuple):
    """A controller as a function of numeric settings that the harness passes as traced per-trial values
    (the fields marked ``kmfdq.settings.traced``), so one compiled program serves every value of them.

    ``build(values)`` takes {dotted key: () array} for each key of ``knobs`` and returns the controller
    with those settings; it is called inside the harness's programs, once per trial.
    """

    build: Callable[[dict], Controller]
    knobs: tuple[str, ...] = ()
    ident: str | None = None  # names its code and constant settings (``ProgramKey.text``); None: unnamed

    @staticmethod
    def fixed(ctrl: Controller) -> "Family":
        """A controller with no traced settings (any user's :class:`Controller`)."""
        return Family(lambda values: ctrl)
