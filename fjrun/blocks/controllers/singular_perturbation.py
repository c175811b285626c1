"""Composite (singular perturbation) control for stiff joints, n joints.

Spong (1987), "Modeling and control of elastic joint robots", ASME J. Dynamic
Systems, Measurement, and Control 109(4), 310-319. For stiff joints (K large)
the arm splits into a slow rigid subsystem, the reduced model of K -> infinity
(q_r = q_l):

    (D(q_l) + J) ddq_l + C(q_l, dq_l) dq_l + G(q_l) = tau_s

and a fast subsystem, the joint deflection oscillating at about sqrt(K / J).
The composite control is the rigid computed-torque law plus fast damping:

    tau   = tau_s + tau_f
    tau_s = (D(q_l) + J) [ddq_ld - Kd (dq_l - dq_ld) - Kp (q_l - q_ld)] + C(q_l, dq_l) dq_l + G(q_l)
    tau_f = Kv (dq_l - dq_r)

with the nominal D, C, G, J. Here the first-order (in 1/K) correction terms of
the corrected composite law are not used: it is the plain composite law, exact
in the rigid limit only. On the paper's arm (k = 10 N m/rad, a link mode at
3.85 rad/s with the motor locked) the joints are far from stiff, so the slow law's neglected
deflection dynamics show in the tracking error; that is what this baseline is
for. It measures q_l, dq_l and dq_r (not q_r).

Parameters kp, kd, kv (n each); signals tau_slow, tau_fast; no states
(fields: :data:`LAYOUT`).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field

from fjrun._jit import jit
from fjrun.blocks.fields import Layout
from fjrun.blocks.layout import (
    IT_N,
    IT_WMEAS,
    M_DQ_LINK,
    M_DQ_MOTOR,
    M_Q_LINK,
    P_J,
    W_REF,
    Y_DQREF,
    Y_QREF,
    Y_TAUCMD,
)
from fjrun.blocks.linalg import matvec
from fjrun.blocks.plants.dispatch import mass_and_bias, nominal_plant
from fjrun.blocks.types import Model, Packed, PositiveOrList, check_lengths, joint_names, per_joint

KIND = "singular-perturbation"
LABEL = "singular perturbation (Spong 1987)"
SHORT_LABEL = "singular perturbation"
STYLE = {"color": "#9467bd", "ls": "-.", "label": LABEL}
MEASURES_VELOCITY = True
MEASURES = ("q_link", "dq_link", "dq_motor")
STATES = ()
SIGNALS = ("tau_slow", "tau_fast")
INTS = ()
GAINS = ("kp", "kd", "kv")
LAYOUT = Layout(
    INTS,
    params={g: "n" for g in GAINS},
    signals={s: "n" for s in SIGNALS},
    scratch={
        "mass": "n * n",  # D(q_l), row-major
        "acc": "n",  # the outer loop's commanded link acceleration
        "mass_acc": "n",  # D(q_l) times it
        "coriolis": "n",
        "gravity": "n",
    },
)
P, _, Y, W = LAYOUT.slots
TUNED_GAINS = ("kp", "kd", "kv")  # compare --tune


class Spec(Model):
    """Spong's composite control: rigid computed torque + fast damping Kv (dq_l - dq_r)."""

    kind: Literal["singular-perturbation"]
    kp: PositiveOrList = Field(
        4.0, description="rigid-loop position gain Kp [1/s^2]; per joint or one for all")
    kd: PositiveOrList = Field(
        4.0, description="rigid-loop velocity gain Kd [1/s]; per joint or one for all")
    kv: PositiveOrList = Field(
        4.0, description="fast damping gain Kv on dq_l - dq_r [N m s/rad]; per joint or one "
        "for all")


def reading(ctrl: dict) -> str:
    # the signals it reads (the link state and the motor velocity, not q_motor; MEASURES)
    return "q_l, dq_l, dq_r"


def check(ctrl: Spec, n: int) -> None:
    """Per-joint gain lists of length n (called when the spec is validated)."""
    check_lengths([(f"controller.{g}", getattr(ctrl, g)) for g in GAINS], n)


def pack(spec, n: int, x0_plant) -> Packed:
    ctrl = spec.controller
    params = [per_joint(getattr(ctrl, g), n, f"controller.{g}") for g in GAINS]
    return Packed(params=np.array(params, dtype=np.float64).ravel(),
                  signals=[s for base in SIGNALS for s in joint_names(base, n)],
                  work=LAYOUT.size("scratch", n=n))


@jit
def output(t, x, dx, y, w, it, fp, b):
    """y[tau_cmd], y[tau_slow], y[tau_fast] from q_l, dq_l, dq_r and the reference
    (fields: :data:`LAYOUT`)."""
    n = it[IT_N]
    model, po_nom, okw = nominal_plant(it)
    om = it[IT_WMEAS]
    QL, DQL, DQR = om + M_Q_LINK * n, om + M_DQ_LINK * n, om + M_DQ_MOTOR * n
    TS, TF = it[b + Y.tau_slow], it[b + Y.tau_fast]
    KP, KD, KV = it[b + P.kp], it[b + P.kd], it[b + P.kv]
    QD, DQD = Y_QREF * n, Y_DQREF * n
    oM, oa, ov = it[b + W.mass], it[b + W.acc], it[b + W.mass_acc]
    oc, og = it[b + W.coriolis], it[b + W.gravity]
    for i in range(n):
        # outer loop: commanded link acceleration
        w[oa + i] = (w[W_REF + i] - fp[KD + i] * (w[DQL + i] - y[DQD + i])
                     - fp[KP + i] * (w[QL + i] - y[QD + i]))
    mass_and_bias(model, fp, po_nom, w, QL, w, DQL, n, w, oM, w, oc, w, og, w, okw)
    matvec(w, oM, w, oa, n, w, ov)
    for i in range(n):
        # slow: computed torque on the reduced model (D + J) ddq + C dq + G = tau_s
        y[TS + i] = w[ov + i] + fp[po_nom + P_J * n + i] * w[oa + i] + w[oc + i] + w[og + i]
        # fast: damping of the joint deflection rate
        y[TF + i] = fp[KV + i] * (w[DQL + i] - w[DQR + i])
        y[Y_TAUCMD * n + i] = y[TS + i] + y[TF + i]


@jit
def update(t, x, dx, y, w, it, fp, b):
    """No states."""
    return
