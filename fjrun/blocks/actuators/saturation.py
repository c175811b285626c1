"""Actuator saturation: tau = clip(tau_cmd, -tau_max, tau_max) per joint
(``plant.tau_max``). Parameters (:data:`LAYOUT`): tau_max (n)."""

from __future__ import annotations

import numpy as np

from fjrun._jit import jit
from fjrun.blocks.fields import Layout
from fjrun.blocks.layout import IT_N, Y_TAU, Y_TAUCMD
from fjrun.blocks.types import Packed, per_joint

KIND = "saturation"
Spec = None
INTS = ()
# the held actuator's row starts with the same field at the same slot: the initial
# states of a sampled loop apply saturation on it (fjrun.build)
LAYOUT = Layout(INTS, params={"tau_max": "n"})
P, _, _, _ = LAYOUT.slots


def pack(spec, n: int) -> Packed:
    return Packed(params=np.array(per_joint(spec.plant.tau_max, n, "plant.tau_max")))


@jit(inline=True)
def saturate(fp, olim, tau_cmd, ocmd, tau, otau, n):
    """tau = tau_cmd clipped to +-fp[olim + i] (the limits at olim)."""
    for i in range(n):
        lim = fp[olim + i]
        tau[otau + i] = min(max(tau_cmd[ocmd + i], -lim), lim)


@jit(inline=True)
def apply(t, x, y, w, it, fp, b):
    """y[tau] = y[tau_cmd] clipped to the limits."""
    n = it[IT_N]
    saturate(fp, it[b + P.tau_max], y, Y_TAUCMD * n, y, Y_TAU * n, n)
