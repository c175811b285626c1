"""A planar arm of n revolute joints with elastic joints (``kind = "planar"``).

Convention: every joint turns about the plane's normal, q = 0 hangs straight
down, positive counter-clockwise, gravity g acts in -y; joint i+1 sits at l_i
along link i; link i's centre of mass is at lc_i from joint i; I_i is its
inertia about its centre of mass. With n = 1 and I = D - m lc^2 it is the
``single-link`` model exactly (tests/test_multijoint.py).

    D(q) ddq_l + C(q, dq_l) dq_l + G(q) + B_l dq_l + K (q_l - q_r) = tau_dl
    J ddq_r + B dq_r - K (q_l - q_r) = tau + tau_dr

D, C v and G come from the compiled kinematic-tree kernels of
:mod:`fjrun.dynamics.tree` (CRBA, RNEA): no Python inside the right-hand side.
B_l (``B_link``) is the link-side viscous friction of each joint; the kernels add
B_l dq_l to C(q, dq_l) dq_l, so every model-based law that compensates C v on the
nominal model compensates it too. Parameter set at fp[po:] (n = joints): the
common rows K, J, B, fc, v_eps (n each, fjrun.blocks.layout P_*), then the packed
tree (``fjrun.dynamics.tree`` layout, ``4 + 27 n`` floats), then B_l (n). The
``urdf`` kind packs the same way and shares these kernels.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field

from fjrun._jit import jit
from fjrun.blocks.layout import PLANT_COMMON
from fjrun.blocks.types import (
    Model,
    NonNegative,
    NonNegativeOrList,
    Positive,
    PositiveOrList,
    per_joint,
)
from fjrun.dynamics import tree as _tree
from fjrun.dynamics.tree import BODY as _BODY
from fjrun.dynamics.tree import HEADER as _HEADER
from fjrun.dynamics.tree import coriolis as _tree_coriolis
from fjrun.dynamics.tree import gravity as _tree_gravity
from fjrun.dynamics.tree import mass_and_bias as _tree_mass_and_bias
from fjrun.dynamics.tree import mass_matrix as _tree_mass_matrix

KIND = "planar"
LABEL = "planar n-link arm, elastic joints"

LINK_FIELDS = ("m", "l", "lc", "I")
JOINT_FIELDS = ("k", "J", "B")


class Actual(Model):
    """The true plant where it differs from the nominal model (unset = nominal)."""

    m: PositiveOrList | None = Field(None, description="link masses [kg]")
    l: PositiveOrList | None = Field(None, description="link lengths, joint to next joint [m]")
    lc: NonNegativeOrList | None = Field(None, description="joint to centre of mass [m]")
    I: NonNegativeOrList | None = Field(None, description="inertia about the centre of mass [kg m^2]")
    k: PositiveOrList | None = Field(None, description="joint stiffness [N m/rad]")
    J: PositiveOrList | None = Field(None, description="motor inertia [kg m^2]")
    B: NonNegativeOrList | None = Field(None, description="motor viscous damping [N m s/rad]")
    B_link: NonNegativeOrList | None = Field(
        None, description="link-side viscous damping [N m s/rad]")
    g: NonNegative | None = Field(None, description="gravity [m/s^2]")


class Spec(Model):
    """Planar n-link flexible-joint arm; the controller sees these nominal values.

    n = len(m); every per-joint field is a list of n values (a number applies to
    every joint, except for m, whose length defines n).
    """

    kind: Literal["planar"] = Field("planar", description="plant model")
    m: list[Positive] = Field(min_length=1, description="link masses [kg] (n = len(m))")
    l: PositiveOrList = Field(description="link lengths, joint i to joint i+1 [m]")
    lc: NonNegativeOrList = Field(description="joint i to the centre of mass of link i [m]")
    I: NonNegativeOrList = Field(description="link inertia about its centre of mass [kg m^2]")
    k: PositiveOrList = Field(description="joint stiffness [N m/rad]")
    J: PositiveOrList = Field(description="motor (rotor) inertia [kg m^2]")
    B: NonNegativeOrList = Field(0.0, description="motor-side viscous damping [N m s/rad]")
    B_link: NonNegativeOrList = Field(
        0.0, description="link-side viscous damping [N m s/rad]: B_link dq_l in the link "
        "equation (joint friction on the link side)")
    g: NonNegative = Field(9.81, description="gravity along -y [m/s^2]")
    tau_max: PositiveOrList | None = Field(
        None, description="actuator saturation |tau_i| <= tau_max_i [N m]; none by default"
    )
    initial: Initial = Field(default_factory=lambda: Initial())
    actual: Actual | None = Field(
        None, description="true plant parameters where they differ from the nominal ones"
    )

    @property
    def n_joints(self) -> int:
        return len(self.m)

    def per_joint_fields(self) -> list[tuple[str, object]]:
        names = LINK_FIELDS + JOINT_FIELDS + ("B_link",)
        out = [(f"plant.{f}", getattr(self, f)) for f in names]
        out.append(("plant.tau_max", self.tau_max))
        if self.actual is not None:
            out += [(f"plant.actual.{f}", getattr(self.actual, f)) for f in names]
        return out


from fjrun.blocks.plants.initial import Initial  # noqa: E402

Spec.model_rebuild()


def _field(spec, actual: bool, name: str):
    src = spec.actual if actual and spec.actual is not None else None
    value = getattr(src, name) if src is not None else None
    if value is None:
        return getattr(spec, name), f"plant.{name}"
    return value, f"plant.actual.{name}"


def joint_rows(spec, n: int, actual: bool) -> np.ndarray:
    """The five common rows K, J, B, fc, v_eps (PLANT_COMMON x n) of the nominal or the
    true plant: K, J and B from the spec (JOINT_FIELDS), fc and v_eps left 0 here."""
    rows = np.zeros((PLANT_COMMON, n))
    for row, name in enumerate(JOINT_FIELDS):
        value, where = _field(spec, actual, name)
        rows[row] = per_joint(value, n, where)
    return rows.ravel()


def pack(spec: Spec, n: int, actual: bool) -> np.ndarray:
    """The nominal (actual=False) or true parameter set: K, J, B rows, then the tree."""
    from fjrun.dynamics.planar import pack_planar

    links = {}
    for name in LINK_FIELDS:
        value, where = _field(spec, actual, name)
        links[name] = per_joint(value, n, where)
    g, _ = _field(spec, actual, "g")
    damping, where = _field(spec, actual, "B_link")
    return np.concatenate([joint_rows(spec, n, actual),
                           pack_planar(links["m"], links["l"], links["lc"], links["I"], g),
                           per_joint(damping, n, where)])


def _damping(n: int) -> int:
    """Offset of the B_link row in a parameter set (after the common rows and the tree)."""
    return PLANT_COMMON * n + _HEADER + _BODY * n


def check_params(params, n: int) -> None:
    """Refuse a parameter set the compiled kernels cannot run, in one line
    (fjrun.dynamics.tree.check_packed: parents before children, indices in range)."""
    p = np.asarray(params, dtype=np.float64)
    if p.size != _damping(n) + n:
        raise ValueError(f"plant: parameter set of {p.size} floats, expected {_damping(n) + n}")
    _tree.check_packed(p[PLANT_COMMON * n:_damping(n)], n, "plant")
    bl = p[_damping(n):]
    if not np.all(np.isfinite(bl)) or np.any(bl < 0.0):
        raise ValueError("plant.B_link: link damping must be finite and non-negative")


def work_size(n: int) -> int:
    """Scratch floats the tree kernels need."""
    return _tree.work_size(n)


@jit(inline=True)
def mass_matrix(fp, po, q, oq, n, M_, oM, w, ow):
    """M = D(q) at M_[oM:] (row-major n x n): CRBA over the packed tree."""
    _tree_mass_matrix(fp, po + PLANT_COMMON * n, q, oq, n, M_, oM, w, ow)


@jit(inline=True)
def coriolis(fp, po, q, oq, v, ov, n, out, o, w, ow):
    """out = C(q, v) v + B_l v: RNEA with gravity off, plus the link damping."""
    _tree_coriolis(fp, po + PLANT_COMMON * n, q, oq, v, ov, n, out, o, w, ow)
    ob = po + PLANT_COMMON * n + _HEADER + _BODY * n
    for i in range(n):
        out[o + i] += fp[ob + i] * v[ov + i]  # link-side damping B_l dq_l


@jit(inline=True)
def gravity(fp, po, q, oq, n, out, o, w, ow):
    """out = G(q): RNEA with v = 0."""
    _tree_gravity(fp, po + PLANT_COMMON * n, q, oq, n, out, o, w, ow)


@jit(inline=True)
def mass_and_bias(fp, po, q, oq, v, ov, n, M_, oM, C, oc, G, og, w, ow):
    """D(q) at M_[oM:], C(q, v) v + G(q) at C[oc:] in one RNEA pass (the rotations
    shared with the CRBA) and 0 at G[og:]: callers add C and G."""
    _tree_mass_and_bias(fp, po + PLANT_COMMON * n, q, oq, v, ov, n, M_, oM, C, oc, w, ow)
    ob = po + PLANT_COMMON * n + _HEADER + _BODY * n
    for i in range(n):
        C[oc + i] += fp[ob + i] * v[ov + i]  # link-side damping B_l dq_l
        G[og + i] = 0.0


def tree_params(params: np.ndarray, n: int) -> np.ndarray:
    """The packed tree inside one parameter set (for energy checks, not the hot path)."""
    return np.asarray(params)[PLANT_COMMON * n:_damping(n)]
