"""Time signals as sums of terms (reference, disturbances, open-loop torque).

A term table is ``rows`` rows of TERM_COLS floats at fp[so:]: (signal id,
joint (0-based, -1 = every joint), term kind, a, b, c); a sine is
a sin(b t + c), a constant is a.
"""

from __future__ import annotations

import math

from fjrun._jit import jit
from fjrun.blocks.layout import TERM_COLS, TERM_SINE


@jit
def eval_signal(fp, so, rows, sid, t, order, n, out, o):
    """out[o : o + n] = d^order/dt^order of signal ``sid`` at time t (analytic)."""
    for i in range(n):
        out[o + i] = 0.0
    for r in range(rows):
        b = so + r * TERM_COLS
        if int(fp[b]) != sid:
            continue
        joint = int(fp[b + 1])
        kind = int(fp[b + 2])
        if kind == TERM_SINE:
            amp, omega, phase = fp[b + 3], fp[b + 4], fp[b + 5]
            val = amp * omega**order * math.sin(omega * t + phase + 0.5 * math.pi * order)
        else:
            val = fp[b + 3] if order == 0 else 0.0
        if joint < 0:
            for i in range(n):
                out[o + i] += val
        else:
            out[o + joint] += val


@jit
def eval_signal_d2(fp, so, rows, sid, t, n, out0, o0, out1, o1, out2, o2):
    """Signal ``sid`` and its first two time derivatives at t, one sin and one cos per
    term (the reference needs all three on every right-hand side evaluation)."""
    for i in range(n):
        out0[o0 + i] = 0.0
        out1[o1 + i] = 0.0
        out2[o2 + i] = 0.0
    for r in range(rows):
        b = so + r * TERM_COLS
        if int(fp[b]) != sid:
            continue
        joint = int(fp[b + 1])
        lo = 0 if joint < 0 else joint
        hi = n if joint < 0 else joint + 1
        if int(fp[b + 2]) == TERM_SINE:
            amp, omega, phase = fp[b + 3], fp[b + 4], fp[b + 5]
            arg = omega * t + phase
            s = amp * math.sin(arg)
            c = amp * omega * math.cos(arg)
            for i in range(lo, hi):
                out0[o0 + i] += s  # a sin(w t + p)
                out1[o1 + i] += c  # a w cos(w t + p)
                out2[o2 + i] -= omega * omega * s  # -a w^2 sin(w t + p)
        else:
            for i in range(lo, hi):
                out0[o0 + i] += fp[b + 3]


def term_rows(groups) -> list[list[float]]:
    """Rows of the term table for [(signal id, [Sine | Constant, ...]), ...]."""
    rows = []
    for sid, terms in groups:
        for term in terms:
            joint = -1 if term.joint is None else term.joint - 1
            if term.kind == "sine":
                rows.append([sid, joint, TERM_SINE, term.amplitude, term.omega, term.phase])
            else:
                rows.append([sid, joint, 0, term.value, 0.0, 0.0])
    return rows
