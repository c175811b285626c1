"""One-line messages for pydantic validation errors of specs: ``dotted.path: problem``,
with suggestions for misspelt keys and one message for a value that may be a
number, a list or a table."""

from __future__ import annotations

import difflib
import math
import re
import types
import typing
from typing import Any

__all__ = ["format_validation_error", "closest"]


# ------------------------------------------------------------ type walking

_UNION_ORIGINS = (typing.Union, types.UnionType)


def _is_model(tp: Any) -> bool:
    from pydantic import BaseModel

    return isinstance(tp, type) and issubclass(tp, BaseModel)


def _strip(tp: Any) -> Any:
    """Remove Annotated and Optional wrappers (a union of several members stays a union)."""
    while typing.get_origin(tp) is typing.Annotated:
        tp = typing.get_args(tp)[0]
    if typing.get_origin(tp) in _UNION_ORIGINS:
        members = [_strip(a) for a in typing.get_args(tp) if a is not type(None)]
        if len(members) == 1:
            return members[0]
        return typing.Union[tuple(members)]  # noqa: UP007
    return tp


def _is_union(tp: Any) -> bool:
    return typing.get_origin(tp) in _UNION_ORIGINS


def _kind_member(tp: Any, key: Any) -> Any:
    """The member of a discriminated union whose ``kind`` literal is ``key``."""
    for arg in typing.get_args(tp):
        arg = _strip(arg)
        if _is_model(arg):
            kind = arg.model_fields.get("kind")
            if kind is not None and key in typing.get_args(_strip(kind.annotation)):
                return arg
    return None


def _tag_member(tp: Any, tag: str) -> Any:
    """The member of a plain union that pydantic names ``tag`` (e.g. 'list[float]', 'Spans')."""
    members = [_strip(a) for a in typing.get_args(tp)]
    for m in members:
        if _is_model(m) and m.__name__ == tag:
            return m
    if tag.startswith("list["):
        for m in members:
            if typing.get_origin(m) is list:
                return m
    for m in members:
        if not _is_model(m) and typing.get_origin(m) is not list:
            return m
    return None


def _child(tp: Any, key: Any) -> Any:
    if _is_model(tp):
        if isinstance(key, str) and key in tp.model_fields:
            return _strip(tp.model_fields[key].annotation)
        return None
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (list, tuple) and isinstance(key, int):
        return _strip(args[0]) if args else None
    if origin is dict and len(args) == 2:
        return _strip(args[1])
    return None


def _walk(model: Any, loc: tuple) -> tuple[list[str], str | None, str | None, Any]:
    """Follow ``loc`` through the types from ``model``.

    Returns the user-visible path parts (pydantic's union tags removed), the
    dotted path of the innermost plain union met (or None) with the tag of the
    branch taken, and the type reached (None where it cannot be followed).
    """
    parts: list[str] = []
    site: str | None = None
    tag: str | None = None
    current: Any = model
    for key in loc:
        if current is not None and _is_union(current) and isinstance(key, str):
            member = _kind_member(current, key)
            if member is not None:  # discriminated union: 'dsc', 'sine', ...
                current = member
                continue
            site, tag = ".".join(parts), key  # plain union: 'constrained-float', ...
            current = _tag_member(current, key)
            continue
        parts.append(str(key))
        current = _child(current, key) if current is not None else None
    return parts, site, tag, current


# --------------------------------------------------------------- messages

_SHAPE_TYPES = {
    "float_type", "float_parsing", "int_type", "int_parsing", "list_type", "tuple_type",
    "dict_type", "model_type", "model_attributes_type", "bool_type", "bool_parsing",
    "string_type", "literal_error",
}
_GOT_TYPES = _SHAPE_TYPES | {
    "greater_than", "greater_than_equal", "less_than", "less_than_equal", "int_from_float",
    "string_too_short", "string_too_long", "too_short", "too_long", "finite_number",
}
_BOUND_TYPES = {"greater_than", "greater_than_equal", "less_than", "less_than_equal"}
_MAX_PROBLEMS = 3


