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
