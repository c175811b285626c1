"""Error types and the one-line formatting of validation errors."""

from __future__ import annotations

import difflib
import typing
from typing import Any

__all__ = ["FjrunError", "SpecError", "SimulationError", "StoreError", "format_validation_error"]


class FjrunError(Exception):
    """Base class of fjrun's own errors."""


class SpecError(FjrunError, ValueError):
    """Bad input: a spec, an override or an option (CLI exit code 2)."""


class StoreError(SpecError):
    """A results store that cannot be used (CLI exit code 2)."""


class SimulationError(FjrunError, RuntimeError):
    """A run that failed numerically (CLI exit code 1)."""


def _model_fields_at(model: Any, loc: tuple) -> list[str] | None:
    """Field names of the pydantic model reached by following ``loc`` from ``model``."""
    from pydantic import BaseModel

    current: Any = model
    for key in loc:
        current = _unwrap(current, key)
        if current is None:
            return None
    if isinstance(current, type) and issubclass(current, BaseModel):
        return list(current.model_fields)
    return None


def _unwrap(tp: Any, key: Any) -> Any:
    from pydantic import BaseModel

    if isinstance(tp, type) and issubclass(tp, BaseModel):
        if isinstance(key, str) and key in tp.model_fields:
            return _strip(tp.model_fields[key].annotation)
        return None
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (list, tuple) and isinstance(key, int):
        return _strip(args[0]) if args else None
    # discriminated union member, e.g. ("controller", "dsc", "foo")
    for arg in args:
        arg = _strip(arg)
        if isinstance(arg, type) and issubclass(arg, BaseModel):
            kind = arg.model_fields.get("kind")
            if kind is not None and key in typing.get_args(kind.annotation):
                return arg
    return None


def _strip(tp: Any) -> Any:
    """Remove Annotated and Optional wrappers."""
    while typing.get_origin(tp) is typing.Annotated:
        tp = typing.get_args(tp)[0]
    args = [a for a in typing.get_args(tp) if a is not type(None)]
    if typing.get_origin(tp) in (typing.Union, getattr(__import__("types"), "UnionType")):
        models = [_strip(a) for a in args]
        if len(models) == 1:
            return models[0]
        return typing.Union[tuple(models)]  # noqa: UP007
    return tp


def _loc_text(loc: tuple, model: Any) -> tuple[str, tuple]:
    """Dotted path, without the union tags pydantic inserts (e.g. 'dsc')."""
    parts: list[str] = []
    clean: list[Any] = []
    for i, key in enumerate(loc):
        if isinstance(key, str) and i > 0 and _fields_is_union_tag(model, tuple(clean), key):
            clean.append(key)  # keep for model lookup, hide from text
            continue
        parts.append(str(key))
        clean.append(key)
    return ".".join(parts), tuple(clean)


def _fields_is_union_tag(model: Any, loc: tuple, key: str) -> bool:
    from pydantic import BaseModel

    current: Any = model
    for k in loc:
        current = _unwrap(current, k)
        if current is None:
            return False
    if isinstance(current, type) and issubclass(current, BaseModel):
        return False
    for arg in typing.get_args(current):
        arg = _strip(arg)
        if isinstance(arg, type) and issubclass(arg, BaseModel):
            kind = arg.model_fields.get("kind")
            if kind is not None and key in typing.get_args(kind.annotation):
                return True
    return False


def format_validation_error(exc: Any, model: Any) -> str:
    """One line per problem: ``dotted.path: message`` (with suggestions for typos)."""
    lines = []
    for err in exc.errors():
        path, clean = _loc_text(tuple(err["loc"]), model)
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            valid = _model_fields_at(model, clean[:-1]) or []
            bad = str(clean[-1])
            close = difflib.get_close_matches(bad, valid, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            msg = f"unknown key{hint}; valid keys: {', '.join(valid)}"
        elif err["type"] == "union_tag_invalid":
            ctx = err.get("ctx", {})
            msg = f"unknown kind {ctx.get('tag')!r}; valid kinds: {ctx.get('expected_tags')}"
        elif err["type"] == "union_tag_not_found":
            msg = "missing 'kind'"
        elif err["type"] == "finite_number":
            msg = "must be a finite number (nan and inf are not allowed)"
        elif err["type"] == "value_error":
            msg = msg.removeprefix("Value error, ")
        value = err.get("input")
        if err["type"] in ("greater_than", "greater_than_equal", "float_type", "int_type",
                           "float_parsing", "int_parsing", "literal_error", "bool_type",
                           "bool_parsing", "string_type", "less_than", "less_than_equal"):
            msg = f"{msg} (got {value!r})"
        lines.append(f"{path}: {msg}" if path else msg)
    return "; ".join(lines)
