"""Sampled measurement: encoders read at the sample instants, quantised,
noisy, held between samples (zero-order hold).

At sample k (``sample``, called by the per-sample update fjrun.blocks.sampled):

    q_meas = Q(q + n_k),  Q(v) = delta round(v / delta) (ties away from zero, as
    Simulink's Quantizer; ``quantisation = "floor"``: delta floor(v / delta)),
    delta = 2 pi / counts for the link, 2 pi / (counts r) for the motor through the
    gear ratio r (0 counts: no quantisation),
    n_k the noise drawn for sample k (pre-drawn: the parameters' noise table, [k, 0]
    link, [k, 1] motor, n each);
    velocities: 'difference' (q_meas_k - q_meas_{k-1}) rate_hz (0 at k = 0) or
    'sampled' the true velocities at t_k.

The held measurement lives in the states hold.* (fjrun.blocks.layout HOLD_MEAS, its
rows in the measurement's order M_*); ``measure`` copies it to w[it[IT_WMEAS]:] on
every evaluation, velocities NaN for a controller that declares it does not read
them (as the ideal sensor). Parameters (:data:`LAYOUT`): rate, delta_link,
delta_motor, velocity mode, noise on, quantisation mode (one float each), then the
noise table (``noise_samples`` x 2 x n; none without noise).
"""

from __future__ import annotations

import math

import numpy as np

from fjrun._jit import jit
from fjrun.blocks.fields import Layout
from fjrun.blocks.layout import (
    B_EXTRA,
    HOLD_MEAS,
    IT_N,
    IT_PLANT,
    IT_WMEAS,
    IT_XHOLD,
    M_DQ_LINK,
    M_DQ_MOTOR,
    M_Q_LINK,
    M_Q_MOTOR,
)
from fjrun.blocks.plants import flexible
from fjrun.blocks.types import Packed

KIND = "sampled"
Spec = None  # selected by the [implementation] table (fjrun.spec.Implementation)
EX_VELOCITIES = 0
INTS = ("velocities",)
LAYOUT = Layout(INTS, params={
    "rate": "1",  # rate_hz
    "delta_link": "1",  # the link encoder's step (0: not quantised)
    "delta_motor": "1",  # the motor encoder's step on q_r (0: not quantised)
    "velocity": "1",  # VEL_DIFFERENCE or VEL_SAMPLED
    "noise_on": "1",  # 1.0 when a noise is drawn
    "floor": "1",  # 1.0: quantisation = "floor"
    "noise": "noise_samples * 2 * n",  # [k, 0] link, [k, 1] motor
})
P, _, _, _ = LAYOUT.slots
PLANT_X = flexible.LAYOUT.slots[1]  # the plant's states, read from the plant's row
VEL_DIFFERENCE, VEL_SAMPLED = 0, 1


def pack(spec, n: int, velocities: bool, samples: int) -> Packed:
    """Parameters of spec.implementation; noise drawn once from
    numpy.random.default_rng(seed).standard_normal((samples, 2, n)), [k, 0] scaled
    by link_noise, [k, 1] by motor_noise (drawn only when a noise is on)."""
    imp = spec.implementation
    at = LAYOUT.offsets("params", n=n, noise_samples=0)
    head = np.zeros(at["noise"])
    head[at["rate"]] = float(imp.rate_hz)
    head[at["delta_link"]] = 2.0 * np.pi / imp.link_counts if imp.link_counts else 0.0
    head[at["delta_motor"]] = (2.0 * np.pi / (imp.motor_counts * imp.motor_gear_ratio)
                               if imp.motor_counts else 0.0)
    head[at["floor"]] = 1.0 if imp.quantisation == "floor" else 0.0
    head[at["velocity"]] = VEL_SAMPLED if imp.velocity == "sampled" else VEL_DIFFERENCE
    noise = np.zeros(0)
    noisy = imp.link_noise > 0 or imp.motor_noise > 0
    if noisy:
        head[at["noise_on"]] = 1.0
        z = np.random.default_rng(imp.seed).standard_normal((samples, 2, n))
        z[:, 0, :] *= imp.link_noise
        z[:, 1, :] *= imp.motor_noise
        noise = z.ravel()
    return Packed(params=np.concatenate([head, noise]), ints=[int(velocities)],
                  dims={"noise_samples": samples if noisy else 0})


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
    pb = it[IT_PLANT]
    QL, DQL = it[pb + PLANT_X.q_link], it[pb + PLANT_X.dq_link]
    QR, DQR = it[pb + PLANT_X.q_motor], it[pb + PLANT_X.dq_motor]
    xh = it[IT_XHOLD] + HOLD_MEAS * n
    rate = fp[it[b + P.rate]]
    noisy = fp[it[b + P.noise_on]] != 0.0
    on = it[b + P.noise]
    DL, DM = it[b + P.delta_link], it[b + P.delta_motor]
    FLOOR, VEL = it[b + P.floor], it[b + P.velocity]
    for i in range(n):
        ql = x[QL + i]
        qr = x[QR + i]
        if noisy:  # the noise table's [k, 0, i] and [k, 1, i]
            ql += fp[on + (2 * k) * n + i]
            qr += fp[on + (2 * k + 1) * n + i]
        fl = fp[FLOOR] != 0.0
        ql = quantise(ql, fp[DL], fl)
        qr = quantise(qr, fp[DM], fl)
        if int(fp[VEL]) == VEL_SAMPLED:
            dql = x[DQL + i]
            dqr = x[DQR + i]
        elif k == 0:
            dql = 0.0
            dqr = 0.0
        else:  # backward difference against the previous sample's held positions
            dql = (ql - x[xh + M_Q_LINK * n + i]) * rate
            dqr = (qr - x[xh + M_Q_MOTOR * n + i]) * rate
        x[xh + M_Q_LINK * n + i] = ql
        x[xh + M_DQ_LINK * n + i] = dql
        x[xh + M_Q_MOTOR * n + i] = qr
        x[xh + M_DQ_MOTOR * n + i] = dqr


@jit(inline=True)
def measure(t, x, y, w, it, fp, b):
    """The held measurement into w[it[IT_WMEAS]:] (velocities NaN unless measured)."""
    n = it[IT_N]
    xh = it[IT_XHOLD] + HOLD_MEAS * n
    om = it[IT_WMEAS]
    vel = it[b + B_EXTRA + EX_VELOCITIES] != 0
    for i in range(n):
        w[om + M_Q_LINK * n + i] = x[xh + M_Q_LINK * n + i]
        w[om + M_DQ_LINK * n + i] = x[xh + M_DQ_LINK * n + i] if vel else np.nan
        w[om + M_Q_MOTOR * n + i] = x[xh + M_Q_MOTOR * n + i]
        w[om + M_DQ_MOTOR * n + i] = x[xh + M_DQ_MOTOR * n + i] if vel else np.nan
