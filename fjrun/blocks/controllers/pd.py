"""Motor-side PD control with gravity compensation, n joints.

Tomei (1991), "A simple PD controller for robots with elastic joints", IEEE
Trans. Automatic Control 36(10), 1208-1213:

    tau = -Kp (q_r - q_rd) - Kd dq_r + G(q_ld),    q_rd = q_ld + K^-1 G(q_ld)

with the nominal G and K. It is a *regulation* law: for a constant q_ld the
equilibrium q_l = q_ld, q_r = q_rd is globally asymptotically stable when
Kp > 0, Kd > 0 and the smallest eigenvalue of [[K, -K], [-K, K + Kp]] exceeds
a bound on |dG/dq| (Tomei's condition; on the paper's arm k = 10 < m g l =
19.6, so the sufficient condition does not hold there, although the loop is
stable around the reference). Fed a moving q_ld(t) it has no feedforward of
the reference's velocity or acceleration: it tracks sin t with a lag and an
amplitude error that do not decay (the steady-state error is the size of the
reference's motion times (omega / omega_link)^2 and more), so its ITAE grows
with t_end. It measures the motor position and velocity only.

Parameters (rows, n each): kp, kd. Signals: q_rd (the motor set point).
"""

from __future__ import annotations

from typing import Literal

from fjrun.blocks.layout import (
    B_EXTRA,
    B_KIND,
    B_PO,
    B_WO,
    B_YO,
    IT_N,
    IT_PLANT,
    IT_WMEAS,
    P_K,
    Y_QREF,
    Y_TAUCMD,
)
from fjrun.blocks.plants.dispatch import EX_KIND_WORK, gravity
from fjrun.blocks.types import Model, Packed, PositiveOrList, check_lengths, joint_names, per_joint
from pydantic import Field

from fjrun._jit import jit

KIND = "pd"
LABEL = "motor PD + gravity compensation (Tomei 1991)"
SHORT_LABEL = "motor PD"
STYLE = {"color": "#7f7f7f", "ls": ":", "label": LABEL}
MEASURES_VELOCITY = True  # the motor velocity (the link velocity is never read)
MEASURES = ("q_motor", "dq_motor")
STATES = ()
SIGNALS = ("q_rd",)
INTS = ()

KP, KD = range(2)


class Spec(Model):
    """Motor-side PD with gravity compensation (Tomei 1991), a regulation law."""

    kind: Literal["pd"]
    kp: PositiveOrList = Field(
        20.0, description="motor position gain Kp [N m/rad]; per joint or one for all")
    kd: PositiveOrList = Field(
        5.0, description="motor velocity gain Kd [N m s/rad]; per joint or one for all")


def reading(ctrl: dict) -> str:
    return "motor-side"


def pack(spec, n: int, x0_plant) -> Packed:
    ctrl = spec.controller
    check_lengths([("controller.kp", ctrl.kp), ("controller.kd", ctrl.kd)], n)
    params = [per_joint(ctrl.kp, n, "controller.kp"), per_joint(ctrl.kd, n, "controller.kd")]
    import numpy as np

    return Packed(params=np.array(params, dtype=np.float64).ravel(),
                  signals=joint_names("q_rd", n), work=n)


@jit
def output(t, x, dx, y, w, it, fp, b):
    """y[tau_cmd] and y[q_rd] from the measured motor position and velocity."""
    n = it[IT_N]
    pb = it[IT_PLANT]
    kind = it[pb + B_KIND]
    pn = it[pb + B_PO]
    okw = it[pb + B_EXTRA + EX_KIND_WORK]
    po = it[b + B_PO]
    om = it[IT_WMEAS]
    QR, DQR = om + 2 * n, om + 3 * n
    og = it[b + B_WO]
    yo = it[b + B_YO]
    QD = Y_QREF * n
    gravity(kind, fp, pn, y, QD, n, w, og, w, okw)  # G(q_ld), nominal
    for i in range(n):
        qrd = y[QD + i] + w[og + i] / fp[pn + P_K * n + i]
        y[yo + i] = qrd
        y[Y_TAUCMD * n + i] = (-fp[po + KP * n + i] * (w[QR + i] - qrd)
                               - fp[po + KD * n + i] * w[DQR + i] + w[og + i])


@jit
def update(t, x, dx, y, w, it, fp, b):
    """No states."""
    return
