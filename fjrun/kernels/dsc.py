"""Standard dynamic surface control (NOTES.md section 3), full state feedback.

Controller states xc = [x2f, x3f, x4f] (n each); signals yc = [x2d, x3d, x4d,
S1, S2, S3, S4] (n each). After Swaroop et al.; the n-link form uses D(x1),
C(x1, x2) x2 and G(x1) of the nominal model.
"""

from __future__ import annotations

import numpy as np

from fjrun._jit import jit
from fjrun.kernels.layout import IP_N, IP_PLANT, IP_SAT, P_J, P_K
from fjrun.kernels.plant import coriolis, gravity, mass_matrix, matvec, saturate

# parameter rows of cp
ALPHA2, ALPHA3, ALPHA4, ETA1, ETA2, ETA3, ETA4 = range(7)
ROWS = 7
STATES = ("x2f", "x3f", "x4f")
SIGNALS = ("x2d", "x3d", "x4d", "S1", "S2", "S3", "S4")


@jit
def dsc(t, x1, x2, x3, x4, qd, dqd, xc, dxc, yc, tau_cmd, tau, ip, pn, cp):
    n = ip[IP_N]
    kind = ip[IP_PLANT]
    x2f = xc[0:n]
    x3f = xc[n : 2 * n]
    x4f = xc[2 * n : 3 * n]
    # first surface: S1 = x1 - q_ld, x2d = -eta1 S1 + dq_ld, filtered by alpha2
    S1 = x1 - qd
    x2d = -cp[ETA1] * S1 + dqd
    dx2f = (x2d - x2f) / cp[ALPHA2]
    S2 = x2 - x2f
    # second surface: desired motor position from the nominal link equation
    M = np.empty((n, n))
    mass_matrix(kind, pn, x1, M)
    v = np.empty(n)
    matvec(M, dx2f - cp[ETA2] * S2, v)
    c = np.empty(n)
    coriolis(kind, pn, x1, x2, c)
    g = np.empty(n)
    gravity(kind, pn, x1, g)
    x3d = x1 + (v + c + g) / pn[P_K]
    dx3f = (x3d - x3f) / cp[ALPHA3]
    S3 = x3 - x3f
    # third surface
    x4d = -cp[ETA3] * S3 + dx3f
    dx4f = (x4d - x4f) / cp[ALPHA4]
    S4 = x4 - x4f
    # fourth surface: motor torque
    for i in range(n):
        tau_cmd[i] = pn[P_J, i] * (dx4f[i] - cp[ETA4, i] * S4[i]) - pn[P_K, i] * (x1[i] - x3[i])
    saturate(pn, ip[IP_SAT] != 0, tau_cmd, tau)
    dxc[0:n] = dx2f
    dxc[n : 2 * n] = dx3f
    dxc[2 * n : 3 * n] = dx4f
    for k, s in enumerate((x2d, x3d, x4d, S1, S2, S3, S4)):
        yc[k * n : (k + 1) * n] = s
