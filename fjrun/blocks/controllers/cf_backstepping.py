"""Command-filtered backstepping with compensated tracking errors, n joints.

Farrell, Polycarpou, Sharma and Dong (2009), "Command filtered backstepping",
IEEE Trans. Automatic Control 54(6), 1391-1395. The flexible-joint model in
strict-feedback form, x1 = q_l, x2 = dq_l, x3 = q_r, x4 = dq_r, nominal model:

    x1' = x2,  x2' = D^-1 (K (x3 - x1) - C x2 - G),  x3' = x4,
    x4' = J^-1 (u + K (x1 - x3) - B x4 - fc tanh(x4 / v_eps))

so g1 = I, g2 = D^-1 K, g3 = I, g4 = J^-1. With tracking errors
zt_i = x_i - x_ic (x_1c = q_ld) and compensated errors v_i = zt_i - xi_i:

    a1 = -k1 zt1 + dq_ld
    a2 = x1 + K^-1 [C x2 + G + D (dx2c - k2 zt2 - v1)]
    a3 = -k3 zt3 + dx3c - K D^-1 v2                     (g2^T v2)
    u  = J (dx4c - k4 zt4 - v3) - K (x1 - x3) + B x4 + fc tanh(x4 / v_eps)

Each virtual control a_i is passed through a second-order command filter
(Farrell's (9), without magnitude or rate limits), giving x_(i+1)c and its
derivative without differentiating a_i:

    ddx_(i+1)c = -2 zeta omega_n dx_(i+1)c - omega_n^2 (x_(i+1)c - a_i)

and the filtering error is compensated (Farrell's (10)):

    xi1' = -k1 xi1 + (x2c - a1) + xi2
    xi2' = -k2 xi2 + D^-1 K (x3c - a2 + xi3)
    xi3' = -k3 xi3 + (x4c - a3)            (xi4 = 0: u is not filtered)

so that on the nominal model V = sum |v_i|^2 / 2 has V' = -sum k_i |v_i|^2.
Full state (it measures every position and velocity).

States [x2c, dx2c, x3c, dx3c, x4c, dx4c, xi1, xi2, xi3] (n each); each filter
starts at its input with zero rate (filter_init = "input"), xi at 0.
Signals [a1, a2, a3, v1, v2, v3, v4] (n each; v4 = zt4).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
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
from fjrun.blocks.linalg import matvec, solve_small
from fjrun.blocks.plants.dispatch import (
    mass_and_bias,
    motor_friction,
    nominal_plant,
)
from fjrun.blocks.types import FilterInit, Model, Packed, Positive, joint_names

KIND = "cf-backstepping"
LABEL = "CF backstepping (Farrell 2009, full state)"
SHORT_LABEL = "CF backstepping"
STYLE = {"color": "#17becf", "ls": "--", "label": LABEL}
MEASURES_VELOCITY = True
MEASURES = ("q_link", "dq_link", "q_motor", "dq_motor")
STATES = ("x2c", "dx2c", "x3c", "dx3c", "x4c", "dx4c", "xi1", "xi2", "xi3")
SIGNALS = ("a1", "a2", "a3", "v1", "v2", "v3", "v4")
FILTER_CHAIN = (("x2c", "a1"), ("x3c", "a2"), ("x4c", "a3"))  # (state, its input)
INTS = ()
GAINS = ("k1", "k2", "k3", "k4", "omega_n", "zeta")
LAYOUT = Layout(
    INTS,
    params={g: "n" for g in GAINS},
    states={s: "n" for s in STATES},
    signals={s: "n" for s in SIGNALS},
    scratch={
        "mass": "n * n",  # D(x1), row-major
        "solve": "n * n + n",  # solve_small's scratch
        "rhs": "n",  # dx2c - k2 zt2 - v1, then K (x3c - a2 + xi3)
        "mass_rhs": "n",  # D times the first
        "coriolis": "n",
        "gravity": "n",
        "dinv": "n",  # D^-1 v2, then D^-1 K (x3c - a2 + xi3)
    },
)
P, X, Y, W = LAYOUT.slots
TUNED_GAINS = ("k1", "k2", "k3", "k4")  # compare --tune


class Spec(Model):
    """Command-filtered backstepping (Farrell, Polycarpou, Sharma & Dong 2009), full state."""

    kind: Literal["cf-backstepping"]
    k1: Positive = Field(10.0, description="gain of the link position error [1/s]")
    k2: Positive = Field(50.0, description="gain of the link velocity error [1/s]")
    k3: Positive = Field(20.0, description="gain of the motor position error [1/s]")
    k4: Positive = Field(20.0, description="gain of the motor velocity error [1/s]")
    omega_n: Positive = Field(
        300.0, description="natural frequency of the second-order command filters [rad/s]; "
        "it must be fast against the loop gains (k2 = 50 with omega_n = 100 diverges)")
    zeta: Positive = Field(1.0, description="damping ratio of the command filters")
    filter_init: FilterInit = Field(
        "input", description="'input': each command filter starts at its input with zero "
        "rate (in chain order); 'zero': filters start at 0")


def reading(ctrl: dict) -> str:
    return "full-state"


def pack(spec, n: int, x0_plant) -> Packed:
    ctrl = spec.controller
    return Packed(
        params=np.array([[getattr(ctrl, g)] * n for g in GAINS], dtype=np.float64).ravel(),
        x0=np.zeros(len(STATES) * n),
        states=[s for base in STATES for s in joint_names(base, n)],
        signals=[s for base in SIGNALS for s in joint_names(base, n)],
        work=LAYOUT.size("scratch", n=n),
    )


@jit
def output(t, x, dx, y, w, it, fp, b):
    """Virtual controls, compensated errors, y[tau_cmd] and every state derivative
    (fields: :data:`LAYOUT`)."""
    n = it[IT_N]
    model, po_nom, okw = nominal_plant(it)
    om = it[IT_WMEAS]
    X1, X2 = om + M_Q_LINK * n, om + M_DQ_LINK * n  # measured (full state)
    X3, X4 = om + M_Q_MOTOR * n, om + M_DQ_MOTOR * n
    X2C, DX2C, X3C = it[b + X.x2c], it[b + X.dx2c], it[b + X.x3c]
    DX3C, X4C, DX4C = it[b + X.dx3c], it[b + X.x4c], it[b + X.dx4c]
    XI1, XI2, XI3 = it[b + X.xi1], it[b + X.xi2], it[b + X.xi3]
    A1, A2, A3 = it[b + Y.a1], it[b + Y.a2], it[b + Y.a3]
    V1, V2, V3, V4 = it[b + Y.v1], it[b + Y.v2], it[b + Y.v3], it[b + Y.v4]
    K1, K2, K3, K4 = it[b + P.k1], it[b + P.k2], it[b + P.k3], it[b + P.k4]
    QD, DQD = Y_QREF * n, Y_DQREF * n
    oM, oA = it[b + W.mass], it[b + W.solve]
    ot, ov, oc, og = it[b + W.rhs], it[b + W.mass_rhs], it[b + W.coriolis], it[b + W.gravity]
    os_ = it[b + W.dinv]
    for i in range(n):
        zt1 = w[X1 + i] - y[QD + i]
        y[A1 + i] = -fp[K1 + i] * zt1 + y[DQD + i]
        y[V1 + i] = zt1 - x[XI1 + i]
        zt2 = w[X2 + i] - x[X2C + i]
        y[V2 + i] = zt2 - x[XI2 + i]
        w[ot + i] = x[DX2C + i] - fp[K2 + i] * zt2 - y[V1 + i]
    mass_and_bias(model, fp, po_nom, w, X1, w, X2, n, w, oM, w, oc, w, og, w, okw)
    matvec(w, oM, w, ot, n, w, ov)
    solve_small(w, oM, y, V2, n, w, os_, w, oA)  # D^-1 v2
    for i in range(n):
        K = fp[po_nom + P_K * n + i]
        y[A2 + i] = w[X1 + i] + (w[oc + i] + w[og + i] + w[ov + i]) / K
        zt3 = w[X3 + i] - x[X3C + i]
        y[V3 + i] = zt3 - x[XI3 + i]
        y[A3 + i] = -fp[K3 + i] * zt3 + x[DX3C + i] - K * w[os_ + i]
        zt4 = w[X4 + i] - x[X4C + i]
        y[V4 + i] = zt4
        y[Y_TAUCMD * n + i] = (fp[po_nom + P_J * n + i] * (x[DX4C + i] - fp[K4 + i] * zt4
                                                             - y[V3 + i])
                               - K * (w[X1 + i] - w[X3 + i])
                               + motor_friction(fp, po_nom, n, i, w[X4 + i]))
    # command filters and compensators
    WN, ZETA = it[b + P.omega_n], it[b + P.zeta]
    for i in range(n):
        wn = fp[WN + i]
        c = 2.0 * fp[ZETA + i] * wn
        w2 = wn * wn
        dx[X2C + i] = x[DX2C + i]
        dx[DX2C + i] = -c * x[DX2C + i] - w2 * (x[X2C + i] - y[A1 + i])
        dx[X3C + i] = x[DX3C + i]
        dx[DX3C + i] = -c * x[DX3C + i] - w2 * (x[X3C + i] - y[A2 + i])
        dx[X4C + i] = x[DX4C + i]
        dx[DX4C + i] = -c * x[DX4C + i] - w2 * (x[X4C + i] - y[A3 + i])
        dx[XI1 + i] = -fp[K1 + i] * x[XI1 + i] + (x[X2C + i] - y[A1 + i]) + x[XI2 + i]
        dx[XI3 + i] = -fp[K3 + i] * x[XI3 + i] + (x[X4C + i] - y[A3 + i])
        # K (x3c - a2 + xi3), then D^-1 of it below
        w[ot + i] = fp[po_nom + P_K * n + i] * (x[X3C + i] - y[A2 + i] + x[XI3 + i])
    solve_small(w, oM, w, ot, n, w, os_, w, oA)
    for i in range(n):
        dx[XI2 + i] = -fp[K2 + i] * x[XI2 + i] + w[os_ + i]


@jit
def update(t, x, dx, y, w, it, fp, b):
    """Nothing: the state derivatives are set by output."""
    return
