"""Plant + controller interconnection: one right-hand side for every kind."""

from __future__ import annotations

import numpy as np

from fjrun._jit import jit
from fjrun.kernels.dsc import dsc
from fjrun.kernels.layout import (
    CTRL_DSC,
    CTRL_PROPOSED,
    IP_CTRL,
    IP_N,
    IP_NY,
    IP_PLANT,
    IP_READING,
    IP_SAT,
    SIG_DIST_LINK,
    SIG_DIST_MOTOR,
    SIG_REF,
    SIG_TORQUE,
    Y_COMMON,
    Y_DQREF,
    Y_E,
    Y_QREF,
    Y_TAU,
    Y_TAUCMD,
    Y_TDL,
    Y_TDR,
)
from fjrun.kernels.plant import plant_deriv, saturate
from fjrun.kernels.proposed import proposed
from fjrun.kernels.signals import eval_signal


@jit
def closed_loop(t, x, dx, y, ip, pn, pa, cp, sig, cl, cr):
    """dx = f(t, x); y = every named signal at (t, x). Pure: x is not modified."""
    n = ip[IP_N]
    ctrl = ip[IP_CTRL]
    q_l = x[0:n]
    dq_l = x[n : 2 * n]
    q_r = x[2 * n : 3 * n]
    dq_r = x[3 * n : 4 * n]
    xc = x[4 * n :]
    dxc = dx[4 * n :]
    yc = y[Y_COMMON * n :]

    qd = np.empty(n)
    dqd = np.empty(n)
    ddqd = np.empty(n)
    eval_signal(sig, SIG_REF, t, 0, n, qd)
    eval_signal(sig, SIG_REF, t, 1, n, dqd)
    tau_cmd = np.empty(n)
    tau = np.empty(n)
    if ctrl == CTRL_DSC:
        dsc(t, q_l, dq_l, q_r, dq_r, qd, dqd, xc, dxc, yc, tau_cmd, tau, ip, pn, cp)
    elif ctrl == CTRL_PROPOSED:
        eval_signal(sig, SIG_REF, t, 2, n, ddqd)
        # measurement: positions only (Assumption 2); velocities only for the
        # 'true' reading, NaN otherwise so that any use would show
        if ip[IP_READING] != 0:
            v_l = dq_l
            v_r = dq_r
        else:
            v_l = np.full(n, np.nan)
            v_r = np.full(n, np.nan)
        proposed(t, q_l, v_l, q_r, v_r, qd, dqd, ddqd, xc, dxc, yc, tau_cmd, tau, ip, pn, cp, cl, cr)
    else:
        eval_signal(sig, SIG_TORQUE, t, 0, n, tau_cmd)
        saturate(pn, ip[IP_SAT] != 0, tau_cmd, tau)

    tdl = np.empty(n)
    tdr = np.empty(n)
    eval_signal(sig, SIG_DIST_LINK, t, 0, n, tdl)
    eval_signal(sig, SIG_DIST_MOTOR, t, 0, n, tdr)
    plant_deriv(ip[IP_PLANT], pa, q_l, dq_l, q_r, dq_r, tau, tdl, tdr, dx)

    y[Y_QREF * n : (Y_QREF + 1) * n] = qd
    y[Y_DQREF * n : (Y_DQREF + 1) * n] = dqd
    y[Y_TAU * n : (Y_TAU + 1) * n] = tau
    y[Y_TAUCMD * n : (Y_TAUCMD + 1) * n] = tau_cmd
    y[Y_E * n : (Y_E + 1) * n] = q_l - qd
    y[Y_TDL * n : (Y_TDL + 1) * n] = tdl
    y[Y_TDR * n : (Y_TDR + 1) * n] = tdr


@jit
def rhs(t, x, ip, pn, pa, cp, sig, cl, cr):
    """dx/dt as a fresh array (for scipy's solve_ivp)."""
    dx = np.empty(x.shape[0])
    y = np.empty(ip[IP_NY])
    closed_loop(t, x, dx, y, ip, pn, pa, cp, sig, cl, cr)
    return dx


@jit
def signals_on_grid(T, X, ip, pn, pa, cp, sig, cl, cr):
    """Every named signal at each stored state: Y[k] = y(T[k], X[k])."""
    Y = np.empty((T.shape[0], ip[IP_NY]))
    dx = np.empty(X.shape[1])
    for k in range(T.shape[0]):
        closed_loop(T[k], X[k], dx, Y[k], ip, pn, pa, cp, sig, cl, cr)
    return Y
