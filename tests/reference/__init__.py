"""Independent reference implementations for the tests (NumPy + scipy, no fjrun kernels)."""
