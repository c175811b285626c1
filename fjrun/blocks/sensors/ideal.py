"""Ideal measurement: the exact positions; the exact velocities only for a
controller that declares it measures them (full state), NaN otherwise, so that
any use of an unmeasured velocity poisons the run and shows.

Writes the plant's states into the measurement, w[it[IT_WMEAS] + M_* n] (M_Q_LINK,
M_DQ_LINK, M_Q_MOTOR, M_DQ_MOTOR: n each, fjrun.blocks.layout). Sampling,
quantisation, noise and delay are the ``sampled`` measurement block
(fjrun.blocks.sensors.sampled), which writes the same area (held between samples
by the driver).
"""

from __future__ import annotations

import numpy as np

from fjrun._jit import jit
from fjrun.blocks.fields import Layout
from fjrun.blocks.layout import (
    B_EXTRA,
    IT_N,
    IT_PLANT,
    IT_WMEAS,
    M_DQ_LINK,
    M_DQ_MOTOR,
    M_Q_LINK,
    M_Q_MOTOR,
)
from fjrun.blocks.plants import flexible
from fjrun.blocks.types import Packed

KIND = "ideal"
Spec = None  # no spec table of its own: the builder picks it for the continuous loop
EX_VELOCITIES = 0
INTS = ("velocities",)
LAYOUT = Layout(INTS)  # no parameters, states, signals or scratch of its own
PLANT_X = flexible.LAYOUT.slots[1]  # the plant's states, read from the plant's row


def pack(spec, n: int, velocities: bool) -> Packed:
    return Packed(ints=[int(velocities)])


@jit(inline=True)
def measure(t, x, y, w, it, fp, b):
    """The plant's states into the measurement (velocities NaN unless measured)."""
    n = it[IT_N]
    pb = it[IT_PLANT]
    QL, DQL = it[pb + PLANT_X.q_link], it[pb + PLANT_X.dq_link]
    QR, DQR = it[pb + PLANT_X.q_motor], it[pb + PLANT_X.dq_motor]
    om = it[IT_WMEAS]
    vel = it[b + B_EXTRA + EX_VELOCITIES] != 0
    for i in range(n):
        w[om + M_Q_LINK * n + i] = x[QL + i]
        w[om + M_DQ_LINK * n + i] = x[DQL + i] if vel else np.nan
        w[om + M_Q_MOTOR * n + i] = x[QR + i]
        w[om + M_DQ_MOTOR * n + i] = x[DQR + i] if vel else np.nan
