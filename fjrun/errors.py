"""fjrun's error types. Each carries the CLI exit code it ends a command with
(``exit_code``: 2 bad input, 1 a failed run); the CLI reads the attribute, so an
error's class hierarchy says what it is, not how the command exits.

The one-line formatting of pydantic validation errors lives with the specs
(:mod:`fjrun.spec_messages`).
"""

from __future__ import annotations

__all__ = [
    "FjrunError", "SpecError", "SimulationError", "StoreError", "StoreWriteError",
    "format_validation_error", "require_at_least",
]


class FjrunError(Exception):
    """Base class of fjrun's own errors."""

    exit_code = 1


class SpecError(FjrunError, ValueError):
    """Bad input: a spec, an override or an option."""

    exit_code = 2


class StoreError(FjrunError, ValueError):
    """A results store that cannot be used (a file, unwritable, unreadable catalog)."""

    exit_code = 2


class SimulationError(FjrunError, RuntimeError):
    """A run that failed numerically."""

    exit_code = 1


class StoreWriteError(SimulationError):
    """A finished run that could not be written (disk full...): the run fails."""

    exit_code = 1


def format_validation_error(exc, model) -> str:
    """See :func:`fjrun.spec_messages.format_validation_error`."""
    from fjrun.spec_messages import format_validation_error as fmt

    return fmt(exc, model)


def require_at_least(option: str, value, low) -> None:
    """SpecError ``"<option>: must be >= <low> (got <value>)"`` when value < low (the
    one-line refusal of a command-line count)."""
    if value < low:
        raise SpecError(f"{option}: must be >= {low} (got {value})")
