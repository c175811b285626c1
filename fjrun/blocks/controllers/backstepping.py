"""Full-state integrator backstepping for the flexible-joint arm, n joints.

The standard four-step design on the nominal model (1)-(2) (as in Krstic,
Kanellakopoulos and Kokotovic, Nonlinear and Adaptive Control Design, Wiley
1995, and for flexible joints in the form of Spong's feedback-linearisation
coordinates): with q = q_l, v = dq_l, th = q_r, w = dq_r and the reference r,

    z1 = q - r,          a1 = r' - c1 z1,                  z2 = v - a1
    a2 = q + K^-1 [C(q, v) v + G(q) + D(q) (a1' - c2 z2 - z1)],  z3 = th - a2
    a3 = a2' - c3 z3 - K D(q)^-1 z2,                        z4 = w - a3
    u  = J (a3' - c4 z4 - z3) - K (q - th) + B w + fc tanh(w / v_eps)

with B, fc, v_eps the nominal motor damping and (smoothed) Coulomb friction, so
that on the nominal model V = sum |z_i|^2 / 2 has V' = -sum c_i |z_i|^2 exactly.
r is the reference the loop tracks and scores: the blended one under
``reference.smooth_start`` (fjrun.blocks.smooth, four continuous derivatives).
a1' = r'' - c1 (v - r'), so a2 is a function of (t, q, v) and needs r up to
its second derivative, a2' of (t, q, v, th) and a3' of (t, q, v, th, w): the
law needs the reference up to its fourth derivative and the first and second
time derivatives of D, C v and G along the motion.

How the derivatives are taken (any plant kind, no hand-written derivatives):
a2' and a3' are total time derivatives along the nominal flow
(dq = v, dv = D^-1 (K (th - q) - C v - G), dth = w), computed by central
differences along that flow with step h = ``fd_step``:

    a2'(t, q, v, th)    = [a2(t + h, q + h v, v + h dv) - a2(t - h, q - h v, v - h dv)] / (2 h)
    a3'(t, q, v, th, w) = [a3(t + h, q + h v, v + h dv, th + h w) - a3(t - h, ...)] / (2 h)

(a3 itself holds a2', so a3' is a nested difference: 9 evaluations of a2
per right-hand side). Each difference is exact to O(h^2); the reference's
derivatives come out of the same differences of its analytic values. The
default h = 1e-4 s keeps truncation (~h^2 times the fourth derivative) and
rounding (~1e-16 |a2| / h^2) both near 1e-7 on the paper's arm; the test
suite compares the torque with an exact (Taylor-arithmetic) NumPy
implementation. The single-link derivatives written out by hand are in
tests/reference/baselines.py (backstepping_single_link).

Full state. Signals [a2, a3, z1, z2, z3, z4] (n each); no states. The scratch
(:data:`LAYOUT`) holds each level's own fields, then one area that the
innermost calls share.
"""

from __future__ import annotations

from collections import namedtuple
from typing import Literal

import numpy as np
from pydantic import Field

from fjrun._jit import jit
from fjrun.blocks.fields import Layout
from fjrun.blocks.layout import (
    IT_N,
    IT_NSIG,
    IT_SIG,
    IT_SMOOTH,
    IT_WMEAS,
    M_DQ_LINK,
    M_DQ_MOTOR,
    M_Q_LINK,
    M_Q_MOTOR,
    P_J,
    P_K,
    SIG_REF,
    Y_QREF,
    Y_TAUCMD,
)
from fjrun.blocks.linalg import matvec, solve_small
from fjrun.blocks.plants.dispatch import (
    coriolis,
    gravity,
    mass_matrix,
    motor_friction,
    nominal_plant,
)
from fjrun.blocks.signals import eval_signal_d2
from fjrun.blocks.smooth import apply_smooth_start
from fjrun.blocks.types import Model, Packed, Positive, joint_names

