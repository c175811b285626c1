"""State names and per-state tolerances of an experiment, without building it.

Shared by the builder (fjrun.build) and the spec's own checks (fjrun.spec), so
that neither imports the other.
"""

from __future__ import annotations

import re
from typing import TYPE_CHECKING

import numpy as np

from fjrun.blocks import registry
from fjrun.blocks.layout import HOLD_STATES, PLANT_STATES
from fjrun.blocks.types import joint_names, per_joint

if TYPE_CHECKING:
    from fjrun.spec import Experiment

__all__ = ["state_names", "atol_vector"]


def _plant_x0(plant, n: int) -> np.ndarray:
    ini = plant.initial
    return np.concatenate([per_joint(getattr(ini, f), n, f"plant.initial.{f}")
                           for f in PLANT_STATES])


def _state_names(spec: Experiment, n: int, ctrl_states, sampled: bool) -> tuple[str, ...]:
    """Plant states per joint, the controller's, then (sampled-data loop) the held values."""
    names = [s for base in PLANT_STATES for s in joint_names(f"plant.{base}", n)]
    names += [f"{spec.controller.kind}.{s}" for s in ctrl_states]
    if sampled:
        names += [s for base in HOLD_STATES for s in joint_names(f"hold.{base}", n)]
        names.append("hold.t_k")
    return tuple(names)


def state_names(spec: Experiment) -> tuple[str, ...]:
    """The experiment's state names in kernel order, without building it (only the
    controller is packed: no plant kinematics are read)."""
    n = spec.plant.n_joints
    ctrl = registry.CONTROLLERS.module(spec.controller.kind).pack(
        spec, n, _plant_x0(spec.plant, n))
    imp = spec.implementation
    return _state_names(spec, n, ctrl.states, imp is not None and imp.sampled)


# what may follow a key of sim.atol_states in the names it covers: a node index
# ([j], RBF weights) and a joint number (_i), each optional
_STATE_SUFFIX = re.compile(r"(\[\d+\])?(_\d+)?")


def _covers(key: str, name: str) -> bool:
    return name.startswith(key) and _STATE_SUFFIX.fullmatch(name[len(key):]) is not None


def _state_groups(names) -> list[str]:
    """The names without their node and joint suffixes, in order, once each."""
    tail = re.compile(_STATE_SUFFIX.pattern + "$")
    return list(dict.fromkeys(tail.sub("", nm) for nm in names))


def atol_vector(spec: Experiment, names) -> np.ndarray:
    """Absolute tolerance per state: sim.atol, or the value of the longest key of
    sim.atol_states that covers the state's name (the name itself, or the name less its
    joint number and/or node index: proposed.tau_f covers proposed.tau_f_1, ...;
    proposed.W_link covers proposed.W_link[0]_1, ...). ValueError for a key that covers
    no state."""
    atol = np.full(len(names), float(spec.sim.atol))
    keys = sorted(spec.sim.atol_states.items(), key=lambda kv: len(kv[0]))
    for key, value in keys:  # shortest first: a longer (more specific) key overrides
        hit = [i for i, nm in enumerate(names) if _covers(key, nm)]
        if not hit:
            raise ValueError(
                f"sim.atol_states: {key!r} names no state of this experiment (its states: "
                f"{', '.join(_state_groups(names))}; a full name adds a node index [j] "
                "(RBF weights) and a joint number _i)"
            )
        atol[hit] = float(value)
    return atol
