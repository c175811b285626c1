"""Status codes, helpers and the one adaptive time loop shared by the integrators.

:func:`adaptive` is the step loop of the error-controlled methods (dopri5 and
ros34pw2): output grid, sample instants, state bound, step limit, step-size
cuts, accept and reject, statistics. A method gives it five kernels and its own
record ``work`` (its arrays, constants and state), which the loop passes through
to them:

``step(t, h, t_new, x, xn, f0, e, y, w, it, fp, work) -> (ok, nev)``
    One trial step of size h from (t, x), f0 = f(t, x): the solution into xn,
    the error estimate into e. t_new is where it ends (t + h, or exactly the
    stop it was cut to); ok False: no step (rejected); nev: its evaluations.
``output(X, T, kout, t, t_new, h, last, is_event, x, xn, work) -> kout``
    After an accepted step from (t, x) to (t_new, xn) (last: cut to land on a
    stop; is_event: that stop is a sample instant): the rows of X on the output
    times T[kout], ... up to t_new; returns the next output index.
``advance(t, x, f0, y, w, it, fp, work) -> nev``
    f0 = f(t, x) at the accepted state (an evaluation, or the FSAL stage).
``accepted(err, h, h_prev, last, is_event, naccept, work) -> h``
    The next step size after an accepted step of size h and error norm err
    (naccept counts it); h_prev is the proposal a step cut to land was cut from.
``rejected(err, h, work) -> h``
    The retry's step size after a rejected step.

Kernels marked ``@jit(inline=True)`` are inlined, with :func:`adaptive` itself,
into the method's compiled entry by numba: one compiled unit per method, as a
hand-written loop would be. A kernel passed to a compiled (not inlined) call
would be a function value at run time, and numba does not cache code holding one.
"""

from __future__ import annotations

import math

from fjrun._jit import jit
from fjrun.blocks.abi import call_stage
from fjrun.blocks.borrow import borrow
from fjrun.blocks.layout import IT_FN_PLANT_ONLY, IT_FN_SAMPLE_UPDATE, IT_NW, IT_NY, IT_SAMPLED
from fjrun.blocks.loop import closed_loop

OK, NONFINITE, BOUND, STEP_UNDERFLOW, MAX_STEPS = 0, 1, 2, 3, 4
STATUS_TEXT = {
    NONFINITE: "non-finite state (the closed loop diverged)",
    BOUND: "a state exceeded sim.max_abs_state (the closed loop diverged)",
    STEP_UNDERFLOW: "step size underflow (the problem is too stiff or singular here)",
    MAX_STEPS: "too many steps",
}


@jit(inline=True)
def sample_update(k, x, dx, y, w, it, fp):
    """The sampled-data loop's per-sample update at sample k (through its address)."""
    call_stage(it[IT_FN_SAMPLE_UPDATE], 0.0, x, dx, y, w, it, fp, k)


@jit(inline=True)
def plant_between_samples(t, x, dx, y, w, it, fp):
    """The plant alone under the held torque (through its address)."""
    call_stage(it[IT_FN_PLANT_ONLY], t, x, dx, y, w, it, fp, 0)


@jit
def check_state(x, bound):
    """OK, NONFINITE or BOUND for the state x."""
    for i in range(x.shape[0]):
        v = x[i]
        if not math.isfinite(v):
            return NONFINITE
        if abs(v) > bound:
            return BOUND
    return OK


@jit
def part(buf, o, n):
    """A borrowed (not reference-counted) view of buf[o : o + n]."""
    return borrow(buf[o : o + n])


@jit
def loop_scratch(buf, it):
    """The closed loop's signals y (it[IT_NY]) and scratch w (it[IT_NW]) at the head of
    an integrator's workspace buf, and the offset of what follows them."""
    ny = it[IT_NY]
    nw = it[IT_NW]
    return part(buf, 0, ny), part(buf, ny, nw), ny + nw


@jit
def next_stop(TS, kev, t_target):
    """The next instant a step must land on: the next sample instant up to t_target, or it.

    A sample instant equal to t_target is returned as an event (the builder moves a
    sample within rounding of an output time onto it: fjrun.simulation.sample_instants)."""
    if kev < TS.shape[0] and TS[kev] <= t_target:
        return TS[kev], True
    return t_target, False


# ------------------------------------------------------------------ the adaptive driver

@jit
def initial_step(x, f0, atol, rtol, max_step):
    """The first step size from the scaled norms of x and f0 = f(t, x) (Hairer's
    heuristic, simplified), at most max_step."""
    nx = x.shape[0]
    d0 = 0.0
    d1 = 0.0
    for i in range(nx):
        sc = atol[i] + rtol * abs(x[i])
        d0 += (x[i] / sc) ** 2
        d1 += (f0[i] / sc) ** 2
    d0 = math.sqrt(d0 / nx)
    d1 = math.sqrt(d1 / nx)
    h = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
    return min(h, max_step)


