"""fjrun: flexible-joint manipulator tracking-control experiments."""

from fjrun._version import __version__

__all__ = ["__version__", "load_spec", "simulate", "Experiment", "SimResult"]


def __getattr__(name: str):
    # Lazy public surface: `fjrun --help` must not import numba or pandas.
    if name in ("load_spec", "Experiment"):
        from fjrun import spec

        return getattr(spec, name)
    if name == "SimResult":
        from fjrun.result import SimResult

        return SimResult
    if name == "simulate":
        from fjrun import simulation

        return simulation.simulate
    raise AttributeError(f"module 'fjrun' has no attribute {name!r}")
