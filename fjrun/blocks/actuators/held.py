"""The sampled-data actuator: zero-order hold, transport delay, rate
limiter and saturation, as Simulink's Zero-Order Hold, Unit Delay (d samples),
discrete Rate Limiter and Saturation blocks in that order.

At sample k (``sample``, called by the per-sample update fjrun.blocks.sampled),
from the command tau_cmd_k the controller just computed:

    u_k = sat(tau_cmd_k)                     the torque the controller knows it asks
    v_k = u_{k-d}  (initial_torque for k < d)                    delay line
    tau_k = sat(tau_{k-1} + clip(v_k - tau_{k-1}, +-torque_rate_max / rate_hz)),
    tau_{-1} = initial_torque                                    rate limiter

sat clips to +-plant.tau_max (none: no clipping). u_k, tau_k and tau_cmd_k are
held (states hold.u, hold.tau, hold.tau_cmd) until the next sample. ``apply``
(every evaluation) gives the controller its own held torque in y[tau] and the
held command in y[tau_cmd]; the loop then applies the held tau to the plant.

Parameters (:data:`LAYOUT`): tau_max (n, inf without a limit), the step limit
torque_rate_max / rate_hz (inf without a limit), initial_torque, delay d. Scratch:
the delay line, (d + 1) n floats (a ring), then the controller states of the
pending forward-Euler step (fjrun.blocks.sampled).
"""

from __future__ import annotations

import numpy as np

from fjrun._jit import jit
from fjrun.blocks.actuators import saturation
from fjrun.blocks.fields import Layout
from fjrun.blocks.layout import (
    HOLD_CMD,
    HOLD_TAU,
    HOLD_U,
    IT_N,
    IT_XHOLD,
    Y_TAU,
    Y_TAUCMD,
)
from fjrun.blocks.types import Packed, per_joint

KIND = "held"
Spec = None  # selected by the [implementation] table (fjrun.spec.Implementation)
INTS = ()
LAYOUT = Layout(
    INTS,
    params={
        "tau_max": "n",  # the limits (inf: none)
        "step": "1",  # torque_rate_max / rate_hz (inf: none)
        "initial_torque": "1",
        "delay": "1",  # d, as a float
    },
    scratch={
        "delay_line": "(delay + 1) * n",  # u_k at row k mod (d + 1)
        "pending": "pending",  # the controller states of the pending Euler step
    },
)
P, _, _, W = LAYOUT.slots
# before the first sample the builder applies saturation on this row (fjrun.build's
# initial states): its limits must be found at the same slot
if P.tau_max != saturation.P.tau_max:
    raise RuntimeError("held.LAYOUT: tau_max must take saturation's slot")


def pack(spec, n: int, pending: int) -> Packed:
    """``pending``: floats for the Euler step's pending controller states."""
    imp = spec.implementation
    lim = (per_joint(spec.plant.tau_max, n, "plant.tau_max") if spec.plant.tau_max is not None
           else [np.inf] * n)
    rate = float(imp.rate_hz)
    step = imp.torque_rate_max / rate if imp.torque_rate_max is not None else np.inf
    params = np.array(lim + [step, imp.initial_torque, float(imp.delay_samples)])
    dims = {"delay": imp.delay_samples, "pending": pending}
    return Packed(params=params, work=LAYOUT.size("scratch", n=n, **dims), dims=dims)


@jit
def sample(k, x, y, w, it, fp, b):
    """Sample k: from y[tau_cmd] the held u, tau, tau_cmd (x updated in place)."""
    n = it[IT_N]
    LIM = it[b + P.tau_max]
    ring = it[b + W.delay_line]
    xh = it[IT_XHOLD]
    step = fp[it[b + P.step]]
    tau0 = fp[it[b + P.initial_torque]]
    d = int(fp[it[b + P.delay]])
    for i in range(n):
        lim = fp[LIM + i]
        cmd = y[Y_TAUCMD * n + i]
        u = min(max(cmd, -lim), lim)
        w[ring + (k % (d + 1)) * n + i] = u
        v = w[ring + ((k - d) % (d + 1)) * n + i] if k >= d else tau0
        prev = x[xh + HOLD_TAU * n + i] if k > 0 else tau0
        if v - prev > step:
            tau = prev + step
        elif v - prev < -step:
            tau = prev - step
        else:
            tau = v
        tau = min(max(tau, -lim), lim)
        x[xh + HOLD_U * n + i] = u
        x[xh + HOLD_TAU * n + i] = tau
        x[xh + HOLD_CMD * n + i] = cmd


@jit(inline=True)
def apply(t, x, y, w, it, fp, b):
    """The controller's own held u in y[tau], the held command in y[tau_cmd]."""
    n = it[IT_N]
    xh = it[IT_XHOLD]
    for i in range(n):
        y[Y_TAU * n + i] = x[xh + HOLD_U * n + i]
        y[Y_TAUCMD * n + i] = x[xh + HOLD_CMD * n + i]
