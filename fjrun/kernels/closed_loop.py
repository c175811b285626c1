"""Re-exports of the compiled loop (fjrun.blocks.loop)."""

from fjrun.blocks.loop import closed_loop, controller_only, rhs, signals_on_grid  # noqa: F401
