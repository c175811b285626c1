"""The flexible-joint part of every plant, (1)-(2): the elastic joints and the motors,
around the kind's rigid-body model (D, C, G). Each plant kind's derivative is this
template with the kind's own ``mass_and_bias`` bound (:func:`deriv_for`), compiled
into the kind's entry point (fjrun.blocks.abi).

    D(q_l) ddq_l + C(q_l, dq_l) dq_l + G(q_l) + K (q_l - q_r) = tau_dl
    J ddq_r + B dq_r + fc tanh(dq_r / v_eps) - K (q_l - q_r) = tau + tau_dr
"""

from __future__ import annotations

import math
import types

from fjrun.blocks.fields import Layout
from fjrun.blocks.layout import (
    B_EXTRA,
    IT_N,
    P_B,
    P_FC,
    P_J,
    P_K,
    P_VEPS,
    Y_TAU,
    Y_TDL,
    Y_TDR,
)
from fjrun.blocks.linalg import solve_small

__all__ = ["EX_ACTUAL", "EX_KIND_WORK", "INTS", "LAYOUT", "deriv_work", "flexible_deriv",
           "deriv_for"]

# the plant row's extra ints
EX_ACTUAL = 0  # offset in fp of the true plant's parameter set
EX_KIND_WORK = 1  # offset in w of the kind's own scratch
INTS = ("actual", "kind_work")
# the derivative's own scratch (the kind's follows it, at EX_KIND_WORK)
LAYOUT = Layout(INTS, states={
    "q_link": "n", "dq_link": "n", "q_motor": "n", "dq_motor": "n",  # layout.PLANT_STATES
}, scratch={
    "mass": "n * n",  # D(q_l), row-major
    "solve": "n * n + n",  # solve_small's scratch
    "coriolis": "n",  # C(q_l, dq_l) dq_l
    "gravity": "n",  # G(q_l)
    "rhs": "n",  # the right-hand side of (1)
    "acc": "n",  # ddq_l
})
_, X, _, W = LAYOUT.slots


def deriv_work(n: int) -> int:
    """Scratch floats the plant derivative needs besides the kind's own (:data:`LAYOUT`)."""
    return LAYOUT.size("scratch", n=n)


def flexible_deriv(t, x, dx, y, w, it, fp, b):
    """dx[xo : xo + 4n] = d/dt (q_l, dq_l, q_r, dq_r) of the true plant (1)-(2).

    tau, tau_dl, tau_dr are read from their slots of y; the true parameter set
    is at it[b + B_EXTRA + EX_ACTUAL]; its states and scratch are :data:`LAYOUT`'s
    fields. A template: KIND_MASS_AND_BIAS is the plant kind's own function, bound by :func:`deriv_for`
    (each kind's derivative is compiled into its own entry point, fjrun.blocks.abi).
    """
    n = it[IT_N]
    po = it[b + B_EXTRA + EX_ACTUAL]
    okw = it[b + B_EXTRA + EX_KIND_WORK]
    oM, oA, oc, og = it[b + W.mass], it[b + W.solve], it[b + W.coriolis], it[b + W.gravity]
    orhs, oacc = it[b + W.rhs], it[b + W.acc]
    QL, DQL = it[b + X.q_link], it[b + X.dq_link]
    QR, DQR = it[b + X.q_motor], it[b + X.dq_motor]
    KIND_MASS_AND_BIAS(fp, po, x, QL, x, DQL, n, w, oM, w, oc, w, og, w, okw)
    pk = po + P_K * n
    pj = po + P_J * n
    pb = po + P_B * n
    for i in range(n):
        # (1): D ddq_l = tau_dl - C dq_l - G - K (q_l - q_r)
        w[orhs + i] = y[Y_TDL * n + i] - w[oc + i] - w[og + i] - fp[pk + i] * (x[QL + i] - x[QR + i])
    solve_small(w, oM, w, orhs, n, w, oacc, w, oA)
    for i in range(n):
        dx[QL + i] = x[DQL + i]
        dx[DQL + i] = w[oacc + i]
        dx[QR + i] = x[DQR + i]
        # (2): J ddq_r = tau + tau_dr + K (q_l - q_r) - B dq_r - fc tanh(dq_r / v_eps)
        acc = (y[Y_TAU * n + i] + y[Y_TDR * n + i] + fp[pk + i] * (x[QL + i] - x[QR + i])
               - fp[pb + i] * x[DQR + i])
        fc = fp[po + P_FC * n + i]
        if fc != 0.0:  # Coulomb friction, smooth sign (the paper's plant has none)
            acc -= fc * math.tanh(x[DQR + i] / fp[po + P_VEPS * n + i])
        dx[DQR + i] = acc / fp[pj + i]


KIND_MASS_AND_BIAS = None  # bound per plant kind by deriv_for
_derivs: dict[tuple[int, bool], object] = {}


def deriv_for(module):
    """:func:`flexible_deriv` with the plant kind ``module``'s own mass_and_bias (a copy
    of the function with that one global bound): the kind's plant derivative."""
    from fjrun._jit import no_jit

    fn = module.mass_and_bias
    key = (id(fn), no_jit())
    got = _derivs.get(key)
    if got is None:
        scope = dict(flexible_deriv.__globals__, KIND_MASS_AND_BIAS=fn)
        got = types.FunctionType(flexible_deriv.__code__, scope, "deriv")
        got.__module__ = __name__
        got.__doc__ = flexible_deriv.__doc__
        _derivs[key] = got
    return got
