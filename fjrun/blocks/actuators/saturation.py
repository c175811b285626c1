"""Actuator saturation: tau = clip(tau_cmd, -tau_max, tau_max) per joint
(``plant.tau_max``). Parameters at fp[po:]: tau_max (n)."""

from __future__ import annotations

import numpy as np

from fjrun._jit import jit
from fjrun.blocks.layout import B_PO, IT_N, Y_TAU, Y_TAUCMD
from fjrun.blocks.types import Packed, per_joint

KIND = "saturation"
Spec = None
INTS = ()


def pack(spec, n: int) -> Packed:
    return Packed(params=np.array(per_joint(spec.plant.tau_max, n, "plant.tau_max")))


@jit(inline=True)
def saturate(fp, po, tau_cmd, ocmd, tau, otau, n):
    """tau = tau_cmd clipped to +-fp[po + i]."""
    for i in range(n):
        lim = fp[po + i]
        tau[otau + i] = min(max(tau_cmd[ocmd + i], -lim), lim)


@jit(inline=True)
def apply(t, x, y, w, it, fp, b):
    n = it[IT_N]
    saturate(fp, it[b + B_PO], y, Y_TAUCMD * n, y, Y_TAU * n, n)
