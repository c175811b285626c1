"""Sampled-data control: the controller runs at discrete sample instants.

Semantics (documented for users in fjrun.spec.Implementation and
docs/implementation.md; ``tests/sampled_reference.py`` is an independent NumPy
copy of the discrete part):

At every sample instant t_k = k / rate_hz, in this order:

1. ``euler``: the controller states take the value of the forward-Euler step
   computed at the previous sample, xc_k = xc_{k-1} + h f(...)_{k-1};
   ``exact``: they hold the solver's solution, integrated with the plant.
2. measurement: q_meas = Q(q + noise_k), Q rounding to the nearest multiple of
   2 pi / counts (half away from zero); velocities the backward difference of
   the measured positions (0 at k = 0) or the true velocities (``sampled``).
3. the controller is evaluated at (t_k, measurement, xc_k): tau_cmd_k, and its
   own torque u_k = sat(tau_cmd_k) (the limit it knows, plant.tau_max).
   ``euler``: the next controller state xc_k + h f_k (f_k with u_k) is kept.
4. delay line: v_k = u_{k-d} (initial_torque for k < d).
5. rate limiter and saturation: tau_k = sat(tau_{k-1} + clip(v_k - tau_{k-1},
   +-R h)), tau_{-1} = initial_torque (R = inf without a limit).
6. tau_k is applied (held) until t_{k+1}; ``exact``: the controller's own equations
   see every input held over the interval: the measurement, the reference (at t_k)
   and its own torque u_k (a reference running on while the measurement is held
   would feed the filters a sawtooth whose phase at the sample biases them).

Between samples the solver integrates the plant (``euler``: the controller
states are constant, their derivatives 0) or plant and controller (``exact``),
and every integration restarts at each sample instant: the held inputs jump
there, so no step crosses one and FSAL data are recomputed after it.

Held values live in the workspace w at ip[IP_WHOLD] (HOLD_* offsets times n, then t_k);
the driver owns a copy of x (xm) that the controller reads, with the measured
plant states in place of the true ones.
"""

from __future__ import annotations

import math

import numpy as np

from fjrun._jit import jit
from fjrun.kernels.borrow import borrow
from fjrun.kernels.closed_loop import workspace_size
from fjrun.kernels.dsc import dsc
from fjrun.kernels.layout import (
    CTRL_DSC,
    CTRL_PROPOSED,
    IP_CTRL,
    IP_N,
    IP_NX,
    IP_NY,
    IP_PLANT,
    IP_READING,
    IP_SAMPLED,
    IP_SAT,
    IP_WHOLD,
    P_TAUMAX,
    SAMPLED_EULER,
    SAMPLED_EXACT,
    SIG_DIST_LINK,
    SIG_DIST_MOTOR,
    SIG_REF,
    Y_DQREF,
    Y_E,
    Y_QREF,
    Y_TAU,
    Y_TAUCMD,
    Y_TDL,
    Y_TDR,
)
from fjrun.kernels.plant import plant_deriv
from fjrun.kernels.proposed import proposed_ws
from fjrun.kernels.signals import eval_signal, eval_signal_d2
from fjrun.kernels.smooth import apply_smooth_start

# held values at w[ip[IP_WHOLD] + HOLD_* n]: measurement (q_l, dq_l, q_r, dq_r), the
# controller's own torque u, the applied torque tau, the command tau_cmd
HOLD_MEAS, HOLD_U, HOLD_TAU, HOLD_CMD = 0, 4, 5, 6
HOLD_ROWS = 7  # then the time of the sample in the record of the output grid

# sampled parameters sp (floats)
SP_H, SP_RATE, SP_DL, SP_DM, SP_SLEW, SP_TAU0, SP_VEL, SP_DELAY, SP_NOISE = range(9)
SP_SIZE = 9
VEL_DIFFERENCE, VEL_SAMPLED = 0, 1

OK, NONFINITE, BOUND, STEP_UNDERFLOW, MAX_STEPS = 0, 1, 2, 3, 4


def hold_size(n: int) -> int:
    """Workspace floats of the held values: HOLD_ROWS n, then the sample time t_k."""
    return HOLD_ROWS * n + 1


@jit
def quantise(v, delta):
    """delta * round(v / delta), ties away from zero (Simulink's Quantizer); delta 0: v."""
    if delta <= 0.0:
        return v
    r = v / delta
    return delta * (math.floor(r + 0.5) if r >= 0.0 else -math.floor(-r + 0.5))


