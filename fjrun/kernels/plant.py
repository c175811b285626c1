"""Flexible-joint manipulator dynamics, n joints (1), (2):

    D(q_l) ddq_l + C(q_l, dq_l) dq_l + G(q_l) + K (q_l - q_r) = tau_dl
    J ddq_r - K (q_l - q_r) = tau + tau_dr - B dq_r - fc tanh(dq_r / v_eps)

K, J, B, fc are diagonal (one row each in the parameter table). D, C, G depend on
the plant kind; the single-link benchmark (58) has D constant, C = 0 and
G = m g l sin(q_l). A new arm adds a branch to each of mass_matrix, coriolis
and gravity (and parameter rows if it needs them).
"""

from __future__ import annotations

import math

import numpy as np

from fjrun._jit import jit
from fjrun.kernels.layout import (
    P_B,
    P_D,
    P_FC,
    P_G,
    P_J,
    P_K,
    P_L,
    P_M,
    P_TAUMAX,
    P_VEPS,
    Y_TAU,
    Y_TDL,
    Y_TDR,
)

# Kernels below take whole arrays plus offsets, never slices: in numba every
# array view costs tens of ns (reference counting), more than the arithmetic here.
# Matrices are flat row-major: M[oM + i * n + j].


@jit
def mass_matrix(kind, pp, q, oq, n, M, oM):
    """M = D(q), q = q[oq : oq + n]."""
    for i in range(n):
        for j in range(n):
            M[oM + i * n + j] = 0.0
        M[oM + i * n + i] = pp[P_D, i]


@jit
def coriolis(kind, pp, q, oq, v, ov, n, out, o):
    """out = C(q, v) v (zero for the single link)."""
    for i in range(n):
        out[o + i] = 0.0


@jit
def gravity(kind, pp, q, oq, n, out, o):
    """out = G(q); single link: m g l sin(q)."""
    for i in range(n):
        out[o + i] = pp[P_M, i] * pp[P_G, i] * pp[P_L, i] * math.sin(q[oq + i])


@jit
def matvec(M, oM, v, ov, n, out, o):
    """out = M v."""
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += M[oM + i * n + j] * v[ov + j]
        out[o + i] = s


@jit
def solve_small(M, oM, b, ob, n, out, o, A, oA):
    """out = M^-1 b, Gaussian elimination with partial pivoting (n is small).

    M and b are not modified; A[oA : oA + n * n + n] is scratch. out must not overlap b.
    """
    if n == 1:
        out[o] = b[ob] / M[oM]
        return
    r = oA + n * n
    for i in range(n * n):
        A[oA + i] = M[oM + i]
    for i in range(n):
        A[r + i] = b[ob + i]
    for c in range(n):
        p = c
        for i in range(c + 1, n):
            if abs(A[oA + i * n + c]) > abs(A[oA + p * n + c]):
                p = i
        if p != c:
            for j in range(n):
                A[oA + c * n + j], A[oA + p * n + j] = A[oA + p * n + j], A[oA + c * n + j]
            A[r + c], A[r + p] = A[r + p], A[r + c]
        for i in range(c + 1, n):
            f = A[oA + i * n + c] / A[oA + c * n + c]
            for j in range(c, n):
                A[oA + i * n + j] -= f * A[oA + c * n + j]
            A[r + i] -= f * A[r + c]
    for i in range(n - 1, -1, -1):
        s = A[r + i]
        for j in range(i + 1, n):
            s -= A[oA + i * n + j] * out[o + j]
        out[o + i] = s / A[oA + i * n + i]


PLANT_WORK = 2  # plant_deriv scratch: 2 n^2 + 5 n floats


@jit
def plant_deriv(kind, pp, x, y, dx, w, ow, n):
    """dx[:4n] = d/dt (q_l, dq_l, q_r, dq_r) of the true plant (1)-(2).

    x = [q_l, dq_l, q_r, dq_r, ...]; tau, tau_dl, tau_dr are read from their
    slots of y (Y_TAU, Y_TDL, Y_TDR); w[ow:] is scratch (2 n^2 + 5 n floats).
    """
    oM = ow
    oA = ow + n * n
    oc = ow + 2 * n * n + n  # after A's n*n + n (solve_small scratch)
    og = oc + n
    orhs = og + n
    oacc = orhs + n
    mass_matrix(kind, pp, x, 0, n, w, oM)
    coriolis(kind, pp, x, 0, x, n, n, w, oc)
    gravity(kind, pp, x, 0, n, w, og)
    for i in range(n):
        # (1): D ddq_l = tau_dl - C dq_l - G - K (q_l - q_r)
        w[orhs + i] = y[Y_TDL * n + i] - w[oc + i] - w[og + i] - pp[P_K, i] * (x[i] - x[2 * n + i])
    solve_small(w, oM, w, orhs, n, w, oacc, w, oA)
    for i in range(n):
        dx[i] = x[n + i]
        dx[n + i] = w[oacc + i]
        dx[2 * n + i] = x[3 * n + i]
        # (2): J ddq_r = tau + tau_dr + K (q_l - q_r) - B dq_r - fc tanh(dq_r / v_eps)
        acc = y[Y_TAU * n + i] + y[Y_TDR * n + i] + pp[P_K, i] * (x[i] - x[2 * n + i])
        if pp[P_B, i] != 0.0 or pp[P_FC, i] != 0.0:  # (the paper's plant has neither)
            v = x[3 * n + i]
            acc -= pp[P_B, i] * v + pp[P_FC, i] * math.tanh(v / pp[P_VEPS, i])
        dx[3 * n + i] = acc / pp[P_J, i]


@jit
def saturate(pp, sat_on, tau_cmd, ocmd, tau, otau, n):
    """tau = tau_cmd clipped to +-tau_max where saturation is on."""
    for i in range(n):
        t = tau_cmd[ocmd + i]
        if sat_on:
            lim = pp[P_TAUMAX, i]
            t = min(max(t, -lim), lim)
        tau[otau + i] = t


@jit
def energy(kind, pp, q_l, dq_l, q_r, dq_r):
    """Kinetic + spring + gravity energy of the unforced plant [J] (not on the hot path)."""
    n = q_l.shape[0]
    M = np.empty(n * n)
    mass_matrix(kind, pp, q_l, 0, n, M, 0)
    Mv = np.empty(n)
    matvec(M, 0, dq_l, 0, n, Mv, 0)
    e = 0.0
    for i in range(n):
        e += 0.5 * dq_l[i] * Mv[i] + 0.5 * pp[P_J, i] * dq_r[i] ** 2
        e += 0.5 * pp[P_K, i] * (q_l[i] - q_r[i]) ** 2
        e += pp[P_M, i] * pp[P_G, i] * pp[P_L, i] * (1.0 - math.cos(q_l[i]))
    return e
