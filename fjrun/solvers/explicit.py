"""Explicit Runge-Kutta methods driven by their Butcher tableaux.

``dopri5``: Dormand & Prince (1980), "A family of embedded Runge-Kutta
formulae", J. Comput. Appl. Math. 6(1), 19-26: 5th-order solution, 4th-order
error estimate, FSAL, standard step-size control (Hairer, Norsett & Wanner,
Solving ODEs I, II.4). Steps are cut to land on every output time (and sample
instant), so the stored states are true solver states, not interpolants.

``rk4``: classical fixed-step Runge-Kutta, ``substeps`` steps per output interval.

dopri5 runs on the solvers' adaptive loop (fjrun.solvers.common.adaptive) with
five small kernels (_erk_trial, _land_on_outputs, _fsal, _erk_accepted,
_erk_rejected); rk4 on its own fixed-step loops of the same shape.

A tableau is (A, b, b_den, c, e): stage s evaluates f at t + c_s h on
x + h sum_j A_sj k_j (a single-coefficient stage as (h A_sj) k_j), the solution
is x + (h / b_den) sum_j b_j k_j, and e (adaptive methods; one more entry for
the FSAL stage f(t + h, x_new)) the error weights b - b*. Sums skip zero
coefficients and run in stage order, so the arithmetic is that of the
hand-written formulas.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np

from fjrun import _jit
from fjrun._jit import jit
from fjrun.blocks.borrow import borrow
from fjrun.blocks.layout import IT_N, IT_NW, IT_NY, IT_SAMPLED, SAMPLED_EULER
from fjrun.blocks.loop import closed_loop
from fjrun.solvers.common import (
    OK,
    STATUS_TEXT,  # noqa: F401 - re-exported
    adaptive,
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

Tableau = namedtuple("Tableau", ["A", "b", "bden", "c", "e", "exponent"])
Tableau.__doc__ = """A method's constants: its tableau (A, b, b_den, c, e: the module
docstring) and its controller's exponent -1 / (embedded order + 1); e empty for a
fixed-step method. Passed to the compiled code as one record."""
DOPRI5 = Tableau(DOPRI5_A, DOPRI5_B, 1.0, DOPRI5_C, DOPRI5_E, DOPRI5_EXPONENT)
RK4 = Tableau(RK4_A, RK4_B, RK4_BDEN, RK4_C, np.zeros(0), 0.0)

ErkWork = namedtuple("ErkWork", ["K", "xs", "tab"])
ErkWork.__doc__ = """The adaptive driver's record of an explicit method: its stages K (s + 1
rows, the last the FSAL stage), the stage argument xs and its Tableau."""


@jit(inline=True)
def _borrowed(tab):
    """The Tableau with borrowed (not reference-counted) arrays, for the loops: the
    owner (the caller's record) outlives them."""
    return Tableau(borrow(tab.A), borrow(tab.b), tab.bden, borrow(tab.c), borrow(tab.e),
                   tab.exponent)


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
    """One explicit RK step of the tableau (A, b, bden, c) from (t, x) with K[0] = f(t, x)
    given: the stages K[1:s], xn = the new solution. Returns the number of evaluations
    (s - 1).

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


def dopri5(x0, T, TS, rtol, atol, max_step, bound, max_steps, it, fp):
    """Integrate from T[0] with x(T[0]) = x0; returns (X, status, t_fail, stats).
    atol: the absolute tolerance of each state (nx). Called from Python: the
    compiled code starts at erk_adaptive (one compiled level less)."""
    return erk_adaptive(x0, T, TS, rtol, atol, max_step, bound, max_steps, it, fp, DOPRI5)


def rk4(x0, T, TS, substeps, bound, it, fp):
    """Classical RK4, ``substeps`` equal steps per output interval (as dopri5: the
    compiled code starts at erk_fixed)."""
    return erk_fixed(x0, T, TS, substeps, bound, it, fp, RK4)


# ------------------------------------------------------------------ adaptive (the driver)

@jit
def erk_adaptive(x0, T, TS, rtol, atol, max_step, bound, max_steps, it, fp, tab):
    """An embedded tableau (one with error weights) on the adaptive driver
    (:func:`fjrun.solvers.common.adaptive`); returns (X, status, t_fail, stats),
    stats = [nfev, naccept, nreject]."""
    nx = x0.shape[0]
    X = np.full((T.shape[0], nx), np.nan)
    X[0] = x0
    # one owner for every work array, alive (held here) while the driver uses borrowed views
    buf = np.empty(it[IT_NY] + it[IT_NW] + 4 * nx)
    K = np.empty((tab.b.shape[0] + 1, nx))
    status, t_fail, stats = _erk_adaptive(X, buf, K, x0, T, TS, rtol, atol, max_step, bound,
                                          max_steps, it, fp, tab)
    return X, status, t_fail, stats


@jit
def _erk_adaptive(X, buf, K, x0, T, TS, rtol, atol, max_step, bound, max_steps, it, fp, tab):
    """The driver on borrowed views of erk_adaptive's arrays, with the kernels
    _erk_trial, _land_on_outputs, _fsal, _erk_accepted and _erk_rejected."""
    nx = x0.shape[0]
    y, w, o = loop_scratch(buf, it)
    xs = part(buf, o, nx)
    xn = part(buf, o + nx, nx)
    x = part(buf, o + 2 * nx, nx)
    e = part(buf, o + 3 * nx, nx)
    K, tab = borrow(K), _borrowed(tab)
    it, fp = borrow(it), borrow(fp)
    for i in range(nx):
        x[i] = x0[i]
    status, t, nfev, naccept, nreject = adaptive(
        X, x, xn, K[0], e, T, TS, rtol, atol, max_step, bound, max_steps, y, w, it, fp,
        _erk_trial, _land_on_outputs, _fsal, _erk_accepted, _erk_rejected, True,
        ErkWork(K, xs, tab))
    return status, t, np.array([nfev, naccept, nreject])


@jit(inline=True)
def _erk_trial(t, h, t_new, x, xn, f0, e, y, w, it, fp, work):
    """The adaptive driver's step: erk_step (f0 = K[0]), the FSAL stage
    K[s] = f(t_new, xn) and the error estimate e = h sum_j e_j K_j (zero weights
    skipped, in stage order)."""
    K, tab = work.K, work.tab
    ns = tab.b.shape[0]
    nx = x.shape[0]
    nev = erk_step(t, h, x, K, work.xs, xn, y, w, it, fp, tab.A, tab.b, tab.bden, tab.c, nx,
                   False)
    closed_loop(t_new, xn, K[ns], y, w, it, fp)  # FSAL stage
    E = tab.e
    for i in range(nx):
        acc = 0.0
        first = True
        for j in range(ns + 1):
            if E[j] != 0.0:
                if first:
                    acc = E[j] * K[j, i]
                    first = False
                else:
                    acc += E[j] * K[j, i]
        e[i] = h * acc
    return True, nev + 1


@jit(inline=True)
def _land_on_outputs(X, T, kout, t, t_new, h, last, is_event, x, xn, work):
    """The driver's output for steps that land on the output times: each time reached
    gets the new solution."""
    nt = T.shape[0]
    while kout < nt and T[kout] <= t_new:
        for i in range(xn.shape[0]):
            X[kout, i] = xn[i]
        kout += 1
    return kout


@jit(inline=True)
def _fsal(t, x, f0, y, w, it, fp, work):
    """f0 = f(t, x) at the accepted state: the FSAL stage, no evaluation."""
    K = work.K
    ns = work.tab.b.shape[0]
    for i in range(x.shape[0]):
        f0[i] = K[ns, i]
    return 0


@jit(inline=True)
def _erk_accepted(err, h, h_prev, last, is_event, naccept, work):
    """The standard controller (Hairer, Norsett & Wanner, II.4): h (0.9 err^exponent),
    the factor within [0.2, 5]; a step shortened to land on a stop does not shrink
    the proposal h_prev."""
    fac = 0.9 * err**work.tab.exponent if err > 0.0 else 5.0
    hn = h * min(5.0, max(0.2, fac))
    return max(h_prev, hn) if last else hn


@jit(inline=True)
def _erk_rejected(err, h, work):
    """The retry after a rejected step: h (0.9 err^exponent), shrunk by at most 5."""
    return h * max(0.2, 0.9 * err**work.tab.exponent)


# ------------------------------------------------------------------ fixed steps (rk4)

@jit
def erk_fixed(x0, T, TS, substeps, bound, it, fp, tab):
    """A tableau in fixed steps, ``substeps`` per output interval; returns (X, status,
    t_fail, stats), stats = [nfev, nsteps, 0].

    The same shape as erk_adaptive (arrays owned here, the loop on borrowed views),
    without the adaptive driver: a fixed step is (stop - t) / m, its times
    t + s h counted from the start of each piece, which no step-size controller
    reproduces. The sampled-data loop has its own loop (_erk_fixed_sampled)."""
    nx = x0.shape[0]
    X = np.full((T.shape[0], nx), np.nan)
    X[0] = x0
    buf = np.empty(it[IT_NY] + it[IT_NW] + 3 * nx)
    K = np.empty((tab.b.shape[0], nx))
    if it[IT_SAMPLED] != 0:
        status, t_fail, stats = _erk_fixed_sampled(X, buf, K, x0, T, TS, substeps, bound, it,
                                                   fp, tab)
    else:
        status, t_fail, stats = _erk_fixed(X, buf, K, x0, T, TS, substeps, bound, it, fp, tab)
    return X, status, t_fail, stats


@jit
def _erk_fixed_sampled(X, buf, K, x0, T, TS, substeps, bound, it, fp, tab):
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
    K, tab = borrow(K), _borrowed(tab)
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
                nfev += 1 + erk_step(ts, hs, x, K, xs, xn, y, w, it, fp, tab.A, tab.b,
                                     tab.bden, tab.c, npl, npl < nx)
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
def _erk_fixed(X, buf, K, x0, T, TS, substeps, bound, it, fp, tab):
    """Fixed steps; sample instants (TS) must lie on the step grid (not checked here)."""
    nx = x0.shape[0]
    nt = T.shape[0]
    y, w, o = loop_scratch(buf, it)
    xs = part(buf, o, nx)
    xn = part(buf, o + nx, nx)
    x = part(buf, o + 2 * nx, nx)
    K, tab = borrow(K), _borrowed(tab)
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
            nfev += 1 + erk_step(t, h, x, K, xs, xn, y, w, it, fp, tab.A, tab.b, tab.bden,
                                 tab.c, nx, False)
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

_jit.activate(__name__)
