"""The spec vocabulary every block's pydantic model uses (numbers, terms, models).

Kept apart from :mod:`fjrun.spec` so that block modules can define their spec
models without importing the experiment model (which is built from them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field

from fjrun.errors import SpecError


def _no_bool(value: Any) -> Any:
    """Numbers only: pydantic would otherwise read true/false as 1.0/0.0."""
    if isinstance(value, bool):
        raise ValueError(f"must be a number, not {str(value).lower()}")
    return value


Number = Annotated[float, BeforeValidator(_no_bool)]
Finite = Annotated[Number, Field(allow_inf_nan=False)]
Positive = Annotated[Number, Field(gt=0, allow_inf_nan=False)]
NonNegative = Annotated[Number, Field(ge=0, allow_inf_nan=False)]
PositiveOrList = Positive | list[Positive]
NonNegativeOrList = NonNegative | list[NonNegative]
FiniteOrList = Finite | list[Finite]
FilterInit = Literal["input", "zero"]


class Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Sine(Model):
    """amplitude * sin(omega t + phase)."""

    kind: Literal["sine"]
    amplitude: Finite = Field(description="amplitude [signal unit]")
    omega: Finite = Field(description="angular frequency [rad/s]")
    phase: Finite = Field(0.0, description="phase [rad]")
    joint: int | None = Field(None, ge=1, description="joint (1-based); none = every joint")


class Constant(Model):
    """A constant value."""

    kind: Literal["constant"]
    value: Finite = Field(description="value [signal unit]")
    joint: int | None = Field(None, ge=1, description="joint (1-based); none = every joint")


Term = Annotated[Sine | Constant, Field(discriminator="kind")]


def per_joint(value: float | list[float] | None, n: int, field: str) -> list[float] | None:
    """Broadcast a scalar-or-list field to n joints."""
    if value is None:
        return None
    if isinstance(value, list):
        if len(value) != n:
            raise SpecError(f"{field}: expected {n} value(s) (one per joint), got {len(value)}")
        return [float(v) for v in value]
    if not math.isfinite(value):
        raise SpecError(f"{field}: must be finite")
    return [float(value)] * n


def check_lengths(fields: list[tuple[str, Any]], n: int) -> None:
    """ValueError naming the first per-joint list whose length is not n."""
    for where, value in fields:
        if isinstance(value, list) and len(value) != n:
            raise ValueError(
                f"{where}: expected {n} value{'s' if n > 1 else ''} (one per joint), "
                f"got {len(value)}"
            )


@dataclass
class Packed:
    """What a block's ``pack`` hands the builder (all offsets relative to the block).

    params: its float parameters (placed in fp at the block's B_PO);
    ints: its extra ints (it[b + B_EXTRA + k], in the order of the module's INTS);
    x0: its initial states; states, signals: their names without the block prefix
    (the builder prefixes them with the kind); work: its scratch floats.
    rank_one: the block's rank-one column groups, (first state, count, stride,
    scratch offset of the coefficients) relative to its states and scratch: states
    on which the loop depends only through one sum sum_k c_k x[first + k stride]
    (and each through its own rate), with c_k in the scratch after every evaluation
    (an RBF network's output for one joint: W^T psi, c = psi). The stiff solver's
    Jacobian takes each group's columns from one evaluation (sim.jacobian).
    dims: the block's own dimensions that its ``LAYOUT``'s sizes name besides n
    (fjrun.blocks.fields), e.g. the number of RBF centres.
    """

    params: np.ndarray = field(default_factory=lambda: np.zeros(0))
    ints: list[int] = field(default_factory=list)
    x0: np.ndarray = field(default_factory=lambda: np.zeros(0))
    states: list[str] = field(default_factory=list)
    signals: list[str] = field(default_factory=list)
    work: int = 0
    rank_one: list[tuple[int, int, int, int]] = field(default_factory=list)
    dims: dict[str, int] = field(default_factory=dict)


def joint_names(base: str, n: int) -> list[str]:
    """base_1, ..., base_n: the naming rule for per-joint states and signals."""
    return [f"{base}_{i + 1}" for i in range(n)]


def rows(n: int, values: list) -> np.ndarray:
    """Per-joint parameter rows, flattened row after row (row r, joint i at r * n + i)."""
    return np.ascontiguousarray(np.array(values, dtype=np.float64).reshape(len(values), n)).ravel()
