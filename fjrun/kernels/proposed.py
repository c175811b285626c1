"""The paper's scheme (Jia 2023, eqs. (13)-(33)), n joints.

Controller states xc = [z1, z2, z3, z4, x3f, x4f, tau_f, W_l (N_l x n), W_r (N_r x n)];
signals yc = [q_link_hat, dq_link_hat, q_motor_hat, dq_motor_hat, tau_l, x3d, x4d,
S3, S4, E_link_hat, E_motor_hat, tau_f] (n each), then |W_l|_F, |W_r|_F.

Only the measured positions x1, x3 are used, except with ``reading = true``,
where the adaptive laws (25), (33) and the x~4 term of (32) take the true
velocities x2, x4 as the paper writes them. In the default ``surrogate``
reading the closed loop hands the controller NaN for x2, x4: any use would
poison the run.

Hot path: ``proposed_ws`` works on the whole state/signal/scratch arrays with
offsets (no array views, nothing allocated); ``proposed`` wraps it for
separate vectors.
"""

from __future__ import annotations

import math

import numpy as np

from fjrun._jit import jit
from fjrun.kernels.layout import (
    IP_N,
    IP_NL,
    IP_NR,
    IP_PLANT,
    IP_RBF,
    IP_READING,
    IP_SAMPLED,
    IP_SAT,
    IP_WHOLD,
    P_J,
    P_K,
    SAMPLED_EXACT,
    Y_COMMON,
    Y_DQREF,
    Y_QREF,
    Y_TAU,
    Y_TAUCMD,
)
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
def rbf(xin, oin, m, centres, width, psi, op):
    """psi_j = exp(-|x - c_j|^2 / (2 b^2)), Gaussian RBF layer; x = xin[oin : oin + m]."""
    inv = 1.0 / (2.0 * width * width)
    for j in range(centres.shape[0]):
        d2 = 0.0
        for k in range(m):
            d = xin[oin + k] - centres[j, k]
            d2 += d * d
        a = d2 * inv
        # exp(-a) is below the smallest normal double for a > 708: return the 0 it
        # rounds to without glibc's slow underflow path (errno, ~10x the cost)
        psi[op + j] = math.exp(-a) if a < 708.0 else 0.0


@jit
def net_out(W, oW, psi, op, nodes, n, out, o):
    """out = W^T psi, W stored row-major as (nodes x n) at W[oW:]."""
    for i in range(n):
        out[o + i] = 0.0
    for j in range(nodes):
        for i in range(n):
            out[o + i] += W[oW + j * n + i] * psi[op + j]


def work_size(n, nl, nr):
    """Scratch floats proposed_ws needs beyond w[0 : 3n] (see closed_loop)."""
    return 2 * n * n + 18 * n + nl + nr


@jit
def proposed(t, x1, x2, x3, x4, qd, dqd, ddqd, xc, dxc, yc, tau_cmd, tau, ip, pn, cp, cl, cr):
    """proposed_ws on separate vectors (for tests and inspection, not the hot path).

    x2, x4 are what the controller would see as velocities: the default reading
    must not use them.
    """
    n = ip[IP_N]
    nc = xc.shape[0]
    x = np.empty(4 * n + nc)
    for i in range(n):
        x[i] = x1[i]
        x[n + i] = np.nan  # the controller reads velocities only from w
        x[2 * n + i] = x3[i]
        x[3 * n + i] = np.nan
    for k in range(nc):
        x[4 * n + k] = xc[k]
    dx = np.zeros(4 * n + nc)
    ny = Y_COMMON * n + 12 * n + 2
    y = np.zeros(ny)
    w = np.empty(3 * n + 2 * n * n + 18 * n + ip[IP_NL] + ip[IP_NR])
    for i in range(n):
        y[Y_QREF * n + i] = qd[i]
        y[Y_DQREF * n + i] = dqd[i]
        w[i] = ddqd[i]
        w[n + i] = x2[i]
        w[2 * n + i] = x4[i]
    proposed_ws(t, x, dx, y, w, ip, pn, cp, cl, cr)
    for k in range(nc):
        dxc[k] = dx[4 * n + k]
    for k in range(12 * n + 2):
        yc[k] = y[Y_COMMON * n + k]
    for i in range(n):
        tau_cmd[i] = y[Y_TAUCMD * n + i]
        tau[i] = y[Y_TAU * n + i]