@jit
def controller_eval(t, xm, dx, y, w, ip, pn, cp, sig, cl, cr):
    """Reference at t, then the controller on xm (measured plant states, controller
    states): its derivatives into dx[4n:], its signals and tau_cmd, tau into y."""
    n = ip[IP_N]
    eval_signal_d2(sig, SIG_REF, t, n, y, Y_QREF * n, y, Y_DQREF * n, w, 0)
    apply_smooth_start(sig, t, n, y, Y_QREF * n, y, Y_DQREF * n, w, 0)
    if ip[IP_CTRL] == CTRL_DSC:
        dsc(t, xm, dx, y, w, 3 * n, ip, pn, cp)
    elif ip[IP_CTRL] == CTRL_PROPOSED:
        true_reading = ip[IP_READING] != 0
        for i in range(n):
            w[n + i] = xm[n + i] if true_reading else np.nan
            w[2 * n + i] = xm[3 * n + i] if true_reading else np.nan
        proposed_ws(t, xm, dx, y, w, ip, pn, cp, cl, cr)


@jit
def sampled_loop(t, x, dx, y, w, xm, ip, pn, pa, cp, sig, cl, cr):
    """dx = f(t, x) between two samples: the plant under the held torque, and in the
    ``exact`` discretisation the controller on the held measurement."""
    n = ip[IP_N]
    nx = ip[IP_NX]
    wh = ip[IP_WHOLD]
    if ip[IP_SAMPLED] == SAMPLED_EXACT:
        for i in range(4 * n):
            xm[i] = w[wh + HOLD_MEAS * n + i]
        for i in range(4 * n, nx):
            xm[i] = x[i]
        # every controller input held: the reference too, sampled at t_k
        controller_eval(w[wh + HOLD_ROWS * n], xm, dx, y, w, ip, pn, cp, sig, cl, cr)
    else:
        for i in range(4 * n, nx):
            dx[i] = 0.0
    for i in range(n):
        y[Y_TAU * n + i] = w[wh + HOLD_TAU * n + i]
    eval_signal(sig, SIG_DIST_LINK, t, 0, n, y, Y_TDL * n)
    eval_signal(sig, SIG_DIST_MOTOR, t, 0, n, y, Y_TDR * n)
    plant_deriv(ip[IP_PLANT], pa, x, y, dx, w, 3 * n, n)


@jit
def sample_update(k, t, x, dx, y, w, xm, mem, sp, noise, ip, pn, cp, sig, cl, cr):
    """Steps 1-6 of the module docstring at sample k (time t); x is updated in place
    (euler controller step), the held values in w. mem holds the discrete states:
    [pending xc (nc) | previous measured positions (2n) | previous tau (n) |
    delay line of u ((d + 1) n)]."""
    n = ip[IP_N]
    nx = ip[IP_NX]
    nc = nx - 4 * n
    wh = ip[IP_WHOLD]
    euler = ip[IP_SAMPLED] == SAMPLED_EULER
    MP = nc  # previous measured q_l, q_r
    MT = nc + 2 * n  # previous applied torque
    MQ = nc + 3 * n  # delay line
    d = int(sp[SP_DELAY])
    if euler and k > 0:
        for i in range(nc):
            x[4 * n + i] = mem[i]
    # 2. measurement
    for i in range(n):
        ql = x[i]
        qr = x[2 * n + i]
        if sp[SP_NOISE] != 0.0:
            ql += noise[k, 0, i]
            qr += noise[k, 1, i]
        ql = quantise(ql, sp[SP_DL])
        qr = quantise(qr, sp[SP_DM])
        if int(sp[SP_VEL]) == VEL_SAMPLED:
            dql = x[n + i]
            dqr = x[3 * n + i]
        elif k == 0:
            dql = 0.0
            dqr = 0.0
        else:
            dql = (ql - mem[MP + i]) * sp[SP_RATE]
            dqr = (qr - mem[MP + n + i]) * sp[SP_RATE]
        mem[MP + i] = ql
        mem[MP + n + i] = qr
        w[wh + HOLD_MEAS * n + i] = ql
        w[wh + HOLD_MEAS * n + n + i] = dql
        w[wh + HOLD_MEAS * n + 2 * n + i] = qr
        w[wh + HOLD_MEAS * n + 3 * n + i] = dqr
        xm[i] = ql
        xm[n + i] = dql
        xm[2 * n + i] = qr
        xm[3 * n + i] = dqr
    for i in range(4 * n, nx):
        xm[i] = x[i]
    # 3. the controller; in euler its derivatives (with its fresh u_k) give the next state
    controller_eval(t, xm, dx, y, w, ip, pn, cp, sig, cl, cr)
    if euler:
        for i in range(nc):
            mem[i] = x[4 * n + i] + sp[SP_H] * dx[4 * n + i]
    sat = ip[IP_SAT] != 0
    step = sp[SP_SLEW] * sp[SP_H]
    for i in range(n):
        cmd = y[Y_TAUCMD * n + i]
        u = cmd
        if sat:
            lim = pn[P_TAUMAX, i]
            u = min(max(u, -lim), lim)
        # 4. delay line (ring of d + 1 slots)
        mem[MQ + (k % (d + 1)) * n + i] = u
        v = mem[MQ + ((k - d) % (d + 1)) * n + i] if k >= d else sp[SP_TAU0]
        # 5. rate limiter, saturation
        prev = mem[MT + i] if k > 0 else sp[SP_TAU0]
        tau = prev + min(max(v - prev, -step), step)
        if sat:
            lim = pn[P_TAUMAX, i]
            tau = min(max(tau, -lim), lim)
        mem[MT + i] = tau
        w[wh + HOLD_U * n + i] = u
        w[wh + HOLD_TAU * n + i] = tau
        w[wh + HOLD_CMD * n + i] = cmd
    w[wh + HOLD_ROWS * n] = t


