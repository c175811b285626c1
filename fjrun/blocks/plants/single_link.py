"""The paper's single-link flexible-joint arm (Jia 2023, (58)), one joint per row.

    D ddq_l + m g l sin(q_l) + k (q_l - q_r) = tau_dl
    J ddq_r + B dq_r + fc tanh(dq_r / v_eps) - k (q_l - q_r) = tau + tau_dr  (B = fc = 0 in the paper)

D constant, C = 0, G = m g l sin(q_l). Parameter set at fp[po:] (n = joints):
the common rows K, J, B, fc, v_eps (fjrun.blocks.layout P_*), then m, l, g, D.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from pydantic import Field

from fjrun._jit import jit
from fjrun.blocks.layout import P_B, P_FC, P_J, P_K, P_VEPS, PLANT_COMMON
from fjrun.blocks.types import (
    Model,
    NonNegative,
    NonNegativeOrList,
    Positive,
    PositiveOrList,
    per_joint,
)

KIND = "single-link"
LABEL = "single-link arm (Jia 2023, (58))"

# kind-specific rows after the common ones
M, L, G, D = PLANT_COMMON, PLANT_COMMON + 1, PLANT_COMMON + 2, PLANT_COMMON + 3
ROWS = PLANT_COMMON + 4


class Actual(Model):
    """The true plant where it differs from the nominal model (unset = nominal)."""

    m: PositiveOrList | None = Field(None, description="link mass [kg]")
    l: PositiveOrList | None = Field(None, description="link length to centre of mass [m]")
    k: PositiveOrList | None = Field(None, description="joint stiffness [N m/rad]")
    D: PositiveOrList | None = Field(None, description="link inertia [kg m^2]")
    J: PositiveOrList | None = Field(None, description="motor inertia [kg m^2]")
    g: NonNegative | None = Field(None, description="gravity [m/s^2]")
    B: NonNegativeOrList | None = Field(None, description="motor viscous damping [N m s/rad]")
    fc: NonNegativeOrList | None = Field(None, description="motor Coulomb friction [N m]")


class Spec(Model):
    """Flexible-joint manipulator; the controller always sees these nominal values.

    ``single-link`` is the paper's benchmark (58):
    D ddq_l + m g l sin(q_l) + k (q_l - q_r) = tau_dl,
    J ddq_r - k (q_l - q_r) = tau + tau_dr - B dq_r - fc tanh(dq_r / v_eps).

    The motor-side friction (B, fc; zero by default, as in the paper) acts on the
    simulated plant only: neither of the paper's controllers models it. The Coulomb
    term uses the smooth sign tanh(dq_r / v_eps), so the right-hand side stays
    smooth for the adaptive solvers; |fc tanh| is within 1 % of fc for
    |dq_r| > 2.65 v_eps.
    """

    kind: Literal["single-link"] = Field("single-link", description="plant model")
    m: PositiveOrList = Field(2.0, description="link mass [kg]")
    l: PositiveOrList = Field(1.0, description="link length to centre of mass [m]")
    k: PositiveOrList = Field(10.0, description="joint stiffness [N m/rad]")
    D: PositiveOrList = Field(2.0, description="link inertia [kg m^2]")
    J: PositiveOrList = Field(0.5, description="motor inertia [kg m^2]")
    g: NonNegative = Field(
        9.81, description="gravity [m/s^2]; not stated in the paper, 9.81 assumed"
    )
    tau_max: Positive | None = Field(
        None, description="actuator saturation |tau| <= tau_max [N m]; none by default"
    )
    B: NonNegativeOrList = Field(
        0.0, description="motor viscous damping B [N m s/rad]; 0 in the paper"
    )
    fc: NonNegativeOrList = Field(
        0.0, description="motor Coulomb friction fc [N m], as fc tanh(dq_r / v_eps); 0 in the "
        "paper"
    )
    v_eps: Positive = Field(
        0.01, description="velocity scale of the smooth sign tanh(dq_r / v_eps) of the "
        "Coulomb friction [rad/s]"
    )
    initial: Initial = Field(default_factory=lambda: Initial())
    actual: Actual | None = Field(
        None, description="true plant parameters where they differ from the nominal ones"
    )

    @property
    def n_joints(self) -> int:
        return 1

    def per_joint_fields(self) -> list[tuple[str, object]]:
        names = ("m", "l", "k", "D", "J", "B", "fc")
        out = [(f"plant.{f}", getattr(self, f)) for f in names]
        if self.actual is not None:
            out += [(f"plant.actual.{f}", getattr(self.actual, f)) for f in names]
        return out


from fjrun.blocks.plants.initial import Initial  # noqa: E402

Spec.model_rebuild()


def pack(spec: Spec, n: int, actual: bool) -> np.ndarray:
    """The nominal (actual=False) or true parameter set, ROWS x n flattened."""
    src = spec.actual if actual and spec.actual is not None else spec
    rows = np.zeros((ROWS, n))
    where = "plant.actual." if actual and spec.actual is not None else "plant."
    for row, name in ((M, "m"), (L, "l"), (P_K, "k"), (D, "D"), (P_J, "J"), (P_B, "B"),
                      (P_FC, "fc")):
        value = getattr(src, name)
        if value is None:  # actual plant field not set: nominal
            value = getattr(spec, name)
        rows[row] = per_joint(value, n, where + name)
    g = spec.g if src is spec or src.g is None else src.g
    rows[G] = g
    rows[P_VEPS] = spec.v_eps
    return rows.ravel()


def work_size(n: int) -> int:
    """Scratch floats mass_matrix, coriolis and gravity need (none)."""
    return 0


@jit(inline=True)
def mass_matrix(fp, po, q, oq, n, M_, oM, w, ow):
    """M = D(q) at M_[oM:] (row-major n x n), here constant and diagonal."""
    for i in range(n):
        for j in range(n):
            M_[oM + i * n + j] = 0.0
        M_[oM + i * n + i] = fp[po + D * n + i]


@jit(inline=True)
def coriolis(fp, po, q, oq, v, ov, n, out, o, w, ow):
    """out = C(q, v) v: zero for the single link."""
    for i in range(n):
        out[o + i] = 0.0


@jit(inline=True)
def gravity(fp, po, q, oq, n, out, o, w, ow):
    """out = G(q) = m g l sin(q)."""
    for i in range(n):
        out[o + i] = fp[po + M * n + i] * fp[po + G * n + i] * fp[po + L * n + i] * math.sin(
            q[oq + i])


def potential(params: np.ndarray, n: int, q: np.ndarray) -> float:
    """Gravity potential [J] with zero at q = 0 (for energy checks, not the hot path)."""
    p = params.reshape(ROWS, n)
    return float(np.sum(p[M] * p[G] * p[L] * (1.0 - np.cos(q))))


@jit(inline=True)
def mass_and_bias(fp, po, q, oq, v, ov, n, M_, oM, C, oc, G, og, w, ow):
    """mass_matrix into M_[oM:], coriolis into C[oc:], gravity into G[og:]."""
    mass_matrix(fp, po, q, oq, n, M_, oM, w, ow)
    coriolis(fp, po, q, oq, v, ov, n, C, oc, w, ow)
    gravity(fp, po, q, oq, n, G, og, w, ow)
