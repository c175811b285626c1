"""Any serial (or tree) arm of revolute joints from a URDF, elastic joints (``kind = "urdf"``).

``urdf`` is a robot name of the ``example-robot-data`` package (panda, ur5,
double_pendulum, ...) or a path to a ``.urdf`` file; ``joints`` names the joints
that move (the others are locked at their neutral position; default every
revolute joint). The rigid-link dynamics are read with Pinocchio when the spec is
validated and packed as a kinematic tree (:mod:`fjrun.dynamics.urdf`); the right-
hand side evaluates them with the compiled CRBA / RNEA kernels of the ``planar``
kind (no Python, no Pinocchio inside it). Gravity acts along -z of the base.

    D(q) ddq_l + C(q, dq_l) dq_l + G(q) + B_l dq_l + K (q_l - q_r) = tau_dl
    J ddq_r + B dq_r - K (q_l - q_r) = tau + tau_dr

What is read from the URDF (docs/multijoint.md): the links' masses, centres of
mass, inertias and joint placements (D, C, G); each joint's ``<dynamics damping>``
as the link-side viscous friction B_l (``plant.B_link``, default the URDF's value);
its ``<limit effort>`` as the actuator limit where ``plant.tau_max = "urdf"``; its
``<limit velocity>`` and position limits as the metrics ``velocity_limit_fraction_i``
and ``position_limit_fraction_i`` (fraction of the run beyond each). A rotor
inertia in the model (Pinocchio's ``armature``) is not added to D: the elastic-joint
model carries the rotor on the motor side, ``plant.J``, and counting it in both
would count it twice. ``<dynamics friction>`` (link-side Coulomb) is not modelled.

Parameter set at fp[po:]: the common rows K, J, B, fc, v_eps (n each), then the
packed tree, then B_l (n).
Pinocchio and example-robot-data are the optional extra ``fjrun[robots]``;
without them the spec is refused in one line saying what to install.
"""

from __future__ import annotations

import functools
from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from fjrun.blocks.plants.planar import (  # noqa: F401 - the plant hooks (fjrun.blocks.abi)
    check_params,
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
    B_link: NonNegativeOrList | None = Field(
        None, description="link-side viscous damping [N m s/rad]")
    g: NonNegative | None = Field(None, description="gravity [m/s^2]")


@functools.lru_cache(maxsize=32)
def arm(urdf: str, joints: tuple[str, ...] | None, g: float) -> tuple[np.ndarray, tuple[str, ...]]:
    """(packed tree, joint names) of a URDF arm, read once per (urdf, joints, g); the
    model's armature is not added to D (the rotor is plant.J, module docstring)."""
    from fjrun.dynamics.urdf import pack_urdf

    packed, names = pack_urdf(urdf, list(joints) if joints is not None else None, g=g,
                              armature=False)
    packed.setflags(write=False)
    return packed, tuple(names)


@functools.lru_cache(maxsize=32)
def joint_data(urdf: str, joints: tuple[str, ...] | None) -> dict[str, np.ndarray]:
    """The URDF's per-joint data fjrun reads besides the links: damping [N m s/rad],
    effort [N m], velocity [rad/s], lower and upper position limits [rad]."""
    from fjrun.dynamics.urdf import joint_limits

    out = joint_limits(urdf, list(joints) if joints is not None else None)
    for v in out.values():
        v.setflags(write=False)
    return out


def _joints_key(joints) -> tuple[str, ...] | None:
    return tuple(joints) if joints is not None else None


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
    B_link: NonNegativeOrList | None = Field(
        None, description="link-side viscous damping [N m s/rad]; default (none) the URDF's "
        "joint damping (<dynamics damping>, 0 where it gives none)")
    g: NonNegative = Field(9.81, description="gravity along -z of the base [m/s^2]")
    tau_max: PositiveOrList | None = Field(
        None, description="actuator saturation |tau_i| <= tau_max_i [N m]; \"urdf\": the "
        "URDF's effort limits (stored as their values); none by default"
    )
    initial: Initial = Field(default_factory=lambda: Initial())
    actual: Actual | None = Field(
        None, description="true plant parameters where they differ from the nominal ones "
        "(the rigid links are the URDF's in both)"
    )

    @model_validator(mode="before")
    @classmethod
    def _urdf_limits(cls, data):
        """tau_max = "urdf": the URDF's effort limits, one per joint, in the spec."""
        if not isinstance(data, dict) or data.get("tau_max") != "urdf" or "urdf" not in data:
            return data
        from fjrun.dynamics.urdf import RobotsMissing

        try:
            effort = joint_data(str(data["urdf"]), _joints_key(data.get("joints")))["effort"]
        except RobotsMissing as exc:
            raise ValueError(str(exc)) from None
        if not np.all(np.isfinite(effort) & (effort > 0)):
            raise ValueError(f"plant.tau_max = 'urdf': the URDF gives no positive effort "
                             f"limit for every joint ({effort.tolist()})")
        return {**data, "tau_max": [float(v) for v in effort]}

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
        out = [(f"plant.{f}", getattr(self, f)) for f in (*JOINT_FIELDS, "B_link")]
        out.append(("plant.tau_max", self.tau_max))
        if self.actual is not None:
            out += [(f"plant.actual.{f}", getattr(self.actual, f))
                    for f in (*JOINT_FIELDS, "B_link")]
        return out

    def joint_limits(self) -> dict[str, np.ndarray]:
        """The URDF's velocity and position limits (for the metrics; inf: none)."""
        d = joint_data(self.urdf, _joints_key(self.joints))
        return {k: d[k] for k in ("velocity", "lower", "upper")}

    def link_damping(self, actual: bool = False) -> np.ndarray:
        """B_l per joint: plant.actual.B_link, plant.B_link, else the URDF's damping."""
        from fjrun.blocks.types import per_joint

        n = self.n_joints
        if actual and self.actual is not None and self.actual.B_link is not None:
            return np.asarray(per_joint(self.actual.B_link, n, "plant.actual.B_link"))
        if self.B_link is not None:
            return np.asarray(per_joint(self.B_link, n, "plant.B_link"))
        return np.array(joint_data(self.urdf, _joints_key(self.joints))["damping"])


from fjrun.blocks.plants.initial import Initial  # noqa: E402

Spec.model_rebuild()


def pack(spec: Spec, n: int, actual: bool) -> np.ndarray:
    """The nominal (actual=False) or true parameter set: the common rows, the tree, B_l."""
    g = spec.g
    if actual and spec.actual is not None and spec.actual.g is not None:
        g = spec.actual.g
    packed, _ = arm(spec.urdf, _joints_key(spec.joints), g)
    return np.concatenate([joint_rows(spec, n, actual), packed, spec.link_damping(actual)])
