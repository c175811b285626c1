"""No actuator limit: the applied torque is the commanded one."""

from __future__ import annotations

from fjrun._jit import jit
from fjrun.blocks.fields import Layout
from fjrun.blocks.layout import IT_N, Y_TAU, Y_TAUCMD
from fjrun.blocks.types import Packed

KIND = "direct"
Spec = None
INTS = ()
LAYOUT = Layout(INTS)  # no parameters, states, signals or scratch


def pack(spec, n: int) -> Packed:
    return Packed()


@jit(inline=True)
def apply(t, x, y, w, it, fp, b):
    """y[tau] = y[tau_cmd]."""
    n = it[IT_N]
    for i in range(n):
        y[Y_TAU * n + i] = y[Y_TAUCMD * n + i]
