"""Checks of a spec before it runs (``fjrun validate``): each controller's own check
at the initial state (its module's ``initial_report(problem)`` hook: the proposed
controller's surrogate-loop margins, fjrun.stability), on the built problem.

This module builds the problem, so no block imports it (the hook takes the
problem instead).
"""

from __future__ import annotations

__all__ = ["initial_report"]


def initial_report(spec):
    """The controller's own check at the initial state (its module's ``initial_report``
    hook, on the built problem); None for a controller without one."""
    from fjrun.blocks.registry import controller_hook

    hook = controller_hook(spec.controller.kind, "initial_report")
    if hook is None:
        return None
    from fjrun.build import build

    return hook(build(spec))
