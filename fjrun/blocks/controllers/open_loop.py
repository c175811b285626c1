"""A prescribed motor torque tau(t), a sum of terms, for plant checks (no feedback).

Parameters: its term table (``terms`` rows of TERM_COLS, signal id SIG_TORQUE;
fields: :data:`LAYOUT`).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field

from fjrun._jit import jit
from fjrun.blocks.fields import Layout
from fjrun.blocks.layout import B_PN, IT_N, SIG_TORQUE, TERM_COLS, Y_TAUCMD
from fjrun.blocks.signals import eval_signal, term_rows
from fjrun.blocks.types import Model, Packed, Term

KIND = "open-loop"
LABEL = "open loop (prescribed torque)"
SHORT_LABEL = "open loop"
MEASURES = ()  # it reads no measurement (tables' "measures": none)
STATES = ()
SIGNALS = ()
INTS = ()
LAYOUT = Layout(INTS, params={"torque": f"terms * {TERM_COLS}"})
P, _, _, _ = LAYOUT.slots


class Spec(Model):
    """A prescribed motor torque tau(t), for plant checks (no feedback)."""

    kind: Literal["open-loop"]
    torque: list[Term] = Field(default_factory=list, description="tau(t) [N m]")


def reading(ctrl: dict) -> str:
    return "open-loop"


def pack(spec, n: int, x0_plant) -> Packed:
    rows = term_rows([(SIG_TORQUE, spec.controller.torque)])
    return Packed(params=np.array(rows, dtype=np.float64).reshape(-1),
                  dims={"terms": len(rows)})


@jit
def output(t, x, dx, y, w, it, fp, b):
    """y[tau_cmd] = the term table's torque at t."""
    n = it[IT_N]
    eval_signal(fp, it[b + P.torque], it[b + B_PN] // TERM_COLS, SIG_TORQUE, t, 0, n, y,
                Y_TAUCMD * n)


@jit(inline=True)
def update(t, x, dx, y, w, it, fp, b):
    """No states."""
    return
