"""Standard dynamic surface control (NOTES.md section 3), full state feedback.

Controller states xc = [x2f, x3f, x4f] (n each); signals yc = [x2d, x3d, x4d,
S1, S2, S3, S4] (n each). After Swaroop et al.; the n-link form uses D(x1),
C(x1, x2) x2 and G(x1) of the nominal model.
"""

from __future__ import annotations

from fjrun._jit import jit
from fjrun.kernels.layout import (
    IP_N,
    IP_PLANT,
    IP_SAT,
    P_J,
    P_K,
    Y_COMMON,
    Y_DQREF,
    Y_QREF,
    Y_TAU,
    Y_TAUCMD,
)
from fjrun.kernels.plant import coriolis, gravity, mass_matrix, matvec, saturate

# parameter rows of cp
ALPHA2, ALPHA3, ALPHA4, ETA1, ETA2, ETA3, ETA4 = range(7)
ROWS = 7
STATES = ("x2f", "x3f", "x4f")
SIGNALS = ("x2d", "x3d", "x4d", "S1", "S2", "S3", "S4")


def work_size(n):
    """Scratch floats dsc needs."""
    return n * n + 4 * n


@jit
def dsc(t, x, dx, y, w, ow, ip, pn, cp):
    """Controller derivatives dx[4n:], signals and torque into their slots of y.

    x = [x1, x2, x3, x4 (n each), x2f, x3f, x4f]; q_ld, dq_ld are read from y;
    w[ow:] is scratch (n^2 + 4 n floats). Offsets, no slices, nothing allocated.
    """
    n = ip[IP_N]
    kind = ip[IP_PLANT]
    X2F, X3F, X4F = 4 * n, 5 * n, 6 * n  # controller states in x (and dx)
    yc = Y_COMMON * n
    X2D, X3D, X4D = yc, yc + n, yc + 2 * n  # controller signals in y
    S1, S2, S3, S4 = yc + 3 * n, yc + 4 * n, yc + 5 * n, yc + 6 * n
    QD, DQD, TAUCMD, TAU = Y_QREF * n, Y_DQREF * n, Y_TAUCMD * n, Y_TAU * n
    oM = ow
    orr = ow + n * n
    ov, oc, og = orr + n, orr + 2 * n, orr + 3 * n
    for i in range(n):
        # first surface: S1 = x1 - q_ld, x2d = -eta1 S1 + dq_ld, filtered by alpha2
        y[S1 + i] = x[i] - y[QD + i]
        y[X2D + i] = -cp[ETA1, i] * y[S1 + i] + y[DQD + i]
        dx[X2F + i] = (y[X2D + i] - x[X2F + i]) / cp[ALPHA2, i]
        y[S2 + i] = x[n + i] - x[X2F + i]
        w[orr + i] = dx[X2F + i] - cp[ETA2, i] * y[S2 + i]
    # second surface: x3d = x1 + [D (dx2f - eta2 S2) + C x2 + G] / k (nominal link equation)
    mass_matrix(kind, pn, x, 0, n, w, oM)
    matvec(w, oM, w, orr, n, w, ov)
    coriolis(kind, pn, x, 0, x, n, n, w, oc)
    gravity(kind, pn, x, 0, n, w, og)
    for i in range(n):
        y[X3D + i] = x[i] + (w[ov + i] + w[oc + i] + w[og + i]) / pn[P_K, i]
        dx[X3F + i] = (y[X3D + i] - x[X3F + i]) / cp[ALPHA3, i]
        y[S3 + i] = x[2 * n + i] - x[X3F + i]
        # third surface: x4d = -eta3 S3 + dx3f, filtered by alpha4
        y[X4D + i] = -cp[ETA3, i] * y[S3 + i] + dx[X3F + i]
        dx[X4F + i] = (y[X4D + i] - x[X4F + i]) / cp[ALPHA4, i]
        y[S4 + i] = x[3 * n + i] - x[X4F + i]
        # fourth surface: motor torque tau = J (dx4f - eta4 S4) - k (x1 - x3)
        y[TAUCMD + i] = (
            pn[P_J, i] * (dx[X4F + i] - cp[ETA4, i] * y[S4 + i]) - pn[P_K, i] * (x[i] - x[2 * n + i])
        )
    saturate(pn, ip[IP_SAT] != 0, y, TAUCMD, y, TAU, n)
