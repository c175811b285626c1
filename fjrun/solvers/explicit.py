"""Explicit Runge-Kutta methods driven by their Butcher tableaux.

``dopri5``: Dormand & Prince (1980), "A family of embedded Runge-Kutta
formulae", J. Comput. Appl. Math. 6(1), 19-26: 5th-order solution, 4th-order
error estimate, FSAL, standard step-size control (Hairer, Norsett & Wanner,
Solving ODEs I, II.4). Steps are cut to land on every output time (and sample
instant), so the stored states are true solver states, not interpolants.

``rk4``: classical fixed-step Runge-Kutta, ``substeps`` steps per output interval.

A tableau is (A, b, b_den, c, e): stage s evaluates f at t + c_s h on
x + h sum_j A_sj k_j (a single-coefficient stage as (h A_sj) k_j), the solution
is x + (h / b_den) sum_j b_j k_j, and e (adaptive methods; one more entry for
the FSAL stage f(t + h, x_new)) the error weights b - b*. Sums skip zero
coefficients and run in stage order, so the arithmetic is that of the
hand-written formulas.
"""

from __future__ import annotations

import math

import numpy as np

from fjrun import _jit
from fjrun._jit import jit
from fjrun.blocks.borrow import borrow
from fjrun.blocks.layout import IT_N, IT_NW, IT_NY, IT_SAMPLED, SAMPLED_EULER
from fjrun.blocks.loop import closed_loop
from fjrun.solvers.common import (
    MAX_STEPS,
    OK,
    STATUS_TEXT,  # noqa: F401 - re-exported
    STEP_UNDERFLOW,
    check_state,
    loop_scratch,
    next_stop,
    part,
    plant_between_samples,
    sample_update,
)

