"""Plant + controller interconnection: one right-hand side for every kind."""

from __future__ import annotations

import numpy as np

from fjrun._jit import jit
from fjrun.kernels.borrow import borrow
from fjrun.kernels.dsc import dsc
from fjrun.kernels.layout import (
    CTRL_DSC,
    CTRL_PROPOSED,
    IP_CTRL,
    IP_N,
    IP_NL,
    IP_NR,
    IP_NY,
    IP_PLANT,
    IP_READING,
    IP_SAMPLED,
    IP_SAT,
    SIG_DIST_LINK,
    SIG_DIST_MOTOR,
    SIG_REF,
    SIG_TORQUE,
    Y_DQREF,
    Y_E,
    Y_QREF,
    Y_TAU,
    Y_TAUCMD,
    Y_TDL,
    Y_TDR,
)
from fjrun.kernels.plant import plant_deriv, saturate
from fjrun.kernels.proposed import proposed_ws
from fjrun.kernels.signals import eval_signal, eval_signal_d2
from fjrun.kernels.smooth import apply_smooth_start


@jit
def workspace_size(ip):
    """Scratch floats closed_loop needs (allocate once per run, pass to every call)."""
    n = ip[IP_N]
    ctrl = 2 * n * n + 18 * n + ip[IP_NL] + ip[IP_NR]  # proposed.work_size >= dsc.work_size
    plant = 2 * n * n + 5 * n
    base = 3 * n + max(ctrl, plant)
    if ip[IP_SAMPLED] != 0:  # the held values of kernels.sampled (HOLD_ROWS n + 1)
        return base + 7 * n + 1
    return base


@jit
def closed_loop(t, x, dx, y, w, ip, pn, pa, cp, sig, cl, cr):
    """dx = f(t, x); y = every named signal at (t, x). Pure: x is not modified.

    w is scratch of workspace_size(ip) floats: w[0:n] = ddq_ld, w[n:3n] = the
    velocities the controller sees, w[3n:] controller and plant scratch. The
    hot path of every integrator: offsets instead of array views (each numba
    view costs tens of ns), nothing allocated.
    """
    n = ip[IP_N]
    ctrl = ip[IP_CTRL]
    # common signals are computed straight into their slots of y
    # reference q_ld, dq_ld into y, ddq_ld into w[0:n]
    eval_signal_d2(sig, SIG_REF, t, n, y, Y_QREF * n, y, Y_DQREF * n, w, 0)
    apply_smooth_start(sig, t, n, y, Y_QREF * n, y, Y_DQREF * n, w, 0)
    if ctrl == CTRL_DSC:
        dsc(t, x, dx, y, w, 3 * n, ip, pn, cp)
    elif ctrl == CTRL_PROPOSED:
        # measurement: positions only (Assumption 2); velocities only for the
        # 'true' reading, NaN otherwise so that any use would show
        true_reading = ip[IP_READING] != 0
        for i in range(n):
            w[n + i] = x[n + i] if true_reading else np.nan
            w[2 * n + i] = x[3 * n + i] if true_reading else np.nan
        proposed_ws(t, x, dx, y, w, ip, pn, cp, cl, cr)
    else:
        eval_signal(sig, SIG_TORQUE, t, 0, n, y, Y_TAUCMD * n)
        saturate(pn, ip[IP_SAT] != 0, y, Y_TAUCMD * n, y, Y_TAU * n, n)

    eval_signal(sig, SIG_DIST_LINK, t, 0, n, y, Y_TDL * n)
    eval_signal(sig, SIG_DIST_MOTOR, t, 0, n, y, Y_TDR * n)
    plant_deriv(ip[IP_PLANT], pa, x, y, dx, w, 3 * n, n)
    for i in range(n):
        y[Y_E * n + i] = x[i] - y[Y_QREF * n + i]


@jit
def rhs(t, x, ip, pn, pa, cp, sig, cl, cr):
    """dx/dt as a fresh array (for scipy's solve_ivp; x must be C-contiguous)."""
    dx = np.empty(x.shape[0])
    y = np.empty(ip[IP_NY])
    w = np.empty(workspace_size(ip))
    closed_loop(t, x, dx, y, w, ip, pn, pa, cp, sig, cl, cr)
    return dx


@jit
def signals_on_grid(T, X, ip, pn, pa, cp, sig, cl, cr):
    """Every named signal at each stored state: Y[k] = y(T[k], X[k])."""
    Y = np.empty((T.shape[0], ip[IP_NY]))
    dx = np.empty(X.shape[1])
    w = np.empty(workspace_size(ip))
    _signals(T, X, Y, dx, w, ip, pn, pa, cp, sig, cl, cr)
    return Y


@jit
def _signals(T, X, Y, dx, w, ip, pn, pa, cp, sig, cl, cr):
    # borrowed views (no reference counting per call); the owners live in the caller
    X, Y, dx, w = borrow(X), borrow(Y), borrow(dx), borrow(w)
    ip, pn, pa, cp, sig, cl, cr = (borrow(ip), borrow(pn), borrow(pa), borrow(cp), borrow(sig),
                                   borrow(cl), borrow(cr))
    for k in range(T.shape[0]):
        closed_loop(T[k], X[k], dx, Y[k], w, ip, pn, pa, cp, sig, cl, cr)
