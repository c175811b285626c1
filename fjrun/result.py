"""The result of one run, fresh or read from a store.

Imports neither the builder nor the simulation (nor numba): the kernel problem
of a run is built only when asked for (``result.problem``).
"""

from __future__ import annotations

from typing import Any

__all__ = ["Columns", "SimResult", "as_columns"]


class Columns:
    """A time-series table as float64 columns, read without pandas.

    ``names`` are the column names and ``block[k]`` the values of column k (one
    C-contiguous row per column, so each column is contiguous). Indexing by name
    gives a numpy array; :meth:`to_pandas` the DataFrame (no copy). The metrics,
    the store and the command line read a fresh run through it, so ``fjrun
    simulate`` never imports pandas; :attr:`SimResult.timeseries` converts on first
    use.
    """

    def __init__(self, names, block):
        self.columns = list(names)
        self.block = block
        self._index = {name: k for k, name in enumerate(self.columns)}
        if len(self._index) != len(self.columns):
            raise ValueError("duplicate column names")

    def __getitem__(self, name: str):
        return self.block[self._index[name]]

    def __contains__(self, name: str) -> bool:
        return name in self._index

    def __len__(self) -> int:
        return int(self.block.shape[1]) if self.block.ndim == 2 else 0

    def take(self, rows) -> Columns:
        """The table of those rows (a list of indices or a slice)."""
        return Columns(self.columns, self.block[:, rows])

    def to_pandas(self):
        """The pandas DataFrame of these columns (the values are shared, not copied)."""
        import pandas as pd

        return pd.DataFrame(self.block.T, columns=self.columns, copy=False)

    @classmethod
    def from_arrow(cls, table) -> Columns:
        """The columns of a pyarrow Table of float columns."""
        import numpy as np

        from fjrun.arrow import to_numpy

        names = table.column_names
        block = np.empty((len(names), table.num_rows))
        for k, name in enumerate(names):
            block[k] = to_numpy(table.column(name))
        return cls(names, block)


def as_columns(table) -> Columns:
    """``table`` (:class:`Columns` or a pandas DataFrame of float columns) as Columns."""
    if isinstance(table, Columns):
        return table
    return Columns([str(c) for c in table.columns], table.to_numpy(dtype=float).T.copy())


class SimResult:
    """One run: its id, table, metrics and solver statistics.

    Attributes:
        spec: the validated spec (:class:`fjrun.spec.Experiment`) the run was made from.
        run_id: the content hash of the resolved spec and the code it ran: the same
            spec gives the same id, on any machine.
        timeseries: the time-series table (pandas DataFrame, the store's columns:
            ``t``, the states, the signals, ``e_i``, ``tau_i``, ...), made on first
            use from :attr:`columns`.
        columns: the same table as :class:`Columns` (numpy arrays by name, no pandas).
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

    def __init__(self, spec: Any, run_id: str, timeseries: Any, metrics: dict[str, float],
                 stats: dict[str, Any], wall_time: float, path: str | None = None,
                 status: str = "ok", built: Any = None):
        self.spec = spec  # fjrun.spec.Experiment
        self.run_id = run_id
        self._table = timeseries  # Columns or a pandas DataFrame
        self.metrics = metrics
        self.stats = stats
        self.wall_time = wall_time
        self.path = path
        self.status = status
        self.built = built  # the fjrun.build.Problem, once built

    def __repr__(self) -> str:
        return (f"SimResult(run_id={self.run_id!r}, status={self.status!r}, "
                f"itae={self.metrics.get('itae')!r}, path={self.path!r})")

    @property
    def timeseries(self):
        """The time-series table as a pandas DataFrame (converted once, on first use)."""
        if isinstance(self._table, Columns):
            self._table = self._table.to_pandas()
        return self._table

    @property
    def columns(self) -> Columns:
        """The time-series table as :class:`Columns` (no pandas import for a fresh or
        stored run until :attr:`timeseries` is asked for)."""
        return as_columns(self._table)

    @property
    def problem(self):
        """The kernel problem of this run's spec (built on first use)."""
        if self.built is None:
            from fjrun.build import build

            self.built = build(self.spec)
        return self.built