# Dormand-Prince 5(4)
DOPRI5_A = np.array([
    [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    [1 / 5, 0.0, 0.0, 0.0, 0.0, 0.0],
    [3 / 40, 9 / 40, 0.0, 0.0, 0.0, 0.0],
    [44 / 45, -56 / 15, 32 / 9, 0.0, 0.0, 0.0],
    [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729, 0.0, 0.0],
    [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656, 0.0],
])
DOPRI5_B = np.array([35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84])
DOPRI5_C = np.array([0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0])
# error coefficients b - b* (b* the 4th-order weights), the last one on the FSAL stage
DOPRI5_E = np.array([71 / 57600, 0.0, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525,
                     -1 / 40])
DOPRI5_EXPONENT = -0.2  # -1 / (embedded order + 1)

# classical RK4: x + h / 6 (k1 + 2 k2 + 2 k3 + k4)
RK4_A = np.array([
    [0.0, 0.0, 0.0, 0.0],
    [0.5, 0.0, 0.0, 0.0],
    [0.0, 0.5, 0.0, 0.0],
    [0.0, 0.0, 1.0, 0.0],
])
RK4_B = np.array([1.0, 2.0, 2.0, 1.0])
RK4_BDEN = 6.0
RK4_C = np.array([0.0, 0.5, 0.5, 1.0])


@jit
def _combine(x, h, A, s, K, out, nx):
    """out[:nx] = x + h sum_j A[s, j] K[j] (one coefficient: x + (h A[s, j]) K[j])."""
    count = 0
    only = 0
    for j in range(s):
        if A[s, j] != 0.0:
            count += 1
            only = j
    if count == 1:
        f = h * A[s, only]
        for i in range(nx):
            out[i] = x[i] + f * K[only, i]
        return
    for i in range(nx):
        acc = 0.0
        first = True
        for j in range(s):
            a = A[s, j]
            if a != 0.0:
                if first:
                    acc = a * K[j, i]
                    first = False
                else:
                    acc += a * K[j, i]
        out[i] = x[i] + h * acc


@jit
def _weighted(x, f, b, K, out, nx):
    """out[:nx] = x + f sum_j b[j] K[j] (zero weights skipped)."""
    for i in range(nx):
        acc = 0.0
        first = True
        for j in range(b.shape[0]):
            if b[j] != 0.0:
                if first:
                    acc = b[j] * K[j, i]
                    first = False
                else:
                    acc += b[j] * K[j, i]
        out[i] = x[i] + f * acc


@jit
def erk_step(t, h, x, K, xs, xn, y, w, it, fp, A, b, bden, c, nx, plant_only):
    """One explicit RK step from (t, x) with K[0] = f(t, x) given: the stages K[1:s],
    xn = the new solution. Returns the number of evaluations (s - 1).

    Over the states x[:nx]; plant_only: the stages evaluate only the plant between
    two samples of a euler-discretised loop (the other states are constant there:
    xs[nx:] and xn[nx:] must hold them), else the whole closed loop (nx = all)."""
    s_count = b.shape[0]
    for s in range(1, s_count):
        _combine(x, h, A, s, K, xs, nx)
        if plant_only:
            plant_between_samples(t + c[s] * h, xs, K[s], y, w, it, fp)
        else:
            closed_loop(t + c[s] * h, xs, K[s], y, w, it, fp)
    _weighted(x, h / bden, b, K, xn, nx)
    return s_count - 1


@jit
def dopri5(x0, T, TS, rtol, atol, max_step, bound, max_steps, it, fp):
    """Integrate from T[0] with x(T[0]) = x0; returns (X, status, t_fail, stats).
    atol: the absolute tolerance of each state (nx)."""
    return erk_adaptive(x0, T, TS, rtol, atol, max_step, bound, max_steps, it, fp, DOPRI5_A,
                        DOPRI5_B, 1.0, DOPRI5_C, DOPRI5_E, DOPRI5_EXPONENT)


@jit
def rk4(x0, T, TS, substeps, bound, it, fp):
    """Classical RK4, ``substeps`` equal steps per output interval."""
    return erk_fixed(x0, T, TS, substeps, bound, it, fp, RK4_A, RK4_B, RK4_BDEN, RK4_C)


@jit
def erk_adaptive(x0, T, TS, rtol, atol, max_step, bound, max_steps, it, fp, A, b, bden, c, e,
                 exponent):
    nx = x0.shape[0]
    X = np.full((T.shape[0], nx), np.nan)
    X[0] = x0
    ns = b.shape[0]
    # one owner for every work array, alive (held here) while the driver uses borrowed views
    buf = np.empty(it[IT_NY] + it[IT_NW] + 3 * nx)
    K = np.empty((ns + 1, nx))
    status, t_fail, stats = _erk_adaptive(X, buf, K, x0, T, TS, rtol, atol, max_step, bound,
                                          max_steps, it, fp, A, b, bden, c, e, exponent)
    return X, status, t_fail, stats


@jit
def _erk_adaptive(X, buf, K, x0, T, TS, rtol, atol, max_step, bound, max_steps, it, fp, A, b,
                  bden, c, e, exponent):
    nx = x0.shape[0]
    nt = T.shape[0]
    ns = b.shape[0]
    y, w, o = loop_scratch(buf, it)
    xs = part(buf, o, nx)
    xn = part(buf, o + nx, nx)
    x = part(buf, o + 2 * nx, nx)
    K = borrow(K)
    it, fp = borrow(it), borrow(fp)
    for i in range(nx):
        x[i] = x0[i]
    t = T[0]
    sampled = it[IT_SAMPLED] != 0
    if sampled:  # the first sample, t_k = 0: recorded with the initial state
        sample_update(0, x, K[0], y, w, it, fp)
        for i in range(nx):
            X[0, i] = x[i]
    closed_loop(t, x, K[0], y, w, it, fp)
    nfev = 1
    naccept = 0
    nreject = 0
    # initial step (Hairer's heuristic, simplified)
    d0 = 0.0
    d1 = 0.0
    for i in range(nx):
        sc = atol[i] + rtol * abs(x[i])
        d0 += (x[i] / sc) ** 2
        d1 += (K[0, i] / sc) ** 2
    d0 = math.sqrt(d0 / nx)
    d1 = math.sqrt(d1 / nx)
    h = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
    h = min(h, max_step)
    status = OK
    kev = 0
    k = 1
    while k < nt:
        t_out = T[k]
        while t < t_out:
            t_target, is_event = next_stop(TS, kev, t_out)
            if naccept + nreject >= max_steps:
                return MAX_STEPS, t, np.array([nfev, naccept, nreject])
            hs = min(h, max_step)
            last = False
            if t + hs >= t_target - 1e-12 * abs(t_target):
                hs = t_target - t
                last = True
            if hs < 1e-14 * max(1.0, abs(t)):
                return STEP_UNDERFLOW, t, np.array([nfev, naccept, nreject])
            nfev += erk_step(t, hs, x, K, xs, xn, y, w, it, fp, A, b, bden, c, nx, False)
            t_new = t_target if last else t + hs
            closed_loop(t_new, xn, K[ns], y, w, it, fp)  # FSAL stage
            nfev += 1
            err = 0.0
            for i in range(nx):
                acc = 0.0
                first = True
                for j in range(ns + 1):
                    if e[j] != 0.0:
                        if first:
                            acc = e[j] * K[j, i]
                            first = False
                        else:
                            acc += e[j] * K[j, i]
                ei = hs * acc
                sc = atol[i] + rtol * max(abs(x[i]), abs(xn[i]))
                err += (ei / sc) ** 2
            err = math.sqrt(err / nx)
            if not math.isfinite(err):
                err = 1e10
            if err <= 1.0:
                naccept += 1
                t = t_new
                for i in range(nx):
                    x[i] = xn[i]
                    K[0, i] = K[ns, i]
                status = check_state(x, bound)
                if status != OK:
                    return status, t, np.array([nfev, naccept, nreject])
                fac = 0.9 * err**exponent if err > 0.0 else 5.0
                hn = hs * min(5.0, max(0.2, fac))
                # a step shortened to land on an output time does not shrink h
                h = max(h, hn) if last else hn
                if last and is_event:
                    # restart at a sample instant: the held signals are updated
                    # (sampled-data loop), and the first stage is evaluated afresh
                    kev += 1
                    if sampled:
                        sample_update(kev, x, K[0], y, w, it, fp)
                        nfev += 1
                        status = check_state(x, bound)
                        if status != OK:
                            return status, t, np.array([nfev, naccept, nreject])
                    closed_loop(t, x, K[0], y, w, it, fp)
                    nfev += 1
            else:
                nreject += 1
                h = hs * max(0.2, 0.9 * err**exponent)
        X[k] = x
        k += 1
    return status, t, np.array([nfev, naccept, nreject])


@jit
def erk_fixed(x0, T, TS, substeps, bound, it, fp, A, b, bden, c):
    nx = x0.shape[0]
    X = np.full((T.shape[0], nx), np.nan)
    X[0] = x0
    buf = np.empty(it[IT_NY] + it[IT_NW] + 3 * nx)
    K = np.empty((b.shape[0], nx))
    if it[IT_SAMPLED] != 0:
        status, t_fail, stats = _erk_fixed_sampled(X, buf, K, x0, T, TS, substeps, bound, it,
                                                   fp, A, b, bden, c)
    else:
        status, t_fail, stats = _erk_fixed(X, buf, K, x0, T, TS, substeps, bound, it, fp, A,
                                           b, bden, c)
    return X, status, t_fail, stats


@jit
def _erk_fixed_sampled(X, buf, K, x0, T, TS, substeps, bound, it, fp, A, b, bden, c):
    """Fixed steps of a sampled-data loop: each output interval (length H) is cut at
    the sample instants in it, each piece [t, stop] into ceil((stop - t) / (H /
    substeps)) equal steps; at a sample instant the per-sample update runs
    (fjrun.blocks.sampled). Without sample instants inside an interval this is
    _erk_fixed's step sequence."""
    nx = x0.shape[0]
    nt = T.shape[0]
    y, w, o = loop_scratch(buf, it)
    xs = part(buf, o, nx)
    xn = part(buf, o + nx, nx)
    x = part(buf, o + 2 * nx, nx)
    K = borrow(K)
    it, fp = borrow(it), borrow(fp)
    for i in range(nx):
        x[i] = x0[i]
    sample_update(0, x, K[0], y, w, it, fp)
    for i in range(nx):
        X[0, i] = x[i]
    # euler: only the plant's states x[:4n] move between samples (the plant row's
    # states come first); the step is taken over them alone, bit for bit the full one
    npl = 4 * it[IT_N] if it[IT_SAMPLED] == SAMPLED_EULER else nx
    nfev = 1
    nstep = 0
    kev = 0
    for k in range(1, nt):
        t = T[k - 1]
        hmax = (T[k] - t) / substeps
        while t < T[k]:
            stop, is_event = next_stop(TS, kev, T[k])
            m = max(1, int(math.ceil((stop - t) / hmax - 1e-9)))
            hs = (stop - t) / m
            t0 = t
            if npl < nx:
                for i in range(npl, nx):
                    xs[i] = x[i]
                    xn[i] = x[i]
            for s in range(m):
                ts = t0 + s * hs
                if npl < nx:
                    plant_between_samples(ts, x, K[0], y, w, it, fp)
                else:
                    closed_loop(ts, x, K[0], y, w, it, fp)
                nfev += 1 + erk_step(ts, hs, x, K, xs, xn, y, w, it, fp, A, b, bden, c, npl,
                                     npl < nx)
                for i in range(npl):
                    x[i] = xn[i]
                nstep += 1
            t = stop
            status = check_state(x, bound)
            if status != OK:
                return status, t, np.array([nfev, nstep, 0])
            if is_event:
                kev += 1
                sample_update(kev, x, K[0], y, w, it, fp)
                nfev += 1
                status = check_state(x, bound)
                if status != OK:
                    return status, t, np.array([nfev, nstep, 0])
        X[k] = x
    return OK, T[nt - 1], np.array([nfev, nstep, 0])


@jit
def _erk_fixed(X, buf, K, x0, T, TS, substeps, bound, it, fp, A, b, bden, c):
    """Fixed steps; sample instants (TS) must lie on the step grid (not checked here)."""
    nx = x0.shape[0]
    nt = T.shape[0]
    y, w, o = loop_scratch(buf, it)
    xs = part(buf, o, nx)
    xn = part(buf, o + nx, nx)
    x = part(buf, o + 2 * nx, nx)
    K = borrow(K)
    it, fp = borrow(it), borrow(fp)
    for i in range(nx):
        x[i] = x0[i]
    nfev = 0
    for k in range(1, nt):
        t0 = T[k - 1]
        h = (T[k] - t0) / substeps
        for s in range(substeps):
            t = t0 + s * h
            closed_loop(t, x, K[0], y, w, it, fp)
            nfev += 1 + erk_step(t, h, x, K, xs, xn, y, w, it, fp, A, b, bden, c, nx, False)
            for i in range(nx):
                x[i] = xn[i]
        status = check_state(x, bound)
        if status != OK:
            return status, T[k], np.array([nfev, (k - 1) * substeps, 0])
        X[k] = x
    return OK, T[nt - 1], np.array([nfev, (nt - 1) * substeps, 0])


def run_dopri5(problem, T, TS):
    """dopri5 on a built problem with its spec's settings (fjrun.solvers.METHODS)."""
    from fjrun.solvers import SolverStats

    sim = problem.spec.sim
    max_step = sim.max_step if sim.max_step is not None else sim.dt_out
    X, status, t_fail, st = dopri5(problem.x0, T, TS, sim.rtol, problem.atol, max_step,
                                   sim.max_abs_state, MAX_STEPS_LIMIT, *problem.args)
    return X, status, t_fail, SolverStats("dopri5", nfev=int(st[0]), naccept=int(st[1]),
                                          nreject=int(st[2]))


def run_rk4(problem, T, TS):
    """rk4, sim.substeps steps per output interval (fjrun.solvers.METHODS)."""
    from fjrun.solvers import SolverStats

    sim = problem.spec.sim
    X, status, t_fail, st = rk4(problem.x0, T, TS, sim.substeps, sim.max_abs_state,
                                *problem.args)
    return X, status, t_fail, SolverStats("rk4", nfev=int(st[0]), naccept=int(st[1]),
                                          nreject=0)


MAX_STEPS_LIMIT = 50_000_000  # steps before a run gives up (status MAX_STEPS)

_jit.activate()