KIND = "backstepping"
LABEL = "backstepping (full state)"
SHORT_LABEL = "backstepping"
STYLE = {"color": "#ff7f0e", "ls": "-", "label": LABEL}
MEASURES_VELOCITY = True
MEASURES = ("q_link", "dq_link", "q_motor", "dq_motor")
STATES = ()
SIGNALS = ("a2", "a3", "z1", "z2", "z3", "z4")
INTS = ()
GAINS = ("c1", "c2", "c3", "c4", "fd_step")
LAYOUT = Layout(
    INTS,
    params={g: "n" for g in GAINS},  # n each; of fd_step only the first is read
    signals={s: "n" for s in SIGNALS},
    scratch={
        # output: a3' by a central difference along the flow from the measured state
        "flow": "n",  # dv of the nominal flow there
        "q_step": "n", "v_step": "n", "th_step": "n",  # the state one step along it
        "a3_ahead": "n", "a3_behind": "n",  # a3 one step ahead and one behind
        "a2_step": "n", "z2_step": "n",  # a2 and z2 there (not used)
        # _alpha3: a2' likewise, from its own state
        "a3_flow": "n",
        "a3_q_step": "n", "a3_v_step": "n",
        "a2_ahead": "n", "a2_behind": "n",
        "a3_z2_step": "n",  # z2 there (not used)
        "dinv_z2": "n",  # D^-1 z2 at its state
        # the innermost calls (_phi, _accel, _alpha3's solve), never live together
        "mass": "n * n",  # D(q), row-major
        "solve": "n * n + n",  # solve_small's scratch
        "coriolis": "n",  # C(q, v) v
        "gravity": "n",  # G(q)
        "rhs": "n",  # _accel's K (th - q) - C v - G, _phi's a1' - c2 z2 - z1
        "ref": "n", "dref": "n", "ddref": "n",  # _phi's r, r', r''
        "mass_rhs": "n",  # _phi's D (a1' - c2 z2 - z1)
    },
)
P, _, Y, W = LAYOUT.slots
# the offsets of the fields the helpers read, taken from the block's row once per
# evaluation (:func:`_fields`) rather than at each of their calls (nine of _phi)
Fields = namedtuple("Fields", (
    "c1", "c2", "c3", "fd_step",  # params
    "a3_flow", "a3_q_step", "a3_v_step", "a2_ahead", "a2_behind", "a3_z2_step", "dinv_z2",
    "mass", "solve", "coriolis", "gravity", "rhs", "ref", "dref", "ddref", "mass_rhs",
))
TUNED_GAINS = ("c1", "c2", "c3", "c4")  # compare --tune


class Spec(Model):
    """Full-state integrator backstepping on the nominal flexible-joint model."""

    kind: Literal["backstepping"]
    c1: Positive = Field(10.0, description="gain of z1 = q_l - q_ld [1/s]")
    c2: Positive = Field(50.0, description="gain of z2 (link velocity error) [1/s]")
    c3: Positive = Field(50.0, description="gain of z3 (motor position error) [1/s]")
    c4: Positive = Field(50.0, description="gain of z4 (motor velocity error) [1/s]")
    fd_step: Positive = Field(
        1e-4, le=1e-2, description="time step of the central differences along the model's "
        "flow that give a2' and a3' [s]")


def reading(ctrl: dict) -> str:
    return "full-state"


def pack(spec, n: int, x0_plant) -> Packed:
    ctrl = spec.controller
    return Packed(
        params=np.array([[getattr(ctrl, g)] * n for g in GAINS], dtype=np.float64).ravel(),
        signals=[s for base in SIGNALS for s in joint_names(base, n)],
        work=LAYOUT.size("scratch", n=n),
    )


@jit
def _fields(it, b):
    """The offsets of the fields the helpers read (:data:`Fields`), from the block's row."""
    return Fields(
        c1=it[b + P.c1], c2=it[b + P.c2], c3=it[b + P.c3], fd_step=it[b + P.fd_step],
        a3_flow=it[b + W.a3_flow], a3_q_step=it[b + W.a3_q_step],
        a3_v_step=it[b + W.a3_v_step], a2_ahead=it[b + W.a2_ahead],
        a2_behind=it[b + W.a2_behind], a3_z2_step=it[b + W.a3_z2_step],
        dinv_z2=it[b + W.dinv_z2], mass=it[b + W.mass], solve=it[b + W.solve],
        coriolis=it[b + W.coriolis], gravity=it[b + W.gravity], rhs=it[b + W.rhs],
        ref=it[b + W.ref], dref=it[b + W.dref], ddref=it[b + W.ddref],
        mass_rhs=it[b + W.mass_rhs],
    )


