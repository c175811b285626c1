"""Smooth start: a reference that begins at the arm's initial position, at rest.

With ``[reference] smooth_start = T`` the tracked reference is

    q_r(t) = q0 + s(t / T) (q_ld(t) - q0),   0 <= t < T;   q_r(t) = q_ld(t), t >= T

with q0 the initial link position and s the degree-9 smoothstep

    s(u) = 126 u^5 - 420 u^6 + 540 u^7 - 315 u^8 + 70 u^9,   s'(u) = 630 u^4 (1 - u)^4,

whose derivatives 1..4 vanish at u = 0 and u = 1 (s(0) = 0, s(1) = 1). So q_r(0) = q0,
dq_r(0) = ... = q_r^(4)(0) = 0 whatever q_ld does, and q_r joins q_ld at t = T with
four continuous derivatives. Derivatives follow by the product rule (Leibniz):

    q_r^(m) = sum_{j=0..m} C(m, j) S_j(t) G_{m-j}(t),  S_j = s^(j)(t/T) / T^j,
    G_0 = q_ld - q0,  G_i = q_ld^(i) (i >= 1),

all analytic (q_ld's derivatives are analytic too, see fjrun.blocks.signals), up to order 4.
"""

from __future__ import annotations

from fjrun._jit import jit

# C(m, j) for m <= 4, row m
_BINOM = ((1, 0, 0, 0, 0), (1, 1, 0, 0, 0), (1, 2, 1, 0, 0), (1, 3, 3, 1, 0), (1, 4, 6, 4, 1))


@jit
def smoothstep(u, k):
    """d^k s / du^k at u in [0, 1] (k = 0..4), factored so each is exact at 0 and 1."""
    v = 1.0 - u
    if k == 0:
        return u**5 * (126.0 + u * (-420.0 + u * (540.0 + u * (-315.0 + 70.0 * u))))
    if k == 1:
        return 630.0 * (u * v) ** 4
    if k == 2:
        return 2520.0 * (u * v) ** 3 * (1.0 - 2.0 * u)
    if k == 3:
        return 2520.0 * (u * v) ** 2 * (14.0 * u * u - 14.0 * u + 3.0)
    return 15120.0 * u * v * (1.0 - 2.0 * u) * (7.0 * u * u - 7.0 * u + 1.0)


@jit
def blend(t, T, q0, g, r, m):
    """r[0..m] = q_r and its first m time derivatives (m <= 4) from g[0..m] = q_ld and
    its derivatives at t; r may be g (computed from a copy of g's values)."""
    if t >= T:
        for i in range(m + 1):
            r[i] = g[i]
        return
    u = max(t, 0.0) / T
    g0, g1, g2, g3, g4 = g[0], 0.0, 0.0, 0.0, 0.0
    if m >= 1:
        g1 = g[1]
    if m >= 2:
        g2 = g[2]
    if m >= 3:
        g3 = g[3]
    if m >= 4:
        g4 = g[4]
    G = (g0 - q0, g1, g2, g3, g4)
    r[0] = q0 + smoothstep(u, 0) * G[0]
    for order in range(1, m + 1):
        acc = 0.0
        scale_j = 1.0
        for j in range(order + 1):
            acc += _BINOM[order][j] * smoothstep(u, j) * scale_j * G[order - j]
            scale_j /= T
        r[order] = acc


@jit
def apply_smooth_start(fp, so, t, n, q, oq, dq, odq, ddq, oddq):
    """Replace q_ld, dq_ld, ddq_ld (at q[oq:], dq[odq:], ddq[oddq:]) by the blended
    reference; fp[so] = T, fp[so + 1 + j] = q0 of joint j (fjrun.blocks.layout IT_SMOOTH)."""
    T = fp[so]
    if t >= T:
        return
    u = max(t, 0.0) / T
    s0 = smoothstep(u, 0)
    s1 = smoothstep(u, 1) / T
    s2 = smoothstep(u, 2) / (T * T)
    for j in range(n):
        q0 = fp[so + 1 + j]
        G0 = q[oq + j] - q0
        G1 = dq[odq + j]
        G2 = ddq[oddq + j]
        q[oq + j] = q0 + s0 * G0
        dq[odq + j] = s1 * G0 + s0 * G1
        ddq[oddq + j] = s2 * G0 + 2.0 * s1 * G1 + s0 * G2
