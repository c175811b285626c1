"""Motor-side PD control with gravity compensation (Tomei 1991), n joints.

P. Tomei, "A simple PD controller for robots with elastic joints", IEEE Trans.
Automatic Control 36(10), 1208-1213, 1991:

    theta_d = q_d + K^-1 G(q_d)
    tau     = -Kp (theta - theta_d) - Kd theta' + G(q_d)

with G the nominal model's gravity, theta the motor position and theta' the
motor velocity (measured: the law is full state on the motor side). It is a
*regulation* law: for a constant q_d and Kp large enough (Kp > the largest
gradient of G, per Tomei) the equilibrium q = theta - K^-1 G(q) = q_d is
globally asymptotically stable. For a moving q_d = sin t it has no feedforward
of the reference's velocity or acceleration, so it tracks with a lag and an
error that does not vanish. On the paper's single-link benchmark the link mode
(3.74 rad/s, damping ratio 0.02, in the loop linearised about q = 0 with the
default gains; sqrt((k + m g l) / D) = 3.85 rad/s with the motor locked) is
damped only through the spring, so no
choice of (Kp, Kd) does much better than 0.27 rad of steady-state error on
sin t (scanned Kp 20..5000, Kd 1..60 with an independent NumPy model); the
defaults Kp = 40 N m/rad, Kd = 8 N m s/rad are near that optimum (max error
over 5-10 s 0.28 rad, against 0.002 for DSC) and regulate a constant q_d with a
decay time of about 13 s (docs/extending.md).

Signals: theta_d (n). No states.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from fjrun._jit import jit
from fjrun.blocks.fields import Layout
from fjrun.blocks.layout import (
    IT_N,
    IT_WMEAS,
    M_DQ_MOTOR,
    M_Q_MOTOR,
    P_K,
    Y_QREF,
    Y_TAUCMD,
)
from fjrun.blocks.plants.dispatch import gravity, nominal_plant
from fjrun.blocks.types import Model, Packed, PositiveOrList, joint_names, per_joint, rows

KIND = "pd"
LABEL = "motor PD + gravity compensation (Tomei 1991)"
SHORT_LABEL = "PD (Tomei)"
STYLE = {"color": "#2ca02c", "ls": "-.", "label": LABEL}
MEASURES_VELOCITY = True
MEASURES = ("q_motor", "dq_motor")  # what it reads of the measurement (tables' "measures")
TUNED_GAINS = ("kp", "kd")  # compare --tune
SIGNALS = ("theta_d",)
INTS = ()
LAYOUT = Layout(
    INTS,
    params={"kp": "n", "kd": "n"},
    signals={s: "n" for s in SIGNALS},
    scratch={"gravity": "n"},  # G(q_d)
)
P, _, Y, W = LAYOUT.slots


class Spec(Model):
    """Motor-side PD with gravity compensation (Tomei 1991): a regulation law."""

    kind: Literal["pd"]
    kp: PositiveOrList = Field(40.0, description="motor position gain Kp [N m/rad]")
    kd: PositiveOrList = Field(8.0, description="motor velocity gain Kd [N m s/rad]")


def reading(ctrl: dict) -> str:
    # the signals it reads (q_motor, dq_motor and the reference: not the link; MEASURES)
    return "motor-side (q_r, dq_r)"


def check(ctrl: Spec, n: int) -> None:
    from fjrun.blocks.types import check_lengths

    check_lengths([("controller.kp", ctrl.kp), ("controller.kd", ctrl.kd)], n)


def pack(spec, n: int, x0_plant) -> Packed:
    ctrl = spec.controller
    return Packed(
        params=rows(n, [per_joint(ctrl.kp, n, "controller.kp"),
                        per_joint(ctrl.kd, n, "controller.kd")]),
        signals=[s for base in SIGNALS for s in joint_names(base, n)],
        work=LAYOUT.size("scratch", n=n),
    )


@jit
def output(t, x, dx, y, w, it, fp, b):
    """y[theta_d] and y[tau_cmd] from the measured motor state (fields: :data:`LAYOUT`)."""
    n = it[IT_N]
    model, po_nom, okw = nominal_plant(it)
    om = it[IT_WMEAS]
    TH, DTH = om + M_Q_MOTOR * n, om + M_DQ_MOTOR * n  # measured motor position and velocity
    KP, KD = it[b + P.kp], it[b + P.kd]
    G = it[b + W.gravity]
    THD = it[b + Y.theta_d]
    gravity(model, fp, po_nom, y, Y_QREF * n, n, w, G, w, okw)
    for i in range(n):
        y[THD + i] = y[Y_QREF * n + i] + w[G + i] / fp[po_nom + P_K * n + i]
        y[Y_TAUCMD * n + i] = (-fp[KP + i] * (w[TH + i] - y[THD + i])
                               - fp[KD + i] * w[DTH + i] + w[G + i])


@jit(inline=True)
def update(t, x, dx, y, w, it, fp, b):
    """No states."""
    return
