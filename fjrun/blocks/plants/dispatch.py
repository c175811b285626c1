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
common to all kinds. The loop and the controllers reach the kind's
four functions through the plant row's hook addresses (fjrun.blocks.abi): a
controller passes ``plant_model(it)`` as the first argument of the functions
below, so a new plant kind is its module and one registry line, nothing here.
The flexible-joint model (1), (2) around it is fjrun.blocks.plants.flexible.
"""

from __future__ import annotations

import math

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
    B_PO,
    FN_CORIOLIS,
    FN_DERIV,
    FN_GRAVITY,
    FN_MASS_AND_BIAS,
    FN_MASS_MATRIX,
    IT_PLANT,
    P_B,
    P_FC,
    P_VEPS,
)
from fjrun.blocks.plants.flexible import (  # noqa: F401 - the plant row's layout
    EX_ACTUAL,
    EX_KIND_WORK,
    INTS,
    deriv_for,
    deriv_work,
    flexible_deriv,
)


@jit(inline=True)
def plant_model(it):
    """The plant block's model hooks (mass_matrix, coriolis, gravity, mass_and_bias
    addresses): the first argument of the four functions below."""
    pb = it[IT_PLANT]
    return (it[pb + B_FN + FN_MASS_MATRIX], it[pb + B_FN + FN_CORIOLIS],
            it[pb + B_FN + FN_GRAVITY], it[pb + B_FN + FN_MASS_AND_BIAS])


@jit(inline=True)
def nominal_plant(it):
    """What a controller needs of the nominal plant: its model (:func:`plant_model`),
    the offset in fp of the nominal parameter set and the plant kind's scratch."""
    pb = it[IT_PLANT]
    return plant_model(it), it[pb + B_PO], it[pb + B_EXTRA + EX_KIND_WORK]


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


@jit(inline=True)
def plant_deriv(t, x, dx, y, w, it, fp, b):
    """The plant block's derivative through its address (its hook ``deriv``)."""
    call_stage(it[b + B_FN + FN_DERIV], t, x, dx, y, w, it, fp, b)