@jit
def proposed_ws(t, x, dx, y, w, ip, pn, cp, cl, cr):
    """Controller derivatives dx[4n:], signals and torque into their slots of y.

    x = [x1, x2, x3, x4 (n each), controller states]; only the positions x1, x3
    are read from x. q_ld, dq_ld are read from y; w[0:n] holds ddq_ld, w[n:2n]
    and w[2n:3n] the link and motor velocities as the controller sees them (NaN
    in the surrogate reading, so that any use would show); w[3n:] is scratch.
    Offsets, no slices, nothing allocated.
    """
    n = ip[IP_N]
    kind = ip[IP_PLANT]
    nl = ip[IP_NL]
    nr = ip[IP_NR]
    use_nn = ip[IP_RBF] != 0
    true_reading = ip[IP_READING] != 0
    X1, X3 = 0, 2 * n  # measured positions in x
    # controller states in x (and their derivatives in dx)
    Z1, Z2, Z3, Z4 = 4 * n, 5 * n, 6 * n, 7 * n
    X3F, X4F, TAUF = 8 * n, 9 * n, 10 * n
    WL = 11 * n
    WR = WL + nl * n
    # signals in y (see SIGNALS)
    yc = Y_COMMON * n
    QH1, XH2, QH3, XH4 = yc, yc + n, yc + 2 * n, yc + 3 * n
    TAUL, X3D, X4D, S3, S4 = yc + 4 * n, yc + 5 * n, yc + 6 * n, yc + 7 * n, yc + 8 * n
    EL, ER, YTAUF = yc + 9 * n, yc + 10 * n, yc + 11 * n
    QD, DQD, TAUCMD, TAU = Y_QREF * n, Y_DQREF * n, Y_TAUCMD * n, Y_TAU * n
    # w: given inputs, then scratch
    DDQD, V2, V4 = 0, n, 2 * n
    o = 3 * n
    XT1, XT3, E2, E4, C = o, o + n, o + 2 * n, o + 3 * n, o + 4 * n
    G, R, V, DZ2, RS = o + 5 * n, o + 6 * n, o + 7 * n, o + 8 * n, o + 9 * n
    INL = o + 10 * n
    INR = INL + 3 * n
    MM = INR + 4 * n
    AA = MM + n * n  # solve_small scratch, n^2 + n
    PSIL = AA + n * n + n
    PSIR = PSIL + nl

    for i in range(n):
        # (14), (19) observer outputs from measured positions only
        w[XT1 + i] = x[X1 + i] - x[Z1 + i]  # x~1 = x1 - z1
        y[XH2 + i] = x[Z2 + i] + cp[KAPPA_L, i] * w[XT1 + i]  # x^2 = z2 + kappa_l x~1
        w[XT3 + i] = x[X3 + i] - x[Z3 + i]  # x~3 = x3 - z3
        y[XH4 + i] = x[Z4 + i] + cp[KAPPA_R, i] * w[XT3 + i]  # x^4 = z4 + kappa_r x~3
        y[EL + i] = 0.0
        y[ER + i] = 0.0
    for j in range(nl + nr):
        w[PSIL + j] = 0.0

    # RBF networks: E^ = W^T psi(x^), x^l = (x1, x^2, x3), x^r = (x1, x3, x^4, tau_f)
    if use_nn:
        for i in range(n):
            w[INL + i] = x[X1 + i]
            w[INL + n + i] = y[XH2 + i]
            w[INL + 2 * n + i] = x[X3 + i]
            w[INR + i] = x[X1 + i]
            w[INR + n + i] = x[X3 + i]
            w[INR + 2 * n + i] = y[XH4 + i]
            w[INR + 3 * n + i] = x[TAUF + i]
        rbf(w, INL, 3 * n, cl, cp[WIDTH_L, 0], w, PSIL)
        net_out(x, WL, w, PSIL, nl, n, y, EL)
        rbf(w, INR, 4 * n, cr, cp[WIDTH_R, 0], w, PSIR)
        net_out(x, WR, w, PSIR, nr, n, y, ER)

    # (24) rigid-link law with NN compensation, the "virtually applied torque":
    # tau_l = D(x1) [ddq_ld - KP (x1 - q_ld) - KD (x^2 - dq_ld)] + C(x1, x^2) x^2 + G(x1) + W_l^T psi
    mass_matrix(kind, pn, x, X1, n, w, MM)
    coriolis(kind, pn, x, X1, y, XH2, n, w, C)
    gravity(kind, pn, x, X1, n, w, G)
    for i in range(n):
        w[R + i] = (w[DDQD + i] - cp[KP, i] * (x[X1 + i] - y[QD + i])
                    - cp[KD, i] * (y[XH2 + i] - y[DQD + i]))
    matvec(w, MM, w, R, n, w, V)
    for i in range(n):
        K = pn[P_K, i]
        J = pn[P_J, i]
        y[TAUL + i] = w[V + i] + w[C + i] + w[G + i] + y[EL + i]
        # (26) desired motor position x3d = x1 + K^-1 tau_l
        y[X3D + i] = x[X1 + i] + y[TAUL + i] / K
        # (27)-(28) first DSC filter alpha3 dx3f + x3f = x3d, surface S3 = x3 - x3f
        dx3f = (y[X3D + i] - x[X3F + i]) / cp[ALPHA3, i]
        y[S3 + i] = x[X3 + i] - x[X3F + i]
        # (29) virtual motor velocity x4d = -eta3 S3 + (x3d - x3f) / alpha3
        y[X4D + i] = -cp[ETA3, i] * y[S3 + i] + dx3f
        # (30)-(31) second DSC filter and surface S4 = x^4 - x4f (on the estimate x^4)
        dx4f = (y[X4D + i] - x[X4F + i]) / cp[ALPHA4, i]
        y[S4 + i] = y[XH4 + i] - x[X4F + i]
        dx[X3F + i] = dx3f
        dx[X4F + i] = dx4f
        # adaptation errors: the paper's x~2, x~4 or their measurable stand-ins H1 x~1, H3 x~3
        if true_reading:
            w[E2 + i] = w[V2 + i] - y[XH2 + i]
            w[E4 + i] = w[V4 + i] - y[XH4 + i]
        else:
            w[E2 + i] = cp[H1, i] * w[XT1 + i]
            w[E4 + i] = cp[H3, i] * w[XT3 + i]
        H4 = 1.0 + cp[KAPPA_R, i] * cp[H3, i] * J
        # (32) motor torque; in the surrogate reading e4 - H3 x~3 = 0, the unmeasured term drops
        y[TAUCMD + i] = (
            -K * (x[X1 + i] - x[X3 + i])
            - H4 * w[XT3 + i]
            - J * cp[KAPPA_R, i] * (w[E4 + i] - cp[H3, i] * w[XT3 + i])
            + y[ER + i]
            + J * (dx4f - cp[ETA4, i] * y[S4 + i])
        )
    saturate(pn, ip[IP_SAT] != 0, y, TAUCMD, y, TAU, n)
    if ip[IP_SAMPLED] == SAMPLED_EXACT:
        # sampled-data loop, 'exact': between samples the observer and the torque filter
        # see the torque the controller holds (fjrun.kernels.sampled, HOLD_U = 4)
        for i in range(n):
            y[TAU + i] = w[ip[IP_WHOLD] + 4 * n + i]

    # (13) link observer: D dz2 = K (x3 - x1) + H2 x~1 - C x^2 - G - W_l^T psi,
    # with H2 x~1 = x~1 + kappa_l h1 D x~1
    for i in range(n):
        w[R + i] = cp[KAPPA_L, i] * cp[H1, i] * w[XT1 + i]
    matvec(w, MM, w, R, n, w, V)
    for i in range(n):
        w[RS + i] = (pn[P_K, i] * (x[X3 + i] - x[X1 + i]) + w[XT1 + i] + w[V + i] - w[C + i]
                     - w[G + i] - y[EL + i])
    solve_small(w, MM, w, RS, n, w, DZ2, w, AA)
    for i in range(n):
        K = pn[P_K, i]
        J = pn[P_J, i]
        H4 = 1.0 + cp[KAPPA_R, i] * cp[H3, i] * J
        dx[Z1 + i] = y[XH2 + i] + cp[H1, i] * w[XT1 + i]  # (13) dz1 = x^2 + H1 x~1
        dx[Z2 + i] = w[DZ2 + i]
        dx[Z3 + i] = y[XH4 + i] + cp[H3, i] * w[XT3 + i]  # (18) dz3 = x^4 + H3 x~3
        # (18) motor observer: J dz4 = tau + H4 x~3 + K (x1 - x3) - W_r^T psi
        dx[Z4 + i] = (y[TAU + i] + H4 * w[XT3 + i] + K * (x[X1 + i] - x[X3 + i]) - y[ER + i]) / J
        # low-pass filter tau -> tau_f breaking the algebraic loop through x^r
        dx[TAUF + i] = (y[TAU + i] - x[TAUF + i]) / cp[TAU_FILTER, i]
    # (25), (33) adaptive laws with sigma-modification:
    # dW_l = -F_l (psi_l x~2^T + eta_l W_l), dW_r = -F_r (psi_r x~4^T + eta_r W_r)
    nw = 0.0
    for j in range(nl):
        for i in range(n):
            wv = x[WL + j * n + i]
            dx[WL + j * n + i] = (
                -cp[F_L, i] * (w[PSIL + j] * w[E2 + i] + cp[ETA_L, i] * wv) if use_nn else 0.0
            )
            nw += wv * wv
    nwr = 0.0
    for j in range(nr):
        for i in range(n):
            wv = x[WR + j * n + i]
            dx[WR + j * n + i] = (
                -cp[F_R, i] * (w[PSIR + j] * w[E4 + i] + cp[ETA_R, i] * wv) if use_nn else 0.0
            )
            nwr += wv * wv

    for i in range(n):
        y[QH1 + i] = x[Z1 + i]
        y[QH3 + i] = x[Z3 + i]
        y[YTAUF + i] = x[TAUF + i]
    y[yc + 12 * n] = math.sqrt(nw)
    y[yc + 12 * n + 1] = math.sqrt(nwr)
