"""Compatibility names for the compiled kernels (now in fjrun.blocks and fjrun.solvers).

``fjrun.kernels.proposed``, ``.dsc``, ``.closed_loop`` and ``.integrate`` re-export
the block functions (compiled: importing them activates the JIT); ``borrow`` is
the hot-path intrinsic used by the loop and the integrators.
"""
