"""Controller kind ``my-pd``: motor PD with reference velocity feedforward (example plug-in).

    tau = Kp (q_rd - q_r) + Kd (dq_ld - dq_r) + G(q_ld),   q_rd = q_ld + K^-1 G(q_ld)

A controller block in the form of fjrun's docs/extending.md: a pydantic Spec
(unknown keys refused), ``pack`` (parameters, names, scratch size), ``reading``
(the catalog label) and compiled ``output`` / ``update`` over fjrun's two
tables (``it`` ints, ``fp`` floats) at the block's row base ``b``.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field

from fjrun._jit import jit
from fjrun.blocks.layout import (
    B_EXTRA,
    B_PO,
    B_WO,
    B_YO,
    IT_N,
    IT_PLANT,
    IT_WMEAS,
    P_K,
    Y_DQREF,
    Y_QREF,
    Y_TAUCMD,
)
from fjrun.blocks.plants.dispatch import EX_KIND_WORK, plant_model, gravity
from fjrun.blocks.types import Model, Packed, Positive, joint_names

KIND = "my-pd"
LABEL = "my PD (example plug-in)"
SHORT_LABEL = "my PD"
STYLE = {"color": "#8c564b", "ls": "-", "label": LABEL}
MEASURES_VELOCITY = True
MEASURES = ("q_motor", "dq_motor")
STATES = ()
SIGNALS = ("q_rd",)
INTS = ()

KP, KD = range(2)


class Spec(Model):
    """Motor PD with reference velocity feedforward (example plug-in)."""

    kind: Literal["my-pd"]
    kp: Positive = Field(50.0, description="motor position gain [N m/rad]")
    kd: Positive = Field(10.0, description="motor velocity gain [N m s/rad]")


def reading(ctrl: dict) -> str:
    return "motor-side"


def pack(spec, n: int, x0_plant) -> Packed:
    c = spec.controller
    return Packed(params=np.array([[c.kp] * n, [c.kd] * n], dtype=np.float64).ravel(),
                  signals=joint_names("q_rd", n), work=n)


@jit
def output(t, x, dx, y, w, it, fp, b):
    n = it[IT_N]
    pb = it[IT_PLANT]
    pn = it[pb + B_PO]  # the nominal plant's parameters
    po = it[b + B_PO]
    om = it[IT_WMEAS]  # the measurement: q_l, dq_l, q_r, dq_r (n each)
    og = it[b + B_WO]
    gravity(plant_model(it), fp, pn, y, Y_QREF * n, n, w, og, w, it[pb + B_EXTRA + EX_KIND_WORK])
    for i in range(n):
        qrd = y[Y_QREF * n + i] + w[og + i] / fp[pn + P_K * n + i]
        y[it[b + B_YO] + i] = qrd
        y[Y_TAUCMD * n + i] = (fp[po + KP * n + i] * (qrd - w[om + 2 * n + i])
                               + fp[po + KD * n + i] * (y[Y_DQREF * n + i] - w[om + 3 * n + i])
                               + w[og + i])


@jit
def update(t, x, dx, y, w, it, fp, b):
    return
