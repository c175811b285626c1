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
from fjrun.blocks.layout import (
    B_EXTRA,
    B_PO,
    B_WO,
    B_XO,
    B_YO,
    IT_N,
    IT_PLANT,
    IT_WMEAS,
    P_J,
    P_K,
    Y_DQREF,
    Y_QREF,
    Y_TAUCMD,
)
from fjrun.blocks.linalg import matvec, solve_small
from fjrun.blocks.plants.dispatch import EX_KIND_WORK, mass_and_bias, motor_friction, plant_model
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

K1, K2, K3, K4, WN, ZETA = range(6)
GAINS = ("k1", "k2", "k3", "k4", "omega_n", "zeta")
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
        work=2 * n * n + 6 * n,
    )


@jit
def output(t, x, dx, y, w, it, fp, b):
    """Virtual controls, compensated errors, y[tau_cmd] and every state derivative."""
    n = it[IT_N]
    pb = it[IT_PLANT]
    model = plant_model(it)
    pn = it[pb + B_PO]
    okw = it[pb + B_EXTRA + EX_KIND_WORK]
    po = it[b + B_PO]
    om = it[IT_WMEAS]
    X1, X2, X3, X4 = om, om + n, om + 2 * n, om + 3 * n
    xo = it[b + B_XO]
    X2C, DX2C, X3C, DX3C, X4C, DX4C = xo, xo + n, xo + 2 * n, xo + 3 * n, xo + 4 * n, xo + 5 * n
    XI1, XI2, XI3 = xo + 6 * n, xo + 7 * n, xo + 8 * n
    yo = it[b + B_YO]
    A1, A2, A3 = yo, yo + n, yo + 2 * n
    V1, V2, V3, V4 = yo + 3 * n, yo + 4 * n, yo + 5 * n, yo + 6 * n
    QD, DQD = Y_QREF * n, Y_DQREF * n
    ow = it[b + B_WO]
    oM, oA = ow, ow + n * n  # D(x1) and solve scratch (n^2 + n)
    ot, ov, oc, og = ow + 2 * n * n + n, ow + 2 * n * n + 2 * n, ow + 2 * n * n + 3 * n, \
        ow + 2 * n * n + 4 * n
    os_ = ow + 2 * n * n + 5 * n
    for i in range(n):
        zt1 = w[X1 + i] - y[QD + i]
        y[A1 + i] = -fp[po + K1 * n + i] * zt1 + y[DQD + i]
        y[V1 + i] = zt1 - x[XI1 + i]
        zt2 = w[X2 + i] - x[X2C + i]
        y[V2 + i] = zt2 - x[XI2 + i]
        w[ot + i] = x[DX2C + i] - fp[po + K2 * n + i] * zt2 - y[V1 + i]
    mass_and_bias(model, fp, pn, w, X1, w, X2, n, w, oM, w, oc, w, og, w, okw)
    matvec(w, oM, w, ot, n, w, ov)
    solve_small(w, oM, y, V2, n, w, os_, w, oA)  # D^-1 v2
    for i in range(n):
        K = fp[pn + P_K * n + i]
        y[A2 + i] = w[X1 + i] + (w[oc + i] + w[og + i] + w[ov + i]) / K
        zt3 = w[X3 + i] - x[X3C + i]
        y[V3 + i] = zt3 - x[XI3 + i]
        y[A3 + i] = -fp[po + K3 * n + i] * zt3 + x[DX3C + i] - K * w[os_ + i]
        zt4 = w[X4 + i] - x[X4C + i]
        y[V4 + i] = zt4
        y[Y_TAUCMD * n + i] = (fp[pn + P_J * n + i] * (x[DX4C + i] - fp[po + K4 * n + i] * zt4
                                                         - y[V3 + i])
                               - K * (w[X1 + i] - w[X3 + i])
                               + motor_friction(fp, pn, n, i, w[X4 + i]))
    # command filters and compensators
    for i in range(n):
        wn = fp[po + WN * n + i]
        c = 2.0 * fp[po + ZETA * n + i] * wn
        w2 = wn * wn
        dx[X2C + i] = x[DX2C + i]
        dx[DX2C + i] = -c * x[DX2C + i] - w2 * (x[X2C + i] - y[A1 + i])
        dx[X3C + i] = x[DX3C + i]
        dx[DX3C + i] = -c * x[DX3C + i] - w2 * (x[X3C + i] - y[A2 + i])
        dx[X4C + i] = x[DX4C + i]
        dx[DX4C + i] = -c * x[DX4C + i] - w2 * (x[X4C + i] - y[A3 + i])
        dx[XI1 + i] = -fp[po + K1 * n + i] * x[XI1 + i] + (x[X2C + i] - y[A1 + i]) + x[XI2 + i]
        dx[XI3 + i] = -fp[po + K3 * n + i] * x[XI3 + i] + (x[X4C + i] - y[A3 + i])
        # K (x3c - a2 + xi3), then D^-1 of it below
        w[ot + i] = fp[pn + P_K * n + i] * (x[X3C + i] - y[A2 + i] + x[XI3 + i])
    solve_small(w, oM, w, ot, n, w, os_, w, oA)
    for i in range(n):
        dx[XI2 + i] = -fp[po + K2 * n + i] * x[XI2 + i] + w[os_ + i]


@jit
def update(t, x, dx, y, w, it, fp, b):
    """Nothing: the state derivatives are set by output."""
    return
