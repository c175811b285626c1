"""Ideal measurement: the exact positions; the exact velocities only for a
controller that declares it measures them (full state), NaN otherwise, so that
any use of an unmeasured velocity poisons the run and shows.

Writes w[it[IT_WMEAS] :] = [q_link, dq_link, q_motor, dq_motor] (n each).
Sampling, quantisation, noise and delay are the ``sampled`` measurement block
(fjrun.blocks.sensors.sampled), which writes the same area (held between samples
by the driver).
"""

from __future__ import annotations

import numpy as np

from fjrun._jit import jit
from fjrun.blocks.layout import B_EXTRA, B_XO, IT_N, IT_PLANT, IT_WMEAS
from fjrun.blocks.types import Packed

KIND = "ideal"
Spec = None  # no spec table of its own: the builder picks it for the continuous loop
EX_VELOCITIES = 0
INTS = ("velocities",)


def pack(spec, n: int, velocities: bool) -> Packed:
    return Packed(ints=[int(velocities)])


@jit(inline=True)
def measure(t, x, y, w, it, fp, b):
    n = it[IT_N]
    xo = it[it[IT_PLANT] + B_XO]
    om = it[IT_WMEAS]
    vel = it[b + B_EXTRA + EX_VELOCITIES] != 0
    for i in range(n):
        w[om + i] = x[xo + i]
        w[om + n + i] = x[xo + n + i] if vel else np.nan
        w[om + 2 * n + i] = x[xo + 2 * n + i]
        w[om + 3 * n + i] = x[xo + 3 * n + i] if vel else np.nan