@jit
def _phi(t, q, oq, v, ov, n, it, fp, f, w, out, oo, z2, oz):
    """out[oo:] = a2(t, q, v) and z2[oz:] = v - a1, in the block's innermost scratch
    (f: :data:`Fields`; ref, dref, ddref, mass, coriolis, gravity, rhs, mass_rhs)."""
    model, po_nom, okw = nominal_plant(it)
    R0, R1, R2 = f.ref, f.dref, f.ddref
    oM, oc, og, ot, omt = f.mass, f.coriolis, f.gravity, f.rhs, f.mass_rhs
    # the reference the loop tracks and scores (smooth start applied), at t itself: the
    # differences of a2 along the flow then differentiate the blended reference too
    eval_signal_d2(fp, it[IT_SIG], it[IT_NSIG], SIG_REF, t, n, w, R0, w, R1, w, R2)
    if it[IT_SMOOTH] >= 0:
        apply_smooth_start(fp, it[IT_SMOOTH], t, n, w, R0, w, R1, w, R2)
    mass_matrix(model, fp, po_nom, q, oq, n, w, oM, w, okw)
    coriolis(model, fp, po_nom, q, oq, v, ov, n, w, oc, w, okw)
    gravity(model, fp, po_nom, q, oq, n, w, og, w, okw)
    for i in range(n):
        c1 = fp[f.c1 + i]
        e = q[oq + i] - w[R0 + i]
        de = v[ov + i] - w[R1 + i]
        zz = de + c1 * e  # z2 = v - a1
        z2[oz + i] = zz
        # a1' - c2 z2 - z1, a1' = r'' - c1 (v - r')
        w[ot + i] = w[R2 + i] - c1 * de - fp[f.c2 + i] * zz - e
    matvec(w, oM, w, ot, n, w, omt)
    for i in range(n):
        out[oo + i] = q[oq + i] + (w[oc + i] + w[og + i] + w[omt + i]) / fp[po_nom + P_K * n + i]


@jit
def _accel(q, oq, v, ov, th, oth, n, it, fp, f, w, out, oo):
    """out[oo:] = dv of the nominal unforced model, in the block's innermost scratch
    (f: :data:`Fields`; mass, solve, coriolis, gravity, rhs)."""
    model, po_nom, okw = nominal_plant(it)
    oM, oA, oc, og, orr = f.mass, f.solve, f.coriolis, f.gravity, f.rhs
    mass_matrix(model, fp, po_nom, q, oq, n, w, oM, w, okw)
    coriolis(model, fp, po_nom, q, oq, v, ov, n, w, oc, w, okw)
    gravity(model, fp, po_nom, q, oq, n, w, og, w, okw)
    for i in range(n):
        w[orr + i] = (fp[po_nom + P_K * n + i] * (th[oth + i] - q[oq + i]) - w[oc + i]
                      - w[og + i])
    solve_small(w, oM, w, orr, n, out, oo, w, oA)


