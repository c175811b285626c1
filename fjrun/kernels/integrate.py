"""Re-exports of the compiled integrators (fjrun.solvers)."""

from fjrun.solvers.common import STATUS_TEXT  # noqa: F401
from fjrun.solvers.explicit import dopri5, rk4  # noqa: F401
from fjrun.solvers.rosenbrock import ros34pw2  # noqa: F401
