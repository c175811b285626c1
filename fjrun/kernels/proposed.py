"""The paper's scheme (Jia 2023, eqs. (13)-(33)), n joints.

Controller states xc = [z1, z2, z3, z4, x3f, x4f, tau_f, W_l (N_l x n), W_r (N_r x n)];
signals yc = [q_link_hat, dq_link_hat, q_motor_hat, dq_motor_hat, tau_l, x3d, x4d,
S3, S4, E_link_hat, E_motor_hat, tau_f] (n each), then |W_l|_F, |W_r|_F.

Only the measured positions x1, x3 are used, except with ``reading = true``,
where the adaptive laws (25), (33) and the x~4 term of (32) take the true
velocities x2, x4 as the paper writes them. In the default ``surrogate``
reading the caller passes NaN for x2, x4: any use would poison the run.
"""

from __future__ import annotations

import math

import numpy as np

from fjrun._jit import jit
from fjrun.kernels.layout import IP_N, IP_NL, IP_NR, IP_PLANT, IP_RBF, IP_READING, IP_SAT, P_J, P_K
from fjrun.kernels.plant import coriolis, gravity, mass_matrix, matvec, saturate, solve_small

# parameter rows of cp
(H1, KAPPA_L, H3, KAPPA_R, ALPHA3, ALPHA4, ETA3, ETA4, F_L, ETA_L, F_R, ETA_R, KP, KD,
 TAU_FILTER, WIDTH_L, WIDTH_R) = range(17)
ROWS = 17
STATES = ("z1", "z2", "z3", "z4", "x3f", "x4f", "tau_f")  # then W_link, W_motor
SIGNALS = ("q_link_hat", "dq_link_hat", "q_motor_hat", "dq_motor_hat", "tau_l", "x3d",
           "x4d", "S3", "S4", "E_link_hat", "E_motor_hat", "tau_f")
SCALAR_SIGNALS = ("W_link_norm", "W_motor_norm")


@jit
def rbf(xin, centres, width, psi):
    """psi_j = exp(-|x - c_j|^2 / (2 b^2)), Gaussian RBF layer."""
    inv = 1.0 / (2.0 * width * width)
    for j in range(centres.shape[0]):
        d2 = 0.0
        for k in range(xin.shape[0]):
            d = xin[k] - centres[j, k]
            d2 += d * d
        psi[j] = math.exp(-d2 * inv)


@jit
def net_out(W, psi, n, out):
    """out = W^T psi, W stored row-major as (nodes x n)."""
    for i in range(n):
        out[i] = 0.0
    for j in range(psi.shape[0]):
        for i in range(n):
            out[i] += W[j * n + i] * psi[j]