@jit
def _alpha3(t, q, oq, v, ov, th, oth, n, it, fp, f, w, a3, oa3, a2, oa2, z2, oz2):
    """a3(t, q, v, th) into a3[oa3:], with a2 and z2 at that point; scratch: the
    block's fields a3_flow to dinv_z2 and, through :func:`_accel` and :func:`_phi`,
    the innermost ones (f: :data:`Fields`)."""
    model, po_nom, okw = nominal_plant(it)
    h = fp[f.fd_step]
    F, QS, VS = f.a3_flow, f.a3_q_step, f.a3_v_step
    P1, P2, ZS, S = f.a2_ahead, f.a2_behind, f.a3_z2_step, f.dinv_z2
    _accel(q, oq, v, ov, th, oth, n, it, fp, f, w, w, F)
    for i in range(n):
        w[QS + i] = q[oq + i] + h * v[ov + i]
        w[VS + i] = v[ov + i] + h * w[F + i]
    _phi(t + h, w, QS, w, VS, n, it, fp, f, w, w, P1, w, ZS)
    for i in range(n):
        w[QS + i] = q[oq + i] - h * v[ov + i]
        w[VS + i] = v[ov + i] - h * w[F + i]
    _phi(t - h, w, QS, w, VS, n, it, fp, f, w, w, P2, w, ZS)
    _phi(t, q, oq, v, ov, n, it, fp, f, w, a2, oa2, z2, oz2)
    # K D(q)^-1 z2
    mass_matrix(model, fp, po_nom, q, oq, n, w, f.mass, w, okw)
    solve_small(w, f.mass, z2, oz2, n, w, S, w, f.solve)
    for i in range(n):
        da2 = (w[P1 + i] - w[P2 + i]) / (2.0 * h)
        a3[oa3 + i] = (da2 - fp[f.c3 + i] * (th[oth + i] - a2[oa2 + i])
                       - fp[po_nom + P_K * n + i] * w[S + i])


@jit
def output(t, x, dx, y, w, it, fp, b):
    """y[tau_cmd] and the signals from the measured full state and the reference
    (fields: :data:`LAYOUT`)."""
    n = it[IT_N]
    model, po_nom, okw = nominal_plant(it)
    f = _fields(it, b)
    h = fp[f.fd_step]
    om = it[IT_WMEAS]
    QL, DQL = om + M_Q_LINK * n, om + M_DQ_LINK * n
    QR, DQR = om + M_Q_MOTOR * n, om + M_DQ_MOTOR * n
    A2, A3, Z1 = it[b + Y.a2], it[b + Y.a3], it[b + Y.z1]
    Z2, Z3, Z4 = it[b + Y.z2], it[b + Y.z3], it[b + Y.z4]
    F, QS, VS, TS = it[b + W.flow], it[b + W.q_step], it[b + W.v_step], it[b + W.th_step]
    AP, AM = it[b + W.a3_ahead], it[b + W.a3_behind]
    A2S, Z2S = it[b + W.a2_step], it[b + W.z2_step]
    # a3 and a2, z2 at the measured state
    _alpha3(t, w, QL, w, DQL, w, QR, n, it, fp, f, w, y, A3, y, A2, y, Z2)
    # a3' along the nominal flow
    _accel(w, QL, w, DQL, w, QR, n, it, fp, f, w, w, F)
    for s in range(2):
        sg = 1.0 if s == 0 else -1.0
        for i in range(n):
            w[QS + i] = w[QL + i] + sg * h * w[DQL + i]
            w[VS + i] = w[DQL + i] + sg * h * w[F + i]
            w[TS + i] = w[QR + i] + sg * h * w[DQR + i]
        _alpha3(t + sg * h, w, QS, w, VS, w, TS, n, it, fp, f, w, w, AP if s == 0 else AM,
                w, A2S, w, Z2S)
    C4 = it[b + P.c4]
    for i in range(n):
        da3 = (w[AP + i] - w[AM + i]) / (2.0 * h)
        y[Z1 + i] = w[QL + i] - y[Y_QREF * n + i]
        y[Z3 + i] = w[QR + i] - y[A2 + i]
        y[Z4 + i] = w[DQR + i] - y[A3 + i]
        y[Y_TAUCMD * n + i] = (fp[po_nom + P_J * n + i] * (da3 - fp[C4 + i] * y[Z4 + i]
                                                             - y[Z3 + i])
                               - fp[po_nom + P_K * n + i] * (w[QL + i] - w[QR + i])
                               + motor_friction(fp, po_nom, n, i, w[DQR + i]))


@jit
def update(t, x, dx, y, w, it, fp, b):
    """No states."""
    return
