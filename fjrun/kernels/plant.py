"""Flexible-joint manipulator dynamics, n joints (1), (2):

    D(q_l) ddq_l + C(q_l, dq_l) dq_l + G(q_l) + K (q_l - q_r) = tau_dl
    J ddq_r - K (q_l - q_r) = tau + tau_dr

K and J are diagonal (one row each in the parameter table). D, C, G depend on
the plant kind; the single-link benchmark (58) has D constant, C = 0 and
G = m g l sin(q_l). A new arm adds a branch to each of mass_matrix, coriolis
and gravity (and parameter rows if it needs them).
"""

from __future__ import annotations

import math

import numpy as np

from fjrun._jit import jit
from fjrun.kernels.layout import P_D, P_G, P_J, P_K, P_L, P_M, P_TAUMAX


@jit
def mass_matrix(kind, pp, q, M):
    """M[:, :] = D(q)."""
    n = q.shape[0]
    for i in range(n):
        for j in range(n):
            M[i, j] = 0.0
        M[i, i] = pp[P_D, i]


@jit
def coriolis(kind, pp, q, dq, out):
    """out = C(q, dq) dq (zero for the single link)."""
    for i in range(q.shape[0]):
        out[i] = 0.0


@jit
def gravity(kind, pp, q, out):
    """out = G(q)."""
    for i in range(q.shape[0]):
        out[i] = pp[P_M, i] * pp[P_G, i] * pp[P_L, i] * math.sin(q[i])


@jit
def solve_small(M, b, out):
    """out = M^-1 b by Gaussian elimination with partial pivoting (n is small)."""
    n = b.shape[0]
    if n == 1:
        out[0] = b[0] / M[0, 0]
        return
    A = M.copy()
    r = b.copy()
    for c in range(n):
        p = c
        for i in range(c + 1, n):
            if abs(A[i, c]) > abs(A[p, c]):
                p = i
        if p != c:
            for j in range(n):
                A[c, j], A[p, j] = A[p, j], A[c, j]
            r[c], r[p] = r[p], r[c]
        for i in range(c + 1, n):
            f = A[i, c] / A[c, c]
            for j in range(c, n):
                A[i, j] -= f * A[c, j]
            r[i] -= f * r[c]
    for i in range(n - 1, -1, -1):
        s = r[i]
        for j in range(i + 1, n):
            s -= A[i, j] * out[j]
        out[i] = s / A[i, i]


@jit
def matvec(M, v, out):
    n = v.shape[0]
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += M[i, j] * v[j]
        out[i] = s


@jit
def plant_deriv(kind, pp, q_l, dq_l, q_r, dq_r, tau, tau_dl, tau_dr, dx):
    """dx[:4n] = d/dt (q_l, dq_l, q_r, dq_r) of the true plant (1)-(2)."""
    n = q_l.shape[0]
    M = np.empty((n, n))
    mass_matrix(kind, pp, q_l, M)
    c = np.empty(n)
    coriolis(kind, pp, q_l, dq_l, c)
    g = np.empty(n)
    gravity(kind, pp, q_l, g)
    rhs = np.empty(n)
    for i in range(n):
        rhs[i] = tau_dl[i] - c[i] - g[i] - pp[P_K, i] * (q_l[i] - q_r[i])
    acc = np.empty(n)
    solve_small(M, rhs, acc)
    for i in range(n):
        dx[i] = dq_l[i]
        dx[n + i] = acc[i]
        dx[2 * n + i] = dq_r[i]
        dx[3 * n + i] = (tau[i] + tau_dr[i] + pp[P_K, i] * (q_l[i] - q_r[i])) / pp[P_J, i]


@jit
def saturate(pp, sat_on, tau_cmd, tau):
    """tau = tau_cmd clipped to +-tau_max where saturation is on."""
    for i in range(tau_cmd.shape[0]):
        t = tau_cmd[i]
        if sat_on:
            lim = pp[P_TAUMAX, i]
            t = min(max(t, -lim), lim)
        tau[i] = t


@jit
def energy(kind, pp, q_l, dq_l, q_r, dq_r):
    """Kinetic + spring + gravity energy of the unforced plant [J]."""
    n = q_l.shape[0]
    M = np.empty((n, n))
    mass_matrix(kind, pp, q_l, M)
    Mv = np.empty(n)
    matvec(M, dq_l, Mv)
    e = 0.0
    for i in range(n):
        e += 0.5 * dq_l[i] * Mv[i] + 0.5 * pp[P_J, i] * dq_r[i] ** 2
        e += 0.5 * pp[P_K, i] * (q_l[i] - q_r[i]) ** 2
        e += pp[P_M, i] * pp[P_G, i] * pp[P_L, i] * (1.0 - math.cos(q_l[i]))
    return e
