"""Independent references (NumPy + Pinocchio) for fjrun's compiled multi-joint code."""
