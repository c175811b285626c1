"""Rigid-body dynamics of multi-joint arms: packing (planar, URDF) and compiled kernels.

``tree`` holds the compiled D(q), C(q, v) v, G(q) over packed parameters;
``planar`` and ``urdf`` pack an arm into that layout. Pinocchio is imported only
inside ``urdf``'s functions (optional extra ``fjrun[robots]``).
"""

from fjrun.dynamics.planar import pack_planar
from fjrun.dynamics.tree import (
    coriolis,
    gravity,
    inverse_dynamics,
    kinetic_potential,
    mass_and_bias,
    mass_matrix,
    memo_size,
    nonlinear_effects,
    pack_tree,
    packed_size,
    work_size,
)

__all__ = [
    "coriolis", "gravity", "inverse_dynamics", "kinetic_potential", "mass_and_bias", "mass_matrix",
    "memo_size", "nonlinear_effects", "pack_planar", "pack_tree", "packed_size", "work_size",
]
