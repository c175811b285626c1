"""The plant dynamics behind one interface, reached through the plant block's hook addresses.

Every plant kind module provides compiled

    mass_matrix(fp, po, q, oq, n, M, oM, w, ow)      M = D(q), row-major n x n at M[oM:]
    coriolis(fp, po, q, oq, v, ov, n, out, o, w, ow) out = C(q, v) v
    gravity(fp, po, q, oq, n, out, o, w, ow)         out = G(q)
    mass_and_bias(fp, po, q, oq, v, ov, n, M, oM, C, oc, G, og, w, ow)
                                                     D(q); C + G = C(q, v) v + G(q)

where po is the offset in fp of one parameter set of that kind (the nominal and
the true plant are two sets at two offsets) and w[ow:] is scratch of the size
its ``work_size(n)`` states. The rows K, J, B, fc, v_eps (n each, at po + P_K * n, ...) are
common to all kinds and read here. The loop and the controllers reach the kind's
four functions through the plant row's hook addresses (fjrun.blocks.abi): a
controller passes ``plant_model(it)`` as the first argument of the functions
below, so a new plant kind is its module and one registry line, nothing here.

Flexible-joint model (1), (2):
    D(q_l) ddq_l + C(q_l, dq_l) dq_l + G(q_l) + K (q_l - q_r) = tau_dl
    J ddq_r + B dq_r + fc tanh(dq_r / v_eps) - K (q_l - q_r) = tau + tau_dr
"""

from __future__ import annotations

import math
import types

from fjrun._jit import jit
from fjrun.blocks.abi import (
    call_coriolis,
    call_gravity,
    call_mass_and_bias,
    call_mass_matrix,
    call_stage,
)
from fjrun.blocks.layout import (
    B_EXTRA,
    B_FN,
    B_WO,
    B_XO,
    FN_CORIOLIS,
    FN_DERIV,
    FN_GRAVITY,
    FN_MASS_AND_BIAS,
    FN_MASS_MATRIX,
    IT_N,
    IT_PLANT,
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

# the plant row's extra ints
EX_ACTUAL = 0  # offset in fp of the true plant's parameter set
EX_KIND_WORK = 1  # offset in w of the kind's own scratch
INTS = ("actual", "kind_work")


def deriv_work(n: int) -> int:
    """Scratch floats plant_deriv needs besides the kind's own: 2 n^2 + 5 n."""
    return 2 * n * n + 5 * n


@jit(inline=True)
def plant_model(it):
    """The plant block's model hooks (mass_matrix, coriolis, gravity, mass_and_bias
    addresses): the first argument of the four functions below."""
    pb = it[IT_PLANT]
    return (it[pb + B_FN + FN_MASS_MATRIX], it[pb + B_FN + FN_CORIOLIS],
            it[pb + B_FN + FN_GRAVITY], it[pb + B_FN + FN_MASS_AND_BIAS])


@jit(inline=True)
def mass_matrix(model, fp, po, q, oq, n, M, oM, w, ow):
    """M[oM:] = D(q), row-major n x n, of the plant kind behind ``model``."""
    call_mass_matrix(model[0], fp, po, q, oq, n, M, oM, w, ow)


@jit(inline=True)
def coriolis(model, fp, po, q, oq, v, ov, n, out, o, w, ow):
    """out[o:] = C(q, v) v."""
    call_coriolis(model[1], fp, po, q, oq, v, ov, n, out, o, w, ow)


@jit(inline=True)
def gravity(model, fp, po, q, oq, n, out, o, w, ow):
    """out[o:] = G(q)."""
    call_gravity(model[2], fp, po, q, oq, n, out, o, w, ow)


@jit(inline=True)
def mass_and_bias(model, fp, po, q, oq, v, ov, n, M, oM, C, oc, G, og, w, ow):
    """D(q) at M[oM:] and the bias torques at C[oc:], G[og:] with C + G = C(q, v) v + G(q),
    at one (q, v): what the hot path calls. Kinds with a fused pass (the trees:
    one set of joint rotations, CRBA, one RNEA with gravity) put the sum in C and
    0 in G; single-link gives C and G apart, exactly mass_matrix, coriolis, gravity."""
    call_mass_and_bias(model[3], fp, po, q, oq, v, ov, n, M, oM, C, oc, G, og, w, ow)


@jit(inline=True)
def motor_friction(fp, po, n, i, dq):
    """B_i dq + fc_i tanh(dq / v_eps_i) of the parameter set at po: the motor-side
    friction torque of (2) at motor velocity dq (what a model-based law adds back)."""
    out = fp[po + P_B * n + i] * dq
    fc = fp[po + P_FC * n + i]
    if fc != 0.0:
        out += fc * math.tanh(dq / fp[po + P_VEPS * n + i])
    return out


def flexible_deriv(t, x, dx, y, w, it, fp, b):
    """dx[xo : xo + 4n] = d/dt (q_l, dq_l, q_r, dq_r) of the true plant (1)-(2).

    tau, tau_dl, tau_dr are read from their slots of y; the true parameter set
    is at it[b + B_EXTRA + EX_ACTUAL]; w[it[b + B_WO]:] is scratch. A template:
    KIND_MASS_AND_BIAS is the plant kind's own function, bound by :func:`deriv_for`
    (each kind's derivative is compiled into its own entry point, fjrun.blocks.abi).
    """
    n = it[IT_N]
    po = it[b + B_EXTRA + EX_ACTUAL]
    xo = it[b + B_XO]
    ow = it[b + B_WO]
    okw = it[b + B_EXTRA + EX_KIND_WORK]
    oM = ow
    oA = ow + n * n
    oc = ow + 2 * n * n + n  # after A's n*n + n (solve_small scratch)
    og = oc + n
    orhs = og + n
    oacc = orhs + n
    QL, DQL, QR, DQR = xo, xo + n, xo + 2 * n, xo + 3 * n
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


@jit(inline=True)
def plant_deriv(t, x, dx, y, w, it, fp, b):
    """The plant block's derivative through its address (its hook ``deriv``)."""
    call_stage(it[b + B_FN + FN_DERIV], t, x, dx, y, w, it, fp, b)
