"""Sampled-data control: the per-sample update and the loop between samples.

Semantics (for users in fjrun.spec.Implementation and docs/implementation.md;
``tests/sampled_reference.py`` is an independent NumPy copy of the discrete part).
At every sample instant t_k = k / rate_hz, k = 0, 1, ... below t_end, the
integrator stops (a step lands there and restarts) and calls ``sample_update``:

1. ``euler``: the controller states take the value of the forward-Euler step
   computed at the previous sample, xc_k = xc_{k-1} + h f(...)_{k-1};
   ``exact``: they keep the solver's solution (integrated with the plant).
2. measurement (sensor block ``sampled``): quantised, noisy positions and their
   velocities into the held states.
3. the controller on (t_k, the measurement, xc_k): tau_cmd_k.
4. actuator block ``held``: u_k = sat(tau_cmd_k), delay line, rate limiter,
   saturation: the held u_k, tau_k, tau_cmd_k.
   ``euler``: the next controller state xc_k + h f_k (f_k with u_k) is kept.

Between samples (``sampled_loop``, the right-hand side whenever it[IT_SAMPLED] is
set) the plant runs under the held tau_k; every held value has rate 0. The
controller is evaluated on its held inputs: the measurement, the reference at
t_k and its own torque u_k; ``exact`` integrates its states so, ``euler`` keeps
them constant (rate 0, not evaluated between samples; ``sampled_signals`` gives
the signals it computed at t_k). The
common signals (reference, error) are those at t, the torques the held ones.
"""

from __future__ import annotations

import math

import numpy as np

from fjrun._jit import jit
from fjrun.blocks.abi import call_stage
from fjrun.blocks.actuators import held
from fjrun.blocks.layout import (
    B_FN,
    B_XN,
    B_XO,
    FN_APPLY,
    FN_MEASURE,
    FN_OUTPUT,
    FN_UPDATE,
    HOLD_CMD,
    HOLD_ROWS,
    HOLD_TAU,
    IT_ACT,
    IT_CTRL,
    IT_N,
    IT_NSIG,
    IT_NW,
    IT_NX,
    IT_NY,
    IT_PLANT,
    IT_SAMPLED,
    IT_SENSOR,
    IT_SIG,
    IT_SMOOTH,
    IT_XHOLD,
    SAMPLED_EULER,
    SIG_DIST_LINK,
    SIG_DIST_MOTOR,
    SIG_REF,
    W_REF,
    Y_DQREF,
    Y_E,
    Y_QREF,
    Y_TAU,
    Y_TAUCMD,
    Y_TDL,
    Y_TDR,
)
from fjrun.blocks.plants.dispatch import plant_deriv
from fjrun.blocks.sensors import sampled as sensor
from fjrun.blocks.signals import eval_signal, eval_signal_d2
from fjrun.blocks.smooth import apply_smooth_start


@jit(inline=True)
def sensor_measure(t, x, dx, y, w, it, fp, b):
    """The sensor block's measure hook (through its address, fjrun.blocks.abi)."""
    call_stage(it[b + B_FN + FN_MEASURE], t, x, dx, y, w, it, fp, b)


@jit(inline=True)
def controller_output(t, x, dx, y, w, it, fp, b):
    call_stage(it[b + B_FN + FN_OUTPUT], t, x, dx, y, w, it, fp, b)


@jit(inline=True)
def controller_update(t, x, dx, y, w, it, fp, b):
    addr = it[b + B_FN + FN_UPDATE]
    if addr != 0:  # 0: the controller's update does nothing (fjrun.blocks.abi)
        call_stage(addr, t, x, dx, y, w, it, fp, b)


@jit(inline=True)
def actuator_apply(t, x, dx, y, w, it, fp, b):
    call_stage(it[b + B_FN + FN_APPLY], t, x, dx, y, w, it, fp, b)


def sample_count(t_end: float, rate: float) -> int:
    """Sample instants k / rate in [0, t_end) (t_end itself is not one)."""
    tol = 1e-10 * max(1.0, t_end)
    k = max(0, int(math.floor(t_end * rate)) - 2)
    while k / rate < t_end - tol:
        k += 1
    return k


@jit(inline=True)
def reference(t, y, w, it, fp):
    """q_ref, dq_ref (into y) and ddq_ref (w[W_REF:]) at t, smooth start applied."""
    n = it[IT_N]
    eval_signal_d2(fp, it[IT_SIG], it[IT_NSIG], SIG_REF, t, n, y, Y_QREF * n, y, Y_DQREF * n,
                   w, W_REF)
    if it[IT_SMOOTH] >= 0:
        apply_smooth_start(fp, it[IT_SMOOTH], t, n, y, Y_QREF * n, y, Y_DQREF * n, w, W_REF)


@jit(inline=True)
def control(t, x, dx, y, w, it, fp):
    """controller.output -> actuator -> controller.update, on the measurement
    (w[it[IT_WMEAS]:]) and the reference (y[q_ref], y[dq_ref], w[W_REF:]) in place."""
    cb = it[IT_CTRL]
    controller_output(t, x, dx, y, w, it, fp, cb)
    ab = it[IT_ACT]
    actuator_apply(t, x, dx, y, w, it, fp, ab)
    controller_update(t, x, dx, y, w, it, fp, cb)


@jit(inline=True)
def measure_and_control(t, x, dx, y, w, it, fp):
    """The sensor block's measurement, then :func:`control` (the reference in place)."""
    sb = it[IT_SENSOR]
    sensor_measure(t, x, dx, y, w, it, fp, sb)
    control(t, x, dx, y, w, it, fp)


