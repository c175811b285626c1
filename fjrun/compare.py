"""The paper comparison: proposed vs standard DSC, nominal and robust scenarios."""

from __future__ import annotations

from importlib import resources
from typing import Any

__all__ = ["PAPER_VALUES", "paper_spec_paths", "run_comparison", "comparison_rows", "SCENARIOS"]

SCENARIOS = ("nominal", "robust")
CONTROLLERS = ("proposed", "dsc")

# What Jia (2023) reports (section 4); the robust case has figures only.
PAPER_VALUES: dict[tuple[str, str], dict[str, float]] = {
    ("nominal", "proposed"): {"itae": 0.0093, "max_ss_error": 0.0018},
    ("nominal", "dsc"): {"itae": 0.4513, "max_ss_error": 0.0191},
}


def paper_spec_paths(scenarios=SCENARIOS) -> list[tuple[str, str, Any]]:
    """(scenario, controller, path) of the packaged paper experiments."""
    base = resources.files("fjrun.paper")
    return [(s, c, base / f"paper-{s}-{c}.toml") for s in scenarios for c in CONTROLLERS]


def run_comparison(store, scenarios=SCENARIOS, overrides: list[str] | None = None):
    """Run (or reuse from the store) the paper experiments; returns SimResults."""
    from fjrun.simulation import simulate
    from fjrun.spec import load_spec

    specs = [(s, c, load_spec(p, overrides)) for s, c, p in paper_spec_paths(scenarios)]
    return [(s, c, simulate(spec, store)) for s, c, spec in specs]


def comparison_rows(results) -> list[dict[str, Any]]:
    """One row per scenario x controller with metrics, paper values and ratios."""
    by_key = {(s, c): r for s, c, r in results}
    rows = []
    for (s, c), r in by_key.items():
        other = by_key.get((s, "dsc"))
        paper = PAPER_VALUES.get((s, c), {})
        row = {
            "scenario": s,
            "controller": c,
            "name": r.spec.name,
            "run_id": r.run_id,
            "status": r.status,
            "path": r.path,
            "reading": _reading(r.spec),
            "metrics": dict(r.metrics),
            "paper": paper,
            "itae_ratio_dsc_over_this": (other.metrics["itae"] / r.metrics["itae"])
            if other is not None and c != "dsc" and r.metrics["itae"] > 0 else None,
        }
        rows.append(row)
    return rows


def _reading(spec) -> str:
    from fjrun.spec import resolved_dict
    from fjrun.store import reading_of

    return reading_of(resolved_dict(spec))
