"""Independent reference implementations for the tests (NumPy + scipy, NumPy + Pinocchio for
the multi-joint code), written from the equations, never from fjrun's kernels."""
