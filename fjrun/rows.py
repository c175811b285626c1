"""Catalog rows: their provenance (overrides, sweep points, labels) and the sweeps
they belong to. Shared by the report tables and the figures."""

from __future__ import annotations

import json
import math
from typing import Any

__all__ = ["RUN_COLUMNS", "overrides_of_row", "point_values", "provenance_of_row",
           "swept_params", "sweep_kind"]

RUN_COLUMNS = ["name", "scenario", "controller", "reading", "status"]


def _text(v: Any) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    return str(v)


def overrides_of_row(row) -> list[str]:
    """The --set strings a catalog row was run with ([] when none or unknown)."""
    text = _text(row.get("overrides") if hasattr(row, "get") else None)
    if not text:
        return []
    try:
        out = json.loads(text)
    except json.JSONDecodeError:
        return [text]
    return [str(o) for o in out] if isinstance(out, list) else [str(out)]


def point_values(row) -> dict[str, Any]:
    """A sweep point's values ({} for a single run or a catalog without them)."""
    text = _text(row.get("point") if hasattr(row, "get") else None)
    if not text:
        return {}
    try:
        out = json.loads(text)
    except json.JSONDecodeError:
        return {}
    return out if isinstance(out, dict) else {}


def provenance_of_row(row) -> dict[str, str]:
    """label (a sweep point named after its values, else the run name), overrides
    (space separated --set strings) and source (the spec file) of a catalog row."""
    return {"label": _text(row.get("label")) or _text(row.get("name")),
            "overrides": " ".join(overrides_of_row(row)),
            "source": _text(row.get("source"))}


def swept_params(cat) -> list[str]:
    """The swept paths of the rows' sweep points, in sweep order; 'controller'
    (the controller column already shows it) and internal keys left out."""
    seen: dict[str, None] = {}
    for _, r in cat.iterrows():
        for k in point_values(r):
            if not k.startswith("_") and k not in RUN_COLUMNS:
                seen.setdefault(k, None)
    return list(seen)


def sweep_kind(cat) -> str:
    """'grid' when every row is a point of a deterministic sweep, else 'random'
    (rows recorded without point values are summarised as before)."""
    kinds = {point_values(r).get("_kind") for _, r in cat.iterrows()}
    return "grid" if kinds == {"grid"} else "random"
