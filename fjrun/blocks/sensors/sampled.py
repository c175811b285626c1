"""Sampled measurement: encoders read at the sample instants, quantised,
noisy, held between samples (zero-order hold).

At sample k (``sample``, called by the per-sample update fjrun.blocks.sampled):

    q_meas = Q(q + n_k),  Q(v) = delta round(v / delta) (ties away from zero, as
    Simulink's Quantizer; ``quantisation = "floor"``: delta floor(v / delta)),
    delta = 2 pi / counts for the link, 2 pi / (counts r) for the motor through the
    gear ratio r (0 counts: no quantisation),
    n_k the noise drawn for sample k (pre-drawn, fp[po + S_NOISE:], [k, 0] link,
    [k, 1] motor, n each);
    velocities: 'difference' (q_meas_k - q_meas_{k-1}) rate_hz (0 at k = 0) or
    'sampled' the true velocities at t_k.

The held measurement lives in the states hold.* (fjrun.blocks.layout HOLD_MEAS);
``measure`` copies it to w[it[IT_WMEAS]:] on every evaluation, velocities NaN
for a controller that declares it does not read them (as the ideal sensor).
Parameters at fp[po:]: rate, delta_link, delta_motor, velocity mode, noise on,
quantisation mode, then the noise table.
"""

from __future__ import annotations

import math

import numpy as np

from fjrun._jit import jit
from fjrun.blocks.layout import B_EXTRA, B_PO, B_XO, HOLD_MEAS, IT_N, IT_PLANT, IT_WMEAS, IT_XHOLD
from fjrun.blocks.types import Packed

KIND = "sampled"
Spec = None  # selected by the [implementation] table (fjrun.spec.Implementation)
EX_VELOCITIES = 0
INTS = ("velocities",)
S_RATE, S_DL, S_DM, S_VEL, S_NOISE_ON, S_FLOOR = 0, 1, 2, 3, 4, 5
S_NOISE = 6
VEL_DIFFERENCE, VEL_SAMPLED = 0, 1


def pack(spec, n: int, velocities: bool, samples: int) -> Packed:
    """Parameters of spec.implementation; noise drawn once from
    numpy.random.default_rng(seed).standard_normal((samples, 2, n)), [k, 0] scaled
    by link_noise, [k, 1] by motor_noise (drawn only when a noise is on)."""
    imp = spec.implementation
    head = np.zeros(S_NOISE)
    head[S_RATE] = float(imp.rate_hz)
    head[S_DL] = 2.0 * np.pi / imp.link_counts if imp.link_counts else 0.0
    head[S_DM] = (2.0 * np.pi / (imp.motor_counts * imp.motor_gear_ratio)
                  if imp.motor_counts else 0.0)
    head[S_FLOOR] = 1.0 if imp.quantisation == "floor" else 0.0
    head[S_VEL] = VEL_SAMPLED if imp.velocity == "sampled" else VEL_DIFFERENCE
    noise = np.zeros(0)
    if imp.link_noise > 0 or imp.motor_noise > 0:
        head[S_NOISE_ON] = 1.0
        z = np.random.default_rng(imp.seed).standard_normal((samples, 2, n))
        z[:, 0, :] *= imp.link_noise
        z[:, 1, :] *= imp.motor_noise
        noise = z.ravel()
    return Packed(params=np.concatenate([head, noise]), ints=[int(velocities)])


@jit(inline=True)
def quantise(v, delta, floor):
    """delta * round(v / delta), ties away from zero (Simulink's Quantizer), or with
    ``floor`` delta * floor(v / delta) (an incremental encoder's count); delta 0: v."""
    if delta <= 0.0:
        return v
    r = v / delta
    if floor:
        return delta * math.floor(r)
    return delta * (math.floor(r + 0.5) if r >= 0.0 else -math.floor(-r + 0.5))


@jit
def sample(k, x, it, fp, b):
    """The measurement of sample k into the held states (x is updated in place)."""
    n = it[IT_N]
    xo = it[it[IT_PLANT] + B_XO]
    xh = it[IT_XHOLD] + HOLD_MEAS * n
    po = it[b + B_PO]
    rate = fp[po + S_RATE]
    noisy = fp[po + S_NOISE_ON] != 0.0
    on = po + S_NOISE
    for i in range(n):
        ql = x[xo + i]
        qr = x[xo + 2 * n + i]
        if noisy:
            ql += fp[on + (2 * k) * n + i]
            qr += fp[on + (2 * k + 1) * n + i]
        fl = fp[po + S_FLOOR] != 0.0
        ql = quantise(ql, fp[po + S_DL], fl)
        qr = quantise(qr, fp[po + S_DM], fl)
        if int(fp[po + S_VEL]) == VEL_SAMPLED:
            dql = x[xo + n + i]
            dqr = x[xo + 3 * n + i]
        elif k == 0:
            dql = 0.0
            dqr = 0.0
        else:  # backward difference against the previous sample's held positions
            dql = (ql - x[xh + i]) * rate
            dqr = (qr - x[xh + 2 * n + i]) * rate
        x[xh + i] = ql
        x[xh + n + i] = dql
        x[xh + 2 * n + i] = qr
        x[xh + 3 * n + i] = dqr


@jit(inline=True)
def measure(t, x, y, w, it, fp, b):
    n = it[IT_N]
    xh = it[IT_XHOLD] + HOLD_MEAS * n
    om = it[IT_WMEAS]
    vel = it[b + B_EXTRA + EX_VELOCITIES] != 0
    for i in range(n):
        w[om + i] = x[xh + i]
        w[om + n + i] = x[xh + n + i] if vel else np.nan
        w[om + 2 * n + i] = x[xh + 2 * n + i]
        w[om + 3 * n + i] = x[xh + 3 * n + i] if vel else np.nan
