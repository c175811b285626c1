"""Standard dynamic surface control, full state feedback, n joints.

After Swaroop, Hedrick, Yip and Gerdes (2000), IEEE TAC 45(10); the n-link form
uses D(x1), C(x1, x2) x2 and G(x1) of the nominal model:

    S1 = x1 - q_ld,  x2d = -eta1 S1 + dq_ld,       alpha2 dx2f + x2f = x2d
    S2 = x2 - x2f,   x3d = x1 + K^-1 (D (dx2f - eta2 S2) + C x2 + G), alpha3 dx3f + x3f = x3d
    S3 = x3 - x3f,   x4d = -eta3 S3 + dx3f,        alpha4 dx4f + x4f = x4d
    S4 = x4 - x4f,   tau = J (dx4f - eta4 S4) - K (x1 - x3) + B x4 + fc tanh(x4 / v_eps)

(B, fc, v_eps: the nominal motor damping and smoothed Coulomb friction, so that
S4' = -eta4 S4 on the nominal model.)

States [x2f, x3f, x4f] (n each); signals [x2d, x3d, x4d, S1, S2, S3, S4] (n each).
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from fjrun._jit import jit
from fjrun.blocks.fields import Layout
from fjrun.blocks.layout import (
    IT_N,
    IT_WMEAS,
    M_DQ_LINK,
    M_DQ_MOTOR,
    M_Q_LINK,
    M_Q_MOTOR,
    P_J,
    P_K,
    Y_DQREF,
    Y_QREF,
    Y_TAUCMD,
)
from fjrun.blocks.linalg import matvec
from fjrun.blocks.plants.dispatch import (
    mass_and_bias,
    motor_friction,
    nominal_plant,
)
from fjrun.blocks.types import FilterInit, Model, Packed, Positive, joint_names, rows

KIND = "dsc"
LABEL = "standard DSC (full state)"
SHORT_LABEL = "standard DSC"
STYLE = {"color": "#d62728", "ls": "--", "label": LABEL}
MEASURES_VELOCITY = True
STATES = ("x2f", "x3f", "x4f")
SIGNALS = ("x2d", "x3d", "x4d", "S1", "S2", "S3", "S4")
FILTER_CHAIN = (("x2f", "x2d"), ("x3f", "x3d"), ("x4f", "x4d"))  # (state, its input)
INTS = ()
GAINS = ("alpha2", "alpha3", "alpha4", "eta1", "eta2", "eta3", "eta4")
LAYOUT = Layout(
    INTS,
    params={g: "n" for g in GAINS},
    states={s: "n" for s in STATES},
    signals={s: "n" for s in SIGNALS},
    scratch={"mass": "n * n", "rhs": "n", "mass_rhs": "n", "coriolis": "n", "gravity": "n"},
)
P, X, Y, W = LAYOUT.slots
FIGURE_ORDER = 1  # second in figures and legends (after the proposed scheme)
TUNED_GAINS = ("eta1", "eta2", "eta3", "eta4")  # compare --tune


class Spec(Model):
    """Standard dynamic surface control, full state feedback (docs/equations.md, [E23]-[E29])."""

    kind: Literal["dsc"]
    alpha2: Positive = Field(0.01, description="filter time constant for x2d [s]")
    alpha3: Positive = Field(0.01, description="filter time constant for x3d [s]")
    alpha4: Positive = Field(0.01, description="filter time constant for x4d [s]")
    eta1: Positive = Field(5.0, description="surface gain S1 [1/s]")
    eta2: Positive = Field(45.0, description="surface gain S2 [1/s]")
    eta3: Positive = Field(25.0, description="surface gain S3 [1/s]")
    eta4: Positive = Field(5.0, description="surface gain S4 [1/s]")
    filter_init: FilterInit = Field(
        "input", description="'input': every filter starts at its input, x_if(0) = x_id(0) "
        "(docs/equations.md); 'zero': filters start at 0"
    )


def reading(ctrl: dict) -> str:
    return "full-state"


def pack(spec, n: int, x0_plant) -> Packed:
    ctrl = spec.controller
    return Packed(
        params=rows(n, [[getattr(ctrl, g)] * n for g in GAINS]),
        x0=[0.0] * (len(STATES) * n),
        states=[s for base in STATES for s in joint_names(base, n)],
        signals=[s for base in SIGNALS for s in joint_names(base, n)],
        work=LAYOUT.size("scratch", n=n),
    )


@jit
def output(t, x, dx, y, w, it, fp, b):
    """Filter derivatives, signals and y[tau_cmd] (fields: :data:`LAYOUT`)."""
    n = it[IT_N]
    model, po_nom, okw = nominal_plant(it)
    om = it[IT_WMEAS]
    X1, X2 = om + M_Q_LINK * n, om + M_DQ_LINK * n  # measured (full state)
    X3, X4 = om + M_Q_MOTOR * n, om + M_DQ_MOTOR * n
    X2F, X3F, X4F = it[b + X.x2f], it[b + X.x3f], it[b + X.x4f]
    X2D, X3D, X4D = it[b + Y.x2d], it[b + Y.x3d], it[b + Y.x4d]
    S1, S2, S3, S4 = it[b + Y.S1], it[b + Y.S2], it[b + Y.S3], it[b + Y.S4]
    A2, A3, A4 = it[b + P.alpha2], it[b + P.alpha3], it[b + P.alpha4]
    E1, E2, E3, E4 = it[b + P.eta1], it[b + P.eta2], it[b + P.eta3], it[b + P.eta4]
    QD, DQD, TAUCMD = Y_QREF * n, Y_DQREF * n, Y_TAUCMD * n
    oM, orr, ov = it[b + W.mass], it[b + W.rhs], it[b + W.mass_rhs]
    oc, og = it[b + W.coriolis], it[b + W.gravity]
    for i in range(n):
        # first surface: S1 = x1 - q_ld, x2d = -eta1 S1 + dq_ld, filtered by alpha2
        y[S1 + i] = w[X1 + i] - y[QD + i]
        y[X2D + i] = -fp[E1 + i] * y[S1 + i] + y[DQD + i]
        dx[X2F + i] = (y[X2D + i] - x[X2F + i]) / fp[A2 + i]
        y[S2 + i] = w[X2 + i] - x[X2F + i]
        w[orr + i] = dx[X2F + i] - fp[E2 + i] * y[S2 + i]
    # second surface: x3d = x1 + [D (dx2f - eta2 S2) + C x2 + G] / k (nominal link equation)
    mass_and_bias(model, fp, po_nom, w, X1, w, X2, n, w, oM, w, oc, w, og, w, okw)
    matvec(w, oM, w, orr, n, w, ov)
    for i in range(n):
        K = fp[po_nom + P_K * n + i]
        y[X3D + i] = w[X1 + i] + (w[ov + i] + w[oc + i] + w[og + i]) / K
        dx[X3F + i] = (y[X3D + i] - x[X3F + i]) / fp[A3 + i]
        y[S3 + i] = w[X3 + i] - x[X3F + i]
        # third surface: x4d = -eta3 S3 + dx3f, filtered by alpha4
        y[X4D + i] = -fp[E3 + i] * y[S3 + i] + dx[X3F + i]
        dx[X4F + i] = (y[X4D + i] - x[X4F + i]) / fp[A4 + i]
        y[S4 + i] = w[X4 + i] - x[X4F + i]
        # fourth surface: motor torque tau = J (dx4f - eta4 S4) - k (x1 - x3)
        y[TAUCMD + i] = (
            fp[po_nom + P_J * n + i] * (dx[X4F + i] - fp[E4 + i] * y[S4 + i])
            - K * (w[X1 + i] - w[X3 + i])
            + motor_friction(fp, po_nom, n, i, w[X4 + i])  # the nominal B x4 + fc tanh(x4 / v_eps)
        )


@jit(inline=True)
def update(t, x, dx, y, w, it, fp, b):
    """Nothing: the filter derivatives are set by output."""
    return