def _short_repr(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _describe_tag(tag: str) -> str:
    if tag.startswith("list["):
        inner = tag[5:]
        return "a list of numbers" if ("float" in inner or "int" in inner) else "a list"
    if "float" in tag:
        return "a number"
    if "int" in tag:
        return "an integer"
    if "str" in tag:
        return "a string"
    if "bool" in tag:
        return "true or false"
    if tag[:1].isupper():
        return "a table"
    return tag


def closest(bad: str, valid: list[str] | tuple[str, ...]) -> str | None:
    """The valid name a typo most likely meant, ignoring case ('rk45' -> 'RK45',
    'DSC' -> 'dsc', 'Dopri' -> 'dopri5'); None when none is close."""
    valid = [str(v) for v in valid]
    same = [v for v in valid if v.lower() == str(bad).lower()]
    if same:
        return same[0]
    lower = {v.lower(): v for v in valid}
    close = difflib.get_close_matches(str(bad).lower(), list(lower), n=1, cutoff=0.6)
    return lower[close[0]] if close else None


def _literals(expected: str) -> list[str]:
    """The choices of a pydantic literal error's ``expected`` text ("'a', 'b' or 'c'")."""
    return re.findall(r"'((?:[^'\\]|\\.)*)'", expected)


def _suggest(bad: str, model: Any) -> list[str]:
    """Valid keys close to ``bad``: spelling, case, or a word of a field's description."""
    valid = list(model.model_fields)
    same_case = [k for k in valid if k.lower() == bad.lower()]
    if same_case:
        return same_case[:1]
    close = difflib.get_close_matches(bad, valid, n=1, cutoff=0.6)
    if close:
        return close
    word = bad.lower().replace("_", " ")
    by_doc = [
        k for k, f in model.model_fields.items()
        if word in " ".join((f.description or "").lower().split("[")[0].split()[:3])
    ]
    return by_doc if 0 < len(by_doc) <= 2 else []


def _reword(msg: str) -> str:
    for old, new in (("Input should be", "must be"), ("String should", "must"),
                     ("List should", "must"), ("Value should", "must")):
        if msg.startswith(old):
            return new + msg[len(old):]
    return msg


def _one(err: dict, model: Any) -> tuple[str, str, dict]:
    """(path, message, info) for one pydantic error."""
    loc = tuple(err["loc"])
    parts, site, tag, _ = _walk(model, loc)
    kind = err["type"]
    msg = err["msg"]
    info = {"site": site, "tag": tag, "type": kind, "parts": parts, "input": err.get("input")}
    value = err.get("input")
    if isinstance(value, float) and not math.isfinite(value) and kind in _BOUND_TYPES:
        kind = info["type"] = "finite_number"  # nan fails 'gt 0' before the finite check
    if kind == "extra_forbidden":
        _, _, _, parent = _walk(model, loc[:-1])
        bad = str(loc[-1])
        if _is_model(parent):
            hints = _suggest(bad, parent)
            info["suggested"] = hints
            said = " or ".join(f"'{h}'" for h in hints)
            valid = ", ".join(parent.model_fields)
            msg = (f"unknown key (did you mean {said}?); valid keys: {valid}" if hints
                   else f"unknown key; valid keys: {valid}")
        else:
            msg = "unknown key"
    elif kind == "union_tag_invalid":
        ctx = err.get("ctx", {})
        tag, expected = ctx.get("tag"), str(ctx.get("expected_tags", ""))
        close = closest(str(tag), [t.strip(" '\"") for t in expected.split(",")])
        hint = f" (did you mean {close!r}?)" if close else ""
        msg = f"unknown kind {tag!r}{hint}; valid kinds: {expected}"
        from fjrun.blocks.plugins import REJECTED

        if tag in REJECTED:  # an installed plug-in of that kind that could not be used
            msg += f"; {REJECTED[tag]}"
    elif kind == "union_tag_not_found":
        _, _, _, here = _walk(model, loc)
        kinds = [
            repr(k) for a in typing.get_args(here) if _is_model(_strip(a))
            and "kind" in _strip(a).model_fields
            for k in typing.get_args(_strip(_strip(a).model_fields["kind"].annotation))
        ] if here is not None and _is_union(here) else []
        msg = "missing 'kind'" + (f"; valid kinds: {', '.join(kinds)}" if kinds else "")
    elif kind in ("float_type", "float_parsing"):
        msg = "must be a number"
    elif kind in ("int_type", "int_parsing"):
        msg = "must be an integer"
    elif kind in ("bool_type", "bool_parsing"):
        msg = "must be true or false"
    elif kind == "string_type":
        msg = "must be a string"
    elif kind in ("model_type", "model_attributes_type", "dict_type"):
        msg = "must be a table"
    elif kind == "missing":
        msg = "missing required key"
    elif kind == "finite_number":
        msg = "must be a finite number"
    elif kind == "int_from_float":
        msg = "must be a whole number"
    elif kind == "value_error":
        msg = msg.removeprefix("Value error, ")
        field = re.match(r"([A-Za-z_][\w.\[\]]*): ", msg)
        if field:  # a model validator naming its field: 'dt_out: ...'
            parts = parts + [field.group(1)]
            msg = msg[field.end():]
    else:
        msg = _reword(msg)
    if kind == "literal_error" and isinstance(value, str):
        close = closest(value, _literals(str(err.get("ctx", {}).get("expected", ""))))
        if close is not None and close != value:
            msg = f"{msg} (got {value!r}; did you mean {close!r}?)"
            kind = "literal_suggested"  # the input is quoted above
    if kind == "literal_error" and isinstance(value, bool):
        word = str(value).lower()  # --set x=true reads a boolean, not the text 'true'
        msg = f"{msg} (got {word}, a boolean; quote it, \"{word}\", for the text)"
    elif kind in _GOT_TYPES:
        msg = f"{msg} (got {_short_repr(value)})"
    return ".".join(parts), msg, info


def _pick_branches(items: list[tuple[str, str, dict]]) -> list[tuple[str, str, dict]]:
    """Of the errors each branch of a plain union (number | list | table) reports, keep
    the branches that match the shape of the input; collapse to one line if none does."""
    out: list[tuple[str, str, dict]] = []
    groups: dict[str, list[tuple[str, str, dict]]] = {}
    order: list[Any] = []
    for item in items:
        site = item[2]["site"]
        if site is None:
            order.append(item)
        else:
            if site not in groups:
                groups[site] = []
                order.append(site)
            groups[site].append(item)
    for entry in order:
        if not isinstance(entry, str):
            out.append(entry)
            continue
        group = groups[entry]

        def shape(item, site=entry):
            return item[2]["type"] in _SHAPE_TYPES and item[0] == site

        real = [it for it in group if not shape(it)]
        if real:
            out.extend(real)
            continue
        tags: list[str] = []
        for it in group:
            d = _describe_tag(it[2]["tag"] or "")
            if d not in tags:
                tags.append(d)
        got = _short_repr(group[0][2]["input"])
        alts = tags[0] if len(tags) == 1 else f"{', '.join(tags[:-1])} or {tags[-1]}"
        out.append((entry, f"must be {alts} (got {got})", group[0][2]))
    return out


def format_validation_error(exc: Any, model: Any) -> str:
    """One line: ``dotted.path: problem`` for each problem, joined by '; '.

    Typos get suggestions from the valid keys, the alternatives of a value that
    may be a number, a list or a table are merged into one message, and a
    'missing' error explained by a misspelt key next to it is dropped.
    """
    items = _pick_branches([_one(err, model) for err in exc.errors()])
    suggested = {
        ".".join(it[2]["parts"][:-1] + [s]) for it in items for s in it[2].get("suggested", [])
    }
    items = [it for it in items if not (it[2]["type"] == "missing" and it[0] in suggested)]
    items.sort(key=lambda it: it[2]["type"] != "extra_forbidden")  # typos first (stable)
    lines = []
    for path, msg, _ in items:
        line = f"{path}: {msg}" if path else msg
        if line not in lines:
            lines.append(line)
    extra = len(lines) - _MAX_PROBLEMS
    text = "; ".join(lines[:_MAX_PROBLEMS])
    if extra > 0:
        text += f"; and {extra} more problem{'s' if extra > 1 else ''}"
    return text.replace("\n", " ")
