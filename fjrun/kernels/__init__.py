"""Compiled closed-loop kernels over flat float64 arrays (the hot path).

Nothing here imports the solver front end, the store or the CLI. Every
kernel takes the same argument tuple (see :mod:`fjrun.kernels.layout`), so one
compiled integrator serves every plant and controller.
"""
