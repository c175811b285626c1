"""The solvers: one table of methods, one way to run them, statistics by name.

Compiled integrators run over the fixed loop interface
``closed_loop(t, x, dx, y, w, it, fp)``; each lives in its module with its own
constants and a ``run(problem, T, TS) -> (X, status, t_fail, SolverStats)``
adapter that reads its settings from the spec:

* :mod:`.explicit`: explicit Runge-Kutta methods driven by their tableaux
  (``dopri5`` adaptive with an embedded error estimate, ``rk4`` fixed step);
* :mod:`.rosenbrock`: ``ros34pw2``, linearly implicit (stiff), dense output.

T is the output grid, TS the sample instants (sorted, inside (T[0], T[-1])) on
which a step lands and restarts and the sampled-data loop's per-sample update
runs (empty for the continuous loop). Status codes: :data:`.common.STATUS_TEXT`.
scipy's ``solve_ivp`` methods run the same right-hand side (fjrun.simulation).

Importing this package imports no solver (nor numba): :func:`method` loads one.
"""

from __future__ import annotations

import importlib
from dataclasses import asdict, dataclass

__all__ = ["Method", "METHODS", "SCIPY_METHODS", "METHOD_NAMES", "SAMPLED_METHODS",
           "SolverStats", "method"]


@dataclass(frozen=True)
class Method:
    """One compiled method: where it lives and what it can do."""

    name: str
    module: str  # its module (defines ``run_<name>``)
    adaptive: bool  # error-controlled steps (rtol, atol, atol_states)
    sampled: bool  # runs the sampled-data loop
    compile_seconds: float  # about how long its first compile takes on 2 cores (the notice)

    def runner(self):
        """The method's ``run(problem, T, TS)`` (imports, and so activates, its module)."""
        return getattr(importlib.import_module(self.module), f"run_{self.name}")


METHODS: dict[str, Method] = {
    "dopri5": Method("dopri5", "fjrun.solvers.explicit", True, True, 10.0),
    "rk4": Method("rk4", "fjrun.solvers.explicit", False, True, 8.0),
    "ros34pw2": Method("ros34pw2", "fjrun.solvers.rosenbrock", True, True, 20.0),
}
SCIPY_METHODS = ("Radau", "BDF", "LSODA", "RK45", "RK23", "DOP853")
METHOD_NAMES = (*METHODS, *SCIPY_METHODS)
SAMPLED_METHODS = tuple(k for k, m in METHODS.items() if m.sampled)


def method(name: str) -> Method | None:
    """The compiled method of that name (None: a scipy method)."""
    return METHODS.get(name)


@dataclass
class SolverStats:
    """What a solver reports, named as scipy's ``solve_ivp`` names them where it has
    the quantity: evaluations (nfev), Jacobians (njev), LU factorisations (nlu);
    accepted and rejected steps; and ros34pw2's colouring (colours of its last
    coloured Jacobian, 0: every Jacobian dense; how many were dense)."""

    method: str
    nfev: int
    naccept: int | None = None
    nreject: int | None = None
    njev: int | None = None
    nlu: int | None = None
    jac_colours: int | None = None
    jac_dense: int | None = None

    def as_dict(self) -> dict:
        """The stored form: the quantities the method has (None left out)."""
        return {k: v for k, v in asdict(self).items() if v is not None}
