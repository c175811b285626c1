"""Compiled integrators that never return to Python between steps.

``dopri5``: Dormand & Prince (1980), "A family of embedded Runge-Kutta
formulae", J. Comput. Appl. Math. 6(1), 19-26: 5th-order solution, 4th-order
error estimate, FSAL, standard step-size control (Hairer, Norsett & Wanner,
Solving ODEs I, II.4). Steps are cut to land on every output time, so the
stored states are true solver states, not interpolants.

``rk4``: classical fixed-step Runge-Kutta, ``substeps`` steps per output interval.

Status codes: 0 ok, 1 non-finite state, 2 state beyond the bound, 3 step size
underflow, 4 too many steps.
"""

from __future__ import annotations

import math

import numpy as np

from fjrun._jit import jit
from fjrun.kernels.closed_loop import closed_loop
from fjrun.kernels.layout import IP_NY

OK, NONFINITE, BOUND, STEP_UNDERFLOW, MAX_STEPS = 0, 1, 2, 3, 4
STATUS_TEXT = {
    NONFINITE: "non-finite state (the closed loop diverged)",
    BOUND: "a state exceeded sim.max_abs_state (the closed loop diverged)",
    STEP_UNDERFLOW: "step size underflow (the problem is too stiff or singular here)",
    MAX_STEPS: "too many steps",
}

# Dormand-Prince 5(4) tableau
C2, C3, C4, C5 = 1 / 5, 3 / 10, 4 / 5, 8 / 9
A21 = 1 / 5
A31, A32 = 3 / 40, 9 / 40
A41, A42, A43 = 44 / 45, -56 / 15, 32 / 9
A51, A52, A53, A54 = 19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729
A61, A62, A63, A64, A65 = 9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656
B1, B3, B4, B5, B6 = 35 / 384, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84
# error coefficients: b - b*, b* the 4th-order weights
E1 = 71 / 57600
E3 = -71 / 16695
E4 = 71 / 1920
E5 = -17253 / 339200
E6 = 22 / 525
E7 = -1 / 40


@jit
def _check(x, bound):
    for i in range(x.shape[0]):
        v = x[i]
        if not math.isfinite(v):
            return NONFINITE
        if abs(v) > bound:
            return BOUND
    return OK


