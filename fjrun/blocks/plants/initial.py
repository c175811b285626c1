"""The initial plant state, common to every plant kind."""

from __future__ import annotations

from pydantic import Field

from fjrun.blocks.types import FiniteOrList, Model


class Initial(Model):
    """Initial plant state; a scalar applies to every joint."""

    q_link: FiniteOrList = Field(0.0, description="link position q_l(0) [rad]")
    dq_link: FiniteOrList = Field(0.0, description="link velocity dq_l(0) [rad/s]")
    q_motor: FiniteOrList = Field(0.0, description="motor position q_r(0) [rad]")
    dq_motor: FiniteOrList = Field(0.0, description="motor velocity dq_r(0) [rad/s]")
