"""The closed loop: one right-hand side for every plant, controller and feature.

    closed_loop(t, x, dx, y, w, it, fp)

is the fixed compiled signature (it: int table, fp: float table; see
:mod:`fjrun.blocks.layout`). One evaluation runs the chain

    reference -> measurement (sensor block) -> controller.output -> actuator
    -> controller.update -> disturbances -> plant

(a sampled-data loop, it[IT_SAMPLED] set, runs fjrun.blocks.sampled.sampled_loop
instead: the same stages on held inputs).

Importing this module makes its kernels compiled (fjrun._jit.activate; each
compiles, or loads its cache, on first call). The blocks are reached through
the hook addresses in their rows of ``it`` (fjrun.blocks.abi), so this loop's
compiled code is the same for every plant, sensor, controller and actuator; the
stages themselves (reference, measurement, controller, actuator) are in
fjrun.blocks.sampled, shared with the sampled-data loop.
"""

from __future__ import annotations

import numpy as np

from fjrun import _jit
from fjrun._jit import jit
from fjrun.blocks.abi import call_stage
from fjrun.blocks.borrow import borrow
from fjrun.blocks.layout import (
    IT_FN_SAMPLED_LOOP,
    IT_N,
    IT_NSIG,
    IT_NW,
    IT_NY,
    IT_PLANT,
    IT_SAMPLED,
    IT_SIG,
    SIG_DIST_LINK,
    SIG_DIST_MOTOR,
    Y_E,
    Y_QREF,
    Y_TDL,
    Y_TDR,
)
from fjrun.blocks.plants.dispatch import plant_deriv
from fjrun.blocks.sampled import control, measure_and_control, reference
from fjrun.blocks.signals import eval_signal


@jit
def closed_loop(t, x, dx, y, w, it, fp):
    """dx = f(t, x); y = every named signal at (t, x). Pure: x is not modified.

    w is scratch of it[IT_NW] floats. The hot path of every integrator: offsets
    instead of array views (each numba view costs tens of ns), nothing allocated.
    """
    if it[IT_SAMPLED] != 0:  # sampled-data loop: the plant under held inputs
        call_stage(it[IT_FN_SAMPLED_LOOP], t, x, dx, y, w, it, fp, 0)
        return
    loop_signals(t, x, dx, y, w, it, fp)
    plant_deriv(t, x, dx, y, w, it, fp, it[IT_PLANT])


@jit
def loop_signals(t, x, dx, y, w, it, fp):
    """The continuous loop up to the plant: every signal y at (t, x) and the blocks'
    rates, not the plant's (dx[:4 n] is left as it was). The plant writes no signal
    (fjrun.blocks.plants.dispatch.plant_deriv), so closed_loop is this, then the plant."""
    n = it[IT_N]
    so = it[IT_SIG]
    ns = it[IT_NSIG]
    # reference q_ld, dq_ld into their slots of y, ddq_ld into w[W_REF:] (smooth start)
    reference(t, y, w, it, fp)
    measure_and_control(t, x, dx, y, w, it, fp)
    eval_signal(fp, so, ns, SIG_DIST_LINK, t, 0, n, y, Y_TDL * n)
    eval_signal(fp, so, ns, SIG_DIST_MOTOR, t, 0, n, y, Y_TDR * n)
    for i in range(n):
        y[Y_E * n + i] = x[i] - y[Y_QREF * n + i]


@jit
def controller_only(t, x, dx, y, w, it, fp):
    """controller.output -> actuator -> controller.update with the measurement
    (w[it[IT_WMEAS]:]) and the reference (y[q_ref], y[dq_ref], w[W_REF:]) filled in
    by the caller (for tests and inspection)."""
    control(t, x, dx, y, w, it, fp)


@jit(allocates=True)
def rhs(t, x, it, fp):
    """dx/dt as a fresh array (for scipy's solve_ivp; x must be C-contiguous)."""
    dx = np.empty(x.shape[0])
    y = np.empty(it[IT_NY])
    w = np.empty(it[IT_NW])
    closed_loop(t, x, dx, y, w, it, fp)
    return dx


@jit(allocates=True)
def signals_on_grid(T, X, it, fp):
    """Every named signal at each stored state: Y[k] = y(T[k], X[k])."""
    Y = np.empty((T.shape[0], it[IT_NY]))
    dx = np.empty(X.shape[1])
    w = np.empty(it[IT_NW])
    _signals(T, X, Y, dx, w, it, fp)
    return Y


@jit(allocates=True)
def loop_on_grid(T, X, it, fp):
    """closed_loop at each stored state, rates included (the cost of a full
    evaluation, for the benchmarks): Y[k] = y(T[k], X[k]), DX[k] = f(T[k], X[k])."""
    Y = np.empty((T.shape[0], it[IT_NY]))
    DX = np.empty(X.shape)
    w = np.empty(it[IT_NW])
    _loop(T, X, Y, DX, w, it, fp)
    return Y, DX


@jit
def _loop(T, X, Y, DX, w, it, fp):
    X, Y, DX, w, it, fp = borrow(X), borrow(Y), borrow(DX), borrow(w), borrow(it), borrow(fp)
    for k in range(T.shape[0]):
        closed_loop(T[k], X[k], DX[k], Y[k], w, it, fp)


@jit
def _signals(T, X, Y, dx, w, it, fp):
    # borrowed views (no reference counting per call); the owners live in the caller;
    # the continuous loop without the plant's rates (they are no signal)
    X, Y, dx, w, it, fp = borrow(X), borrow(Y), borrow(dx), borrow(w), borrow(it), borrow(fp)
    sampled = it[IT_SAMPLED] != 0
    for k in range(T.shape[0]):
        if sampled:
            closed_loop(T[k], X[k], dx, Y[k], w, it, fp)
        else:
            loop_signals(T[k], X[k], dx, Y[k], w, it, fp)


_jit.activate(__name__)
