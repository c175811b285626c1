"""An independent NumPy + scipy model of the sampled-data loop, for the tests.

Written from the semantics in fjrun.spec.Implementation (ZOH, delay line,
quantiser rounding to the nearest multiple of 2 pi / counts, ties away from zero,
per-sample Gaussian noise from numpy.random.default_rng(seed) drawn as
standard_normal((samples, 2, joints)), rate limiter, saturation), with the
standard DSC of the single-link benchmark written from the paper's formulas. It
shares no code with fjrun's kernels. The plant (and, for ``exact``, the
controller) is integrated between samples by scipy's DOP853 at tight tolerances.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

m, l, g, k, D, J = 2.0, 1.0, 9.81, 10.0, 2.0, 0.5
GAINS = dict(a2=0.01, a3=0.01, a4=0.01, e1=5.0, e2=45.0, e3=25.0, e4=5.0)


def dsc_parts(t, meas, xc, a2, a3, a4, e1, e2, e3, e4):
    """(dxc, tau_cmd, (x2d, x3d, x4d)) of the standard DSC on a measurement
    (q_l, dq_l, q_r, dq_r) with q_ld = sin t."""
    x1, x2, x3, x4 = meas
    x2f, x3f, x4f = xc
    S1 = x1 - np.sin(t)
    x2d = -e1 * S1 + np.cos(t)
    dx2f = (x2d - x2f) / a2
    S2 = x2 - x2f
    x3d = x1 + (D * (dx2f - e2 * S2) + m * g * l * np.sin(x1)) / k
    dx3f = (x3d - x3f) / a3
    S3 = x3 - x3f
    x4d = -e3 * S3 + dx3f
    dx4f = (x4d - x4f) / a4
    S4 = x4 - x4f
    tau = J * (dx4f - e4 * S4) - k * (x1 - x3)
    return np.array([dx2f, dx3f, dx4f]), tau, (x2d, x3d, x4d)


def plant_rhs(x, tau, B=0.0, fc=0.0, v_eps=0.01):
    x1, x2, x3, x4 = x
    return np.array([x2, (-m * g * l * np.sin(x1) - k * (x1 - x3)) / D, x4,
                     (tau + k * (x1 - x3) - B * x4 - fc * np.tanh(x4 / v_eps)) / J])


def quantise(v, counts):
    if not counts:
        return v
    d = 2 * np.pi / counts
    r = v / d
    return d * (np.floor(r + 0.5) if r >= 0 else -np.floor(-r + 0.5))


def run(t_end, rate, discretization="euler", delay=0, link_counts=0, motor_counts=0,
        link_noise=0.0, motor_noise=0.0, seed=0, rate_max=None, tau_max=None, tau0=0.0,
        velocity="difference"):
    """Samples k = 0..K-1; returns dict of arrays per sample: t, q_meas, qm_meas,
    tau_cmd, tau (applied), and the true state x at each sample (before the update)."""
    h = 1.0 / rate
    K = int(np.ceil(t_end * rate - 1e-9))
    noise = None
    if link_noise > 0 or motor_noise > 0:
        noise = np.random.default_rng(seed).standard_normal((K, 2, 1))
        noise[:, 0] *= link_noise
        noise[:, 1] *= motor_noise
    sat = (lambda v: min(max(v, -tau_max), tau_max)) if tau_max else (lambda v: v)
    x = np.zeros(4)
    # filters start at their inputs (x_if(0) = x_id(0)), from the true initial state
    xc = np.zeros(3)
    for i in range(3):
        xc[i] = dsc_parts(0.0, x, xc, **GAINS)[2][i]
    line = []
    prev_tau = tau0
    prev_q = None
    out = {key: [] for key in ("t", "x", "q_meas", "qm_meas", "tau_cmd", "tau", "xc")}
    for kk in range(K):
        t = kk / rate
        ql, qr = x[0], x[2]
        if noise is not None:
            ql += noise[kk, 0, 0]
            qr += noise[kk, 1, 0]
        ql, qr = quantise(ql, link_counts), quantise(qr, motor_counts)
        if velocity == "sampled":
            dql, dqr = x[1], x[3]
        elif prev_q is None:
            dql = dqr = 0.0
        else:
            dql, dqr = (ql - prev_q[0]) * rate, (qr - prev_q[1]) * rate
        prev_q = (ql, qr)
        meas = np.array([ql, dql, qr, dqr])
        dxc, cmd, _ = dsc_parts(t, meas, xc, **GAINS)
        u = sat(cmd)
        line.append(u)
        v = line[kk - delay] if kk >= delay else tau0
        step = np.inf if rate_max is None else rate_max * h
        tau = sat(prev_tau + min(max(v - prev_tau, -step), step))
        prev_tau = tau
        for key, val in (("t", t), ("x", x.copy()), ("q_meas", ql), ("qm_meas", qr),
                         ("tau_cmd", cmd), ("tau", tau), ("xc", xc.copy())):
            out[key].append(val)
        t_next = min((kk + 1) / rate, t_end)
        if discretization == "euler":
            sol = solve_ivp(lambda s, z, tau=tau: plant_rhs(z, tau), (t, t_next), x, method="DOP853",
                            rtol=1e-12, atol=1e-12)
            x = sol.y[:, -1]
            xc = xc + h * dxc
        else:
            def f(s, z, meas=meas, tau=tau, t_k=t):  # every controller input held
                return np.concatenate([plant_rhs(z[:4], tau),
                                       dsc_parts(t_k, meas, z[4:], **GAINS)[0]])

            sol = solve_ivp(f, (t, t_next), np.concatenate([x, xc]), method="DOP853",
                            rtol=1e-12, atol=1e-12)
            x, xc = sol.y[:4, -1], sol.y[4:, -1]
    return {key: np.array(v) for key, v in out.items()}