def mem_size(n: int, nx: int, delay: int) -> int:
    return (nx - 4 * n) + 3 * n + (delay + 1) * n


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
def _record(X, H, j, x, w, wh, n):
    for i in range(x.shape[0]):
        X[j, i] = x[i]
    for i in range(HOLD_ROWS * n + 1):
        H[j, i] = w[wh + i]


# Dormand-Prince 5(4), as in integrate.py
C2, C3, C4, C5 = 1 / 5, 3 / 10, 4 / 5, 8 / 9
A21 = 1 / 5
A31, A32 = 3 / 40, 9 / 40
A41, A42, A43 = 44 / 45, -56 / 15, 32 / 9
A51, A52, A53, A54 = 19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729
A61, A62, A63, A64, A65 = 9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656
B1, B3, B4, B5, B6 = 35 / 384, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84
E1, E3, E4, E5, E6, E7 = 71 / 57600, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525, -1 / 40


def sampled_run(method, x0, T, rtol, atol, max_step, substeps, bound, max_steps, sp, noise,
                mem, ip, pn, pa, cp, sig, cl, cr):
    """Integrate the sampled-data loop over the output grid T (T[0] = 0, the first
    sample). Returns (X, H, status, t_fail, stats): X the states, H the held values
    (HOLD_ROWS n, then the time of the sample they come from) at each output time."""
    nx = x0.shape[0]
    n = int(ip[IP_N])
    X = np.full((T.shape[0], nx), np.nan)
    H = np.full((T.shape[0], HOLD_ROWS * n + 1), np.nan)
    buf = np.empty(int(ip[IP_NY]) + int(workspace_size(ip)) + 12 * nx)
    status, t_fail, stats = _sampled(
        0 if method == "dopri5" else 1, X, H, buf, mem, x0, T, rtol, atol, max_step, substeps,
        bound, max_steps, sp, noise, ip, pn, pa, cp, sig, cl, cr)
    return X, H, status, t_fail, stats