@jit(inline=True)
def error_norm(e, x, xn, atol, rtol):
    """The RMS norm of the error estimate e, each component scaled by
    atol[i] + rtol max(|x[i]|, |xn[i]|); 1e10 where it is not finite."""
    nx = x.shape[0]
    err = 0.0
    for i in range(nx):
        sc = atol[i] + rtol * max(abs(x[i]), abs(xn[i]))
        err += (e[i] / sc) ** 2
    err = math.sqrt(err / nx)
    if not math.isfinite(err):
        err = 1e10
    return err


@jit(inline=True)
def cut_to_stop(t, h, max_step, t_stop):
    """The step from t: h, at most max_step, cut to land on t_stop when it would reach
    it (to within 1e-12 relative); returns (step, landed)."""
    hs = min(h, max_step)
    if t + hs >= t_stop - 1e-12 * abs(t_stop):
        return t_stop - t, True
    return hs, False


@jit(inline=True)
def restart_at_sample(k, t, x, f0, bound, y, w, it, fp):
    """The sampled-data loop's per-sample update at sample k (held values, and the
    controller's states under euler: x changes), then f0 = f(t, x) afresh; returns
    (status of the updated state, evaluations made)."""
    sample_update(k, x, f0, y, w, it, fp)
    status = check_state(x, bound)
    if status != OK:
        return status, 1
    closed_loop(t, x, f0, y, w, it, fp)
    return OK, 2


@jit(inline=True)
def adaptive(X, x, xn, f0, e, T, TS, rtol, atol, max_step, bound, max_steps, y, w, it, fp,
             step, output, advance, accepted, rejected, lands, work):
    """The adaptive time loop of every error-controlled method, from (T[0], x).

    Each step aims at the next stop (the next sample instant in TS, else the next
    output time if ``lands``, else T[-1]: :func:`next_stop`), lands on it when it
    would reach it (:func:`cut_to_stop`), and is accepted when the norm of its
    error estimate is at most 1 (:func:`error_norm`). An accepted state is
    checked against the bound; on a sample instant the step restarts after the
    per-sample update (:func:`restart_at_sample`).

    Parameters
    ----------
    X : (len(T), nx) array
        The states on the output grid T, written (X[0]: the initial state).
    x, xn, f0, e : (nx,) arrays
        The state (x(T[0]) on entry), a trial solution, f(t, x), an error estimate.
    T, TS, rtol, atol, max_step, bound, max_steps
        Output grid, sample instants, tolerances (atol per state), the largest
        step, the bound on abs(x), the most steps (accepted and rejected).
    y, w, it, fp : arrays
        The closed loop's signals, scratch and tables.
    step, output, advance, accepted, rejected, work
        The method's kernels and record (the module docstring).
    lands : bool
        Whether the output times are stops too (else output interpolates).

    Returns
    -------
    status, t, nfev, naccept, nreject
        OK or the code that stopped the loop (:data:`STATUS_TEXT`) at time t;
        closed-loop evaluations, accepted and rejected steps.
    """
    nx = x.shape[0]
    nt = T.shape[0]
    t = T[0]
    t_end = T[nt - 1]
    sampled = it[IT_SAMPLED] != 0
    if sampled:  # the first sample, t_k = 0: recorded with the initial state
        sample_update(0, x, f0, y, w, it, fp)
        for i in range(nx):
            X[0, i] = x[i]
    closed_loop(t, x, f0, y, w, it, fp)
    nfev = 1
    naccept = 0
    nreject = 0
    h = initial_step(x, f0, atol, rtol, max_step)
    kout = 1  # the next output time to fill
    kev = 0  # the next sample instant
    while t < t_end:
        if naccept + nreject >= max_steps:
            return MAX_STEPS, t, nfev, naccept, nreject
        t_stop, is_event = next_stop(TS, kev, T[kout] if lands else t_end)
        hs, last = cut_to_stop(t, h, max_step, t_stop)
        if hs < 1e-14 * max(1.0, abs(t)):
            return STEP_UNDERFLOW, t, nfev, naccept, nreject
        t_new = t_stop if last else t + hs
        ok, nev = step(t, hs, t_new, x, xn, f0, e, y, w, it, fp, work)
        nfev += nev
        err = error_norm(e, x, xn, atol, rtol) if ok else 1e10
        if err > 1.0:
            nreject += 1
            h = rejected(err, hs, work)
            continue
        kout = output(X, T, kout, t, t_new, hs, last, is_event, x, xn, work)
        naccept += 1
        t = t_new
        for i in range(nx):
            x[i] = xn[i]
        status = check_state(x, bound)
        if status != OK:
            return status, t, nfev, naccept, nreject
        nfev += advance(t, x, f0, y, w, it, fp, work)
        h = accepted(err, hs, h, last, is_event, naccept, work)
        if last and is_event:
            kev += 1  # restart at a sample instant
            if sampled:
                status, nev = restart_at_sample(kev, t, x, f0, bound, y, w, it, fp)
                nfev += nev
                if status != OK:
                    return status, t, nfev, naccept, nreject
                if T[kout - 1] == t:  # an output time here records the updated state
                    for i in range(nx):
                        X[kout - 1, i] = x[i]
    return OK, t, nfev, naccept, nreject
