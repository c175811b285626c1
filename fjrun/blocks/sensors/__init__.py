"""Measurement blocks: what the controller receives (see docs/extending.md)."""
