"""Any serial (or tree) arm of revolute joints from a URDF, elastic joints (``kind = "urdf"``).

``urdf`` is a robot name of the ``example-robot-data`` package (panda, ur5,
double_pendulum, ...) or a path to a ``.urdf`` file; ``joints`` names the joints
that move (the others are locked at their neutral position; default every
revolute joint). The rigid-link dynamics are read with Pinocchio when the spec is
validated and packed as a kinematic tree (:mod:`fjrun.dynamics.urdf`); the right-
hand side evaluates them with the compiled CRBA / RNEA kernels of the ``planar``
kind (no Python, no Pinocchio inside it). Gravity acts along -z of the base.

    D(q) ddq_l + C(q, dq_l) dq_l + G(q) + K (q_l - q_r) = tau_dl
    J ddq_r + B dq_r - K (q_l - q_r) = tau + tau_dr

Parameter set at fp[po:]: the common rows K, J, B (n each), then the packed tree.
Pinocchio and example-robot-data are the optional extra ``fjrun[robots]``;
without them the spec is refused in one line saying what to install.
"""

from __future__ import annotations

import functools
from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from fjrun.blocks.plants.planar import (  # noqa: F401 - the plant hooks (fjrun.blocks.abi)
    coriolis,
    gravity,
    joint_rows,
    mass_and_bias,
    mass_matrix,
    work_size,
)
from fjrun.blocks.types import Model, NonNegative, NonNegativeOrList, PositiveOrList

__all__ = ["Spec", "pack", "work_size", "mass_matrix", "coriolis", "gravity", "arm"]

KIND = "urdf"
LABEL = "arm from a URDF, elastic joints"
JOINT_FIELDS = ("k", "J", "B")


class Actual(Model):
    """The true plant where it differs from the nominal model (unset = nominal)."""

    k: PositiveOrList | None = Field(None, description="joint stiffness [N m/rad]")
    J: PositiveOrList | None = Field(None, description="motor inertia [kg m^2]")
    B: NonNegativeOrList | None = Field(None, description="motor viscous damping [N m s/rad]")
    g: NonNegative | None = Field(None, description="gravity [m/s^2]")


@functools.lru_cache(maxsize=32)
def arm(urdf: str, joints: tuple[str, ...] | None, g: float) -> tuple[np.ndarray, tuple[str, ...]]:
    """(packed tree, joint names) of a URDF arm, read once per (urdf, joints, g)."""
    from fjrun.dynamics.urdf import pack_urdf

    packed, names = pack_urdf(urdf, list(joints) if joints is not None else None, g=g)
    packed.setflags(write=False)
    return packed, tuple(names)


class Spec(Model):
    """A URDF arm with elastic joints; the controller sees these nominal values."""

    kind: Literal["urdf"] = Field("urdf", description="plant model")
    urdf: str = Field(description="robot name from example-robot-data (panda, ur5, ...) "
                      "or a path to a .urdf file")
    joints: list[str] | None = Field(
        None, min_length=1, description="names of the joints that move (the others are "
        "locked at their neutral position); default every revolute joint")
    k: PositiveOrList = Field(description="joint stiffness [N m/rad]; a number for every joint")
    J: PositiveOrList = Field(description="motor (rotor) inertia reflected to the joint "
                              "[kg m^2]; a number for every joint")
    B: NonNegativeOrList = Field(0.0, description="motor-side viscous damping [N m s/rad]")
    g: NonNegative = Field(9.81, description="gravity along -z of the base [m/s^2]")
    tau_max: PositiveOrList | None = Field(
        None, description="actuator saturation |tau_i| <= tau_max_i [N m]; none by default"
    )
    initial: Initial = Field(default_factory=lambda: Initial())
    actual: Actual | None = Field(
        None, description="true plant parameters where they differ from the nominal ones "
        "(the rigid links are the URDF's in both)"
    )

    @model_validator(mode="after")
    def _readable(self) -> Spec:
        from fjrun.dynamics.urdf import RobotsMissing

        try:
            self.joint_names  # noqa: B018 (reads the URDF: bad names are refused here)
        except RobotsMissing as exc:
            raise ValueError(str(exc)) from None
        return self

    @property
    def joint_names(self) -> tuple[str, ...]:
        return arm(self.urdf, tuple(self.joints) if self.joints is not None else None, self.g)[1]

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    def per_joint_fields(self) -> list[tuple[str, object]]:
        out = [(f"plant.{f}", getattr(self, f)) for f in JOINT_FIELDS]
        out.append(("plant.tau_max", self.tau_max))
        if self.actual is not None:
            out += [(f"plant.actual.{f}", getattr(self.actual, f)) for f in JOINT_FIELDS]
        return out


from fjrun.blocks.plants.initial import Initial  # noqa: E402

Spec.model_rebuild()


def pack(spec: Spec, n: int, actual: bool) -> np.ndarray:
    """The nominal (actual=False) or true parameter set: K, J, B rows, then the tree."""
    g = spec.g
    if actual and spec.actual is not None and spec.actual.g is not None:
        g = spec.actual.g
    packed, _ = arm(spec.urdf, tuple(spec.joints) if spec.joints is not None else None, g)
    return np.concatenate([joint_rows(spec, n, actual), packed])
