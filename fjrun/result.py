"""The result of one run, fresh or read from a store.

Imports neither the builder nor the simulation (nor numba): the kernel problem
of a run is built only when asked for (``result.problem``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

__all__ = ["SimResult"]


@dataclass
class SimResult:
    """One run: its id, table, metrics and solver statistics."""

    spec: Any  # fjrun.spec.Experiment
    run_id: str
    timeseries: Any  # pandas.DataFrame with the store's columns
    metrics: dict[str, float]
    stats: dict[str, Any]
    wall_time: float
    path: str | None = None
    status: str = "ok"
    built: Any = field(default=None, repr=False)  # the fjrun.build.Problem, once built

    @property
    def problem(self):
        """The kernel problem of this run's spec (built on first use)."""
        if self.built is None:
            from fjrun.build import build

            self.built = build(self.spec)
        return self.built
