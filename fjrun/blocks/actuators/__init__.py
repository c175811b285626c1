"""Actuator blocks: commanded torque y[tau_cmd] -> applied torque y[tau]."""