@jit
def _sampled(meth, X, H, buf, mem, x0, T, rtol, atol, max_step, substeps, bound, max_steps, sp,
             noise, ip, pn, pa, cp, sig, cl, cr):
    nx = x0.shape[0]
    nt = T.shape[0]
    n = ip[IP_N]
    ny = ip[IP_NY]
    nw = workspace_size(ip)
    wh = ip[IP_WHOLD]
    y = borrow(buf[0:ny])
    w = borrow(buf[ny : ny + nw])
    o = ny + nw
    k1 = borrow(buf[o : o + nx])
    k2 = borrow(buf[o + nx : o + 2 * nx])
    k3 = borrow(buf[o + 2 * nx : o + 3 * nx])
    k4 = borrow(buf[o + 3 * nx : o + 4 * nx])
    k5 = borrow(buf[o + 4 * nx : o + 5 * nx])
    k6 = borrow(buf[o + 5 * nx : o + 6 * nx])
    k7 = borrow(buf[o + 6 * nx : o + 7 * nx])
    xs = borrow(buf[o + 7 * nx : o + 8 * nx])
    xn = borrow(buf[o + 8 * nx : o + 9 * nx])
    x = borrow(buf[o + 9 * nx : o + 10 * nx])
    xm = borrow(buf[o + 10 * nx : o + 11 * nx])
    dxs = borrow(buf[o + 11 * nx : o + 12 * nx])
    for i in range(nx):
        x[i] = x0[i]
    for i in range(nw):
        w[i] = 0.0
    # borrowed (not reference-counted) arrays: the owners live in sampled_run
    ip, pn, pa, cp, sig, cl, cr = (borrow(ip), borrow(pn), borrow(pa), borrow(cp), borrow(sig),
                                   borrow(cl), borrow(cr))
    sp, noise, mem, T = borrow(sp), borrow(noise), borrow(mem), borrow(T)
    rate = sp[SP_RATE]
    t_end = T[nt - 1]
    tol = 1e-10 * max(1.0, t_end)
    nsamp = max(0, int(math.floor(t_end * rate)) - 2)  # as fjrun.build.sample_count
    while nsamp / rate < t_end - tol:
        nsamp += 1
    nfev = 0
    naccept = 0
    nreject = 0
    h = -1.0
    kout = 0
    t = T[0]
    for k in range(nsamp):
        tk = k / rate
        t = tk
        sample_update(k, tk, x, dxs, y, w, xm, mem, sp, noise, ip, pn, cp, sig, cl, cr)
        nfev += 1
        status = _check(x, bound)
        if status != OK:
            return status, tk, np.array([nfev, naccept, nreject])
        while kout < nt and T[kout] <= tk + tol:
            _record(X, H, kout, x, w, wh, n)
            kout += 1
        t_next = (k + 1) / rate if k + 1 < nsamp else t_end
        if abs(t_next - t_end) <= tol:
            t_next = t_end
        # integrate (tk, t_next], landing on every output time inside
        sampled_loop(t, x, k1, y, w, xm, ip, pn, pa, cp, sig, cl, cr)
        nfev += 1
        if h < 0.0:
            h = min(max_step, t_next - t)
        while t < t_next:
            if kout < nt and T[kout] < t_next - tol:
                target = T[kout]
                is_out = True
            else:
                target = t_next
                is_out = False
            while t < target:
                if naccept + nreject >= max_steps:
                    return MAX_STEPS, t, np.array([nfev, naccept, nreject])
                if meth == 1:
                    # rk4: equal steps of at most dt_out / substeps over [t, target]
                    hmax = max_step / substeps
                    m = int(math.ceil((target - t) / hmax - 1e-9))
                    m = max(m, 1)
                    hs = (target - t) / m
                    t0 = t
                    for s in range(m):
                        ts = t0 + s * hs
                        if s > 0:
                            sampled_loop(ts, x, k1, y, w, xm, ip, pn, pa, cp, sig, cl, cr)
                        for i in range(nx):
                            xs[i] = x[i] + 0.5 * hs * k1[i]
                        sampled_loop(ts + 0.5 * hs, xs, k2, y, w, xm, ip, pn, pa, cp, sig, cl, cr)
                        for i in range(nx):
                            xs[i] = x[i] + 0.5 * hs * k2[i]
                        sampled_loop(ts + 0.5 * hs, xs, k3, y, w, xm, ip, pn, pa, cp, sig, cl, cr)
                        for i in range(nx):
                            xs[i] = x[i] + hs * k3[i]
                        sampled_loop(ts + hs, xs, k4, y, w, xm, ip, pn, pa, cp, sig, cl, cr)
                        for i in range(nx):
                            x[i] += hs / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
                        nfev += 4 if s == 0 else 5
                        naccept += 1
                    t = target
                    sampled_loop(t, x, k1, y, w, xm, ip, pn, pa, cp, sig, cl, cr)
                    nfev += 1
                    status = _check(x, bound)
                    if status != OK:
                        return status, t, np.array([nfev, naccept, nreject])
                    continue
                hs = min(h, max_step)
                last = False
                if t + hs >= target - 1e-12 * abs(target):
                    hs = target - t
                    last = True
                if hs < 1e-14 * max(1.0, abs(t)):
                    return STEP_UNDERFLOW, t, np.array([nfev, naccept, nreject])
                for i in range(nx):
                    xs[i] = x[i] + hs * A21 * k1[i]
                sampled_loop(t + C2 * hs, xs, k2, y, w, xm, ip, pn, pa, cp, sig, cl, cr)
                for i in range(nx):
                    xs[i] = x[i] + hs * (A31 * k1[i] + A32 * k2[i])
                sampled_loop(t + C3 * hs, xs, k3, y, w, xm, ip, pn, pa, cp, sig, cl, cr)
                for i in range(nx):
                    xs[i] = x[i] + hs * (A41 * k1[i] + A42 * k2[i] + A43 * k3[i])
                sampled_loop(t + C4 * hs, xs, k4, y, w, xm, ip, pn, pa, cp, sig, cl, cr)
                for i in range(nx):
                    xs[i] = x[i] + hs * (A51 * k1[i] + A52 * k2[i] + A53 * k3[i] + A54 * k4[i])
                sampled_loop(t + C5 * hs, xs, k5, y, w, xm, ip, pn, pa, cp, sig, cl, cr)
                for i in range(nx):
                    xs[i] = x[i] + hs * (
                        A61 * k1[i] + A62 * k2[i] + A63 * k3[i] + A64 * k4[i] + A65 * k5[i])
                sampled_loop(t + hs, xs, k6, y, w, xm, ip, pn, pa, cp, sig, cl, cr)
                for i in range(nx):
                    xn[i] = x[i] + hs * (
                        B1 * k1[i] + B3 * k3[i] + B4 * k4[i] + B5 * k5[i] + B6 * k6[i])
                t_new = target if last else t + hs
                sampled_loop(t_new, xn, k7, y, w, xm, ip, pn, pa, cp, sig, cl, cr)
                nfev += 6
                err = 0.0
                for i in range(nx):
                    e = hs * (E1 * k1[i] + E3 * k3[i] + E4 * k4[i] + E5 * k5[i] + E6 * k6[i]
                              + E7 * k7[i])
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
                        return status, t, np.array([nfev, naccept, nreject])
                    fac = 0.9 * err ** -0.2 if err > 0.0 else 5.0
                    hn = hs * min(5.0, max(0.2, fac))
                    h = max(h, hn) if last else hn
                else:
                    nreject += 1
                    h = hs * max(0.2, 0.9 * err**-0.2)
            if is_out:
                _record(X, H, kout, x, w, wh, n)
                kout += 1
    while kout < nt:  # t_end itself (not a sample instant)
        _record(X, H, kout, x, w, wh, n)
        kout += 1
    return OK, t, np.array([nfev, naccept, nreject])


