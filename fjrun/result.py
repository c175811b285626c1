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
    """One run: its id, table, metrics and solver statistics.

    Attributes:
        spec: the validated spec (:class:`fjrun.spec.Experiment`) the run was made from.
        run_id: the content hash of the resolved spec and the code it ran: the same
            spec gives the same id, on any machine.
        timeseries: the time-series table (pandas DataFrame, the store's columns:
            ``t``, the states, the signals, ``e_i``, ``tau_i``, ...).
        metrics: metric name -> value (``itae``, ``iae``, ``ise``, ``max_abs_error``,
            ``max_ss_error``, ``peak_torque``, ...), computed on the full-resolution
            solution.
        stats: the solver's statistics (``method``, ``nfev``, accepted and rejected
            steps, ...).
        wall_time: seconds the run took (build, integration, table, metrics).
        path: the run file, once stored (None before).
        status: ``ok``, ``diverged`` (the error left ``metrics.error_bound``; kept and
            stored) or ``cached`` (read from a store).
        built: the kernel problem, once built (see :attr:`problem`).
    """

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