@jit
def dopri5(x0, T, rtol, atol, max_step, bound, max_steps, ip, pn, pa, cp, sig, cl, cr):
    """Integrate from T[0] with x(T[0]) = x0; returns (X, status, t_fail, stats)."""
    nx = x0.shape[0]
    nt = T.shape[0]
    X = np.full((nt, nx), np.nan)
    X[0] = x0
    y = np.empty(ip[IP_NY])
    k1 = np.empty(nx)
    k2 = np.empty(nx)
    k3 = np.empty(nx)
    k4 = np.empty(nx)
    k5 = np.empty(nx)
    k6 = np.empty(nx)
    k7 = np.empty(nx)
    xs = np.empty(nx)
    xn = np.empty(nx)
    x = x0.copy()
    t = T[0]
    closed_loop(t, x, k1, y, ip, pn, pa, cp, sig, cl, cr)
    nfev = 1
    naccept = 0
    nreject = 0
    # initial step (Hairer's heuristic, simplified)
    d0 = 0.0
    d1 = 0.0
    for i in range(nx):
        sc = atol + rtol * abs(x[i])
        d0 += (x[i] / sc) ** 2
        d1 += (k1[i] / sc) ** 2
    d0 = math.sqrt(d0 / nx)
    d1 = math.sqrt(d1 / nx)
    h = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
    h = min(h, max_step)
    status = OK
    k = 1
    while k < nt:
        t_target = T[k]
        while t < t_target:
            if naccept + nreject >= max_steps:
                return X, MAX_STEPS, t, np.array([nfev, naccept, nreject])
            hs = min(h, max_step)
            last = False
            if t + hs >= t_target - 1e-12 * abs(t_target):
                hs = t_target - t
                last = True
            if hs < 1e-14 * max(1.0, abs(t)):
                return X, STEP_UNDERFLOW, t, np.array([nfev, naccept, nreject])
            for i in range(nx):
                xs[i] = x[i] + hs * A21 * k1[i]
            closed_loop(t + C2 * hs, xs, k2, y, ip, pn, pa, cp, sig, cl, cr)
            for i in range(nx):
                xs[i] = x[i] + hs * (A31 * k1[i] + A32 * k2[i])
            closed_loop(t + C3 * hs, xs, k3, y, ip, pn, pa, cp, sig, cl, cr)
            for i in range(nx):
                xs[i] = x[i] + hs * (A41 * k1[i] + A42 * k2[i] + A43 * k3[i])
            closed_loop(t + C4 * hs, xs, k4, y, ip, pn, pa, cp, sig, cl, cr)
            for i in range(nx):
                xs[i] = x[i] + hs * (A51 * k1[i] + A52 * k2[i] + A53 * k3[i] + A54 * k4[i])
            closed_loop(t + C5 * hs, xs, k5, y, ip, pn, pa, cp, sig, cl, cr)
            for i in range(nx):
                xs[i] = x[i] + hs * (
                    A61 * k1[i] + A62 * k2[i] + A63 * k3[i] + A64 * k4[i] + A65 * k5[i]
                )
            closed_loop(t + hs, xs, k6, y, ip, pn, pa, cp, sig, cl, cr)
            for i in range(nx):
                xn[i] = x[i] + hs * (
                    B1 * k1[i] + B3 * k3[i] + B4 * k4[i] + B5 * k5[i] + B6 * k6[i]
                )
            t_new = t_target if last else t + hs
            closed_loop(t_new, xn, k7, y, ip, pn, pa, cp, sig, cl, cr)
            nfev += 6
            err = 0.0
            for i in range(nx):
                e = hs * (
                    E1 * k1[i] + E3 * k3[i] + E4 * k4[i] + E5 * k5[i] + E6 * k6[i] + E7 * k7[i]
                )
                sc = atol + rtol * max(abs(x[i]), abs(xn[i]))
                err += (e / sc) ** 2
            err = math.sqrt(err / nx)
            if not math.isfinite(err):
                err = 1e10
            if err <= 1.0:
                naccept += 1
                t = t_new
                for i in range(nx):
                    x[i] = xn[i]
                    k1[i] = k7[i]
                status = _check(x, bound)
                if status != OK:
                    return X, status, t, np.array([nfev, naccept, nreject])
                fac = 0.9 * err ** -0.2 if err > 0.0 else 5.0
                hn = hs * min(5.0, max(0.2, fac))
                # a step shortened to land on an output time does not shrink h
                h = max(h, hn) if last else hn
            else:
                nreject += 1
                h = hs * max(0.2, 0.9 * err**-0.2)
        X[k] = x
        k += 1
    return X, status, t, np.array([nfev, naccept, nreject])


@jit
def rk4(x0, T, substeps, bound, ip, pn, pa, cp, sig, cl, cr):
    """Classical RK4, ``substeps`` equal steps per output interval."""
    nx = x0.shape[0]
    nt = T.shape[0]
    X = np.full((nt, nx), np.nan)
    X[0] = x0
    y = np.empty(ip[IP_NY])
    k1 = np.empty(nx)
    k2 = np.empty(nx)
    k3 = np.empty(nx)
    k4 = np.empty(nx)
    xs = np.empty(nx)
    x = x0.copy()
    nfev = 0
    for k in range(1, nt):
        t0 = T[k - 1]
        h = (T[k] - t0) / substeps
        for s in range(substeps):
            t = t0 + s * h
            closed_loop(t, x, k1, y, ip, pn, pa, cp, sig, cl, cr)
            for i in range(nx):
                xs[i] = x[i] + 0.5 * h * k1[i]
            closed_loop(t + 0.5 * h, xs, k2, y, ip, pn, pa, cp, sig, cl, cr)
            for i in range(nx):
                xs[i] = x[i] + 0.5 * h * k2[i]
            closed_loop(t + 0.5 * h, xs, k3, y, ip, pn, pa, cp, sig, cl, cr)
            for i in range(nx):
                xs[i] = x[i] + h * k3[i]
            closed_loop(t + h, xs, k4, y, ip, pn, pa, cp, sig, cl, cr)
            for i in range(nx):
                x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
            nfev += 4
        status = _check(x, bound)
        if status != OK:
            return X, status, T[k], np.array([nfev, (k - 1) * substeps, 0])
        X[k] = x
    return X, OK, T[nt - 1], np.array([nfev, (nt - 1) * substeps, 0])