@jit
def proposed(t, x1, x2, x3, x4, qd, dqd, ddqd, xc, dxc, yc, tau_cmd, tau, ip, pn, cp, cl, cr):
    n = ip[IP_N]
    kind = ip[IP_PLANT]
    nl = ip[IP_NL]
    nr = ip[IP_NR]
    use_nn = ip[IP_RBF] != 0
    true_reading = ip[IP_READING] != 0
    z1 = xc[0:n]
    z2 = xc[n : 2 * n]
    z3 = xc[2 * n : 3 * n]
    z4 = xc[3 * n : 4 * n]
    x3f = xc[4 * n : 5 * n]
    x4f = xc[5 * n : 6 * n]
    tauf = xc[6 * n : 7 * n]
    ow = 7 * n
    Wl = xc[ow : ow + nl * n]
    Wr = xc[ow + nl * n : ow + (nl + nr) * n]
    K = pn[P_K]
    J = pn[P_J]

    # (14), (19) observer outputs from measured positions only
    xt1 = x1 - z1
    xh2 = z2 + cp[KAPPA_L] * xt1
    xt3 = x3 - z3
    xh4 = z4 + cp[KAPPA_R] * xt3

    # RBF networks: x^l = (x1, x^2, x3), x^r = (x1, x3, x^4, tau_f)
    El = np.zeros(n)
    Er = np.zeros(n)
    psil = np.zeros(nl)
    psir = np.zeros(nr)
    if use_nn:
        inl = np.concatenate((x1, xh2, x3))
        rbf(inl, cl, cp[WIDTH_L, 0], psil)
        net_out(Wl, psil, n, El)
        inr = np.concatenate((x1, x3, xh4, tauf))
        rbf(inr, cr, cp[WIDTH_R, 0], psir)
        net_out(Wr, psir, n, Er)

    # (24) rigid-link law with NN compensation: the "virtually applied torque"
    M = np.empty((n, n))
    mass_matrix(kind, pn, x1, M)
    c = np.empty(n)
    coriolis(kind, pn, x1, xh2, c)
    g = np.empty(n)
    gravity(kind, pn, x1, g)
    v = np.empty(n)
    matvec(M, ddqd - cp[KP] * (x1 - qd) - cp[KD] * (xh2 - dqd), v)
    tau_l = v + c + g + El
    # (26) desired motor position
    x3d = x1 + tau_l / K
    # (27)-(28) first DSC filter and surface
    dx3f = (x3d - x3f) / cp[ALPHA3]
    S3 = x3 - x3f
    # (29) virtual motor velocity
    x4d = -cp[ETA3] * S3 + dx3f
    # (30)-(31) second DSC filter and surface (on the estimate x^4)
    dx4f = (x4d - x4f) / cp[ALPHA4]
    S4 = xh4 - x4f

    # adaptation errors: the paper's x~2, x~4 or their measurable stand-ins
    if true_reading:
        e2 = x2 - xh2
        e4 = x4 - xh4
    else:
        e2 = cp[H1] * xt1
        e4 = cp[H3] * xt3
    H4 = 1.0 + cp[KAPPA_R] * cp[H3] * J

    # (32) motor torque; in the surrogate reading e4 - H3 x~3 = 0, the unmeasured term drops
    for i in range(n):
        tau_cmd[i] = (
            -K[i] * (x1[i] - x3[i])
            - H4[i] * xt3[i]
            - J[i] * cp[KAPPA_R, i] * (e4[i] - cp[H3, i] * xt3[i])
            + Er[i]
            + J[i] * (dx4f[i] - cp[ETA4, i] * S4[i])
        )
    saturate(pn, ip[IP_SAT] != 0, tau_cmd, tau)

    # (13) link observer: D dz2 = K (x3 - x1) + H2 x~1 - C x^2 - G - W_l^T psi
    H2xt1 = np.empty(n)
    matvec(M, cp[KAPPA_L] * cp[H1] * xt1, H2xt1)
    H2xt1 += xt1
    rhs = K * (x3 - x1) + H2xt1 - c - g - El
    dz2 = np.empty(n)
    solve_small(M, rhs, dz2)
    # (18) motor observer: J dz4 = tau + H4 x~3 + K (x1 - x3) - W_r^T psi
    dz4 = (tau + H4 * xt3 + K * (x1 - x3) - Er) / J

    dxc[0:n] = xh2 + cp[H1] * xt1
    dxc[n : 2 * n] = dz2
    dxc[2 * n : 3 * n] = xh4 + cp[H3] * xt3
    dxc[3 * n : 4 * n] = dz4
    dxc[4 * n : 5 * n] = dx3f
    dxc[5 * n : 6 * n] = dx4f
    # low-pass filter tau -> tau_f breaking the algebraic loop through x^r
    dxc[6 * n : 7 * n] = (tau - tauf) / cp[TAU_FILTER]
    # (25), (33) adaptive laws with sigma-modification
    nw = 0.0
    for j in range(nl):
        for i in range(n):
            w = Wl[j * n + i]
            dxc[ow + j * n + i] = -cp[F_L, i] * (psil[j] * e2[i] + cp[ETA_L, i] * w) if use_nn else 0.0
            nw += w * w
    nwr = 0.0
    o2 = ow + nl * n
    for j in range(nr):
        for i in range(n):
            w = Wr[j * n + i]
            dxc[o2 + j * n + i] = -cp[F_R, i] * (psir[j] * e4[i] + cp[ETA_R, i] * w) if use_nn else 0.0
            nwr += w * w

    for k, s in enumerate((z1, xh2, z3, xh4, tau_l, x3d, x4d, S3, S4, El, Er, tauf)):
        yc[k * n : (k + 1) * n] = s
    yc[12 * n] = math.sqrt(nw)
    yc[12 * n + 1] = math.sqrt(nwr)
