"""Status codes and helpers shared by the integrators."""

from __future__ import annotations

import math

from fjrun._jit import jit
from fjrun.blocks.abi import call_stage
from fjrun.blocks.borrow import borrow
from fjrun.blocks.layout import IT_FN_PLANT_ONLY, IT_FN_SAMPLE_UPDATE, IT_NW, IT_NY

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
