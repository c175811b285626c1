"""Time signals as sums of terms: reference, disturbances, open-loop torque."""

from __future__ import annotations

import math

from fjrun._jit import jit
from fjrun.kernels.layout import TERM_SINE


@jit
def eval_signal(sig, sid, t, order, n, out, o):
    """out[o : o + n] = d^order/dt^order of signal ``sid`` at time t (analytic).

    Offsets instead of slices: a numba array view costs tens of ns, this runs
    several times per right-hand side evaluation.
    """
    for i in range(n):
        out[o + i] = 0.0
    for r in range(sig.shape[0]):
        if int(sig[r, 0]) != sid:
            continue
        joint = int(sig[r, 1])
        kind = int(sig[r, 2])
        if kind == TERM_SINE:
            amp, omega, phase = sig[r, 3], sig[r, 4], sig[r, 5]
            val = amp * omega**order * math.sin(omega * t + phase + 0.5 * math.pi * order)
        else:
            val = sig[r, 3] if order == 0 else 0.0
        if joint < 0:
            for i in range(n):
                out[o + i] += val
        else:
            out[o + joint] += val


@jit
def eval_signal_d2(sig, sid, t, n, out0, o0, out1, o1, out2, o2):
    """Signal ``sid`` and its first two time derivatives at t, one sin and one cos per
    term (the reference needs all three on every right-hand side evaluation)."""
    for i in range(n):
        out0[o0 + i] = 0.0
        out1[o1 + i] = 0.0
        out2[o2 + i] = 0.0
    for r in range(sig.shape[0]):
        if int(sig[r, 0]) != sid:
            continue
        joint = int(sig[r, 1])
        lo = 0 if joint < 0 else joint
        hi = n if joint < 0 else joint + 1
        if int(sig[r, 2]) == TERM_SINE:
            amp, omega, phase = sig[r, 3], sig[r, 4], sig[r, 5]
            arg = omega * t + phase
            s = amp * math.sin(arg)
            c = amp * omega * math.cos(arg)
            for i in range(lo, hi):
                out0[o0 + i] += s  # a sin(w t + p)
                out1[o1 + i] += c  # a w cos(w t + p)
                out2[o2 + i] -= omega * omega * s  # -a w^2 sin(w t + p)
        else:
            for i in range(lo, hi):
                out0[o0 + i] += sig[r, 3]