@jit
def sampled_signals(T, X, H, ip, pn, pa, cp, sig, cl, cr):
    """Every named signal on the output grid of a sampled run: the controller's as it
    computed them (``euler``: at its last sample; ``exact``: from its states at T[j]
    on the held inputs), the common ones (reference, error) at T[j], the held torques."""
    nx = X.shape[1]
    Y = np.empty((T.shape[0], ip[IP_NY]))
    dx = np.empty(nx)
    xm = np.empty(nx)
    w = np.zeros(workspace_size(ip))
    _signals(T, X, H, Y, dx, xm, w, ip, pn, pa, cp, sig, cl, cr)
    return Y


@jit
def _signals(T, X, H, Y, dx, xm, w, ip, pn, pa, cp, sig, cl, cr):
    # borrowed views (no reference counting per call); the owners live in the caller
    X, H, Y, dx, xm, w = borrow(X), borrow(H), borrow(Y), borrow(dx), borrow(xm), borrow(w)
    ip, pn, pa, cp, sig, cl, cr = (borrow(ip), borrow(pn), borrow(pa), borrow(cp), borrow(sig),
                                   borrow(cl), borrow(cr))
    nt = T.shape[0]
    nx = X.shape[1]
    n = ip[IP_N]
    wh = ip[IP_WHOLD]
    for j in range(nt):
        y = Y[j]
        for i in range(HOLD_ROWS * n + 1):
            w[wh + i] = H[j, i]
        for i in range(4 * n):
            xm[i] = H[j, HOLD_MEAS * n + i]
        for i in range(4 * n, nx):
            xm[i] = X[j, i]
        controller_eval(H[j, HOLD_ROWS * n], xm, dx, y, w, ip, pn, cp, sig, cl, cr)
        eval_signal_d2(sig, SIG_REF, T[j], n, y, Y_QREF * n, y, Y_DQREF * n, w, 0)
        apply_smooth_start(sig, T[j], n, y, Y_QREF * n, y, Y_DQREF * n, w, 0)
        eval_signal(sig, SIG_DIST_LINK, T[j], 0, n, y, Y_TDL * n)
        eval_signal(sig, SIG_DIST_MOTOR, T[j], 0, n, y, Y_TDR * n)
        for i in range(n):
            y[Y_TAU * n + i] = H[j, HOLD_TAU * n + i]
            y[Y_TAUCMD * n + i] = H[j, HOLD_CMD * n + i]
            y[Y_E * n + i] = X[j, i] - y[Y_QREF * n + i]