@jit
def _controller(tk, x, dx, y, w, it, fp):
    """The controller on its held inputs at the sample time tk: its derivatives into dx
    (y[tau] = the controller's own u_k)."""
    reference(tk, y, w, it, fp)
    measure_and_control(tk, x, dx, y, w, it, fp)


@jit
def sampled_loop(t, x, dx, y, w, it, fp):
    """dx = f(t, x) between two samples (module docstring); y every named signal."""
    n = it[IT_N]
    nx = it[IT_NX]
    xh = it[IT_XHOLD]
    if it[IT_SAMPLED] == SAMPLED_EULER:
        # constant controller states: not evaluated here (sampled_signals does)
        cb = it[IT_CTRL]
        xo = it[cb + B_XO]
        for i in range(xo, xo + it[cb + B_XN]):
            dx[i] = 0.0
    else:
        _controller(x[xh + HOLD_ROWS * n], x, dx, y, w, it, fp)
    for i in range(xh, nx):
        dx[i] = 0.0
    _common_signals(t, x, y, w, it, fp, True)
    plant_deriv(t, x, dx, y, w, it, fp, it[IT_PLANT])


@jit(inline=True)
def _common_signals(t, x, y, w, it, fp, new_reference):
    """The held torques, the reference (unless new_reference is False: already in
    place for t), the disturbances and the error at t, into their slots of y."""
    n = it[IT_N]
    _plant_inputs(t, x, y, it, fp)
    if new_reference:
        reference(t, y, w, it, fp)
    for i in range(n):
        y[Y_E * n + i] = x[i] - y[Y_QREF * n + i]


@jit(inline=True)
def _plant_inputs(t, x, y, it, fp):
    """The held torques (applied and commanded) and the disturbances at t into y."""
    n = it[IT_N]
    xh = it[IT_XHOLD]
    for i in range(n):
        y[Y_TAU * n + i] = x[xh + HOLD_TAU * n + i]  # the applied, held torque
        y[Y_TAUCMD * n + i] = x[xh + HOLD_CMD * n + i]
    so = it[IT_SIG]
    ns = it[IT_NSIG]
    eval_signal(fp, so, ns, SIG_DIST_LINK, t, 0, n, y, Y_TDL * n)
    eval_signal(fp, so, ns, SIG_DIST_MOTOR, t, 0, n, y, Y_TDR * n)


@jit
def plant_between_samples(t, x, dx, y, w, it, fp):
    """dx[:4n] of a euler-discretised loop between two samples: the plant under the
    held torque and the disturbances at t, nothing else (the other states have rate
    0 there; y holds the plant's inputs only). The same plant derivatives as
    :func:`sampled_loop`, for the fixed-step integrator's stages."""
    _plant_inputs(t, x, y, it, fp)
    plant_deriv(t, x, dx, y, w, it, fp, it[IT_PLANT])


@jit
def sample_update(k, x, dx, y, w, it, fp):
    """Steps 1-4 of the module docstring at sample k (x updated in place; dx, y scratch)."""
    n = it[IT_N]
    xh = it[IT_XHOLD]
    sb = it[IT_SENSOR]
    ab = it[IT_ACT]
    cb = it[IT_CTRL]
    rate = fp[it[sb + sensor.P.rate]]
    tk = k / rate
    euler = it[IT_SAMPLED] == SAMPLED_EULER
    xo = it[cb + B_XO]
    nc = it[cb + B_XN]
    pend = it[ab + held.W.pending]  # the controller states of the pending Euler step
    if euler and k > 0:
        for i in range(nc):
            x[xo + i] = w[pend + i]
    sensor.sample(k, x, it, fp, sb)
    x[xh + HOLD_ROWS * n] = tk
    reference(tk, y, w, it, fp)
    sensor_measure(tk, x, dx, y, w, it, fp, sb)
    controller_output(tk, x, dx, y, w, it, fp, cb)
    held.sample(k, x, y, w, it, fp, ab)
    if euler:
        actuator_apply(tk, x, dx, y, w, it, fp, ab)
        controller_update(tk, x, dx, y, w, it, fp, cb)
        h = 1.0 / rate
        for i in range(nc):
            w[pend + i] = x[xo + i] + h * dx[xo + i]


# entry points of the stage signature (compiled into their own C entry points,
# fjrun.blocks.abi; the loop and the solvers reach them through it[IT_FN_*])


@jit
def loop_entry(t, x, dx, y, w, it, fp, b):
    sampled_loop(t, x, dx, y, w, it, fp)


@jit
def update_entry(t, x, dx, y, w, it, fp, b):
    sample_update(b, x, dx, y, w, it, fp)


@jit
def plant_only_entry(t, x, dx, y, w, it, fp, b):
    plant_between_samples(t, x, dx, y, w, it, fp)


@jit(allocates=True)
def sampled_signals(T, X, it, fp):
    """Every named signal at each stored state of a sampled-data run (the controller's
    as computed on its held inputs at its last sample time, for both discretisations)."""
    Y = np.empty((T.shape[0], it[IT_NY]))
    dx = np.empty(X.shape[1])
    w = np.empty(it[IT_NW])
    n = it[IT_N]
    xh = it[IT_XHOLD]
    for k in range(T.shape[0]):
        x = X[k]
        y = Y[k]
        tk = x[xh + HOLD_ROWS * n]
        _controller(tk, x, dx, y, w, it, fp)
        # what sampled_loop puts in y, without the plant's derivatives (no signals)
        # and, at a sample instant, without evaluating the reference at tk again
        _common_signals(T[k], x, y, w, it, fp, T[k] != tk)
    return Y
