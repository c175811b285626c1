"""The paper comparison: proposed vs standard DSC, nominal and robust scenarios."""

from __future__ import annotations

from importlib import resources
from typing import Any

__all__ = ["BENCHMARKS", "PAPER_VALUES", "paper_spec_paths", "paper_run_ids", "run_comparison",
           "comparison_rows", "SCENARIOS"]

SCENARIOS = ("nominal", "robust")
CONTROLLERS = ("proposed", "dsc")  # the paper's controllers (its experiment files' names)
BASELINE = CONTROLLERS[1]  # the paper's reference: the ratio column is its ITAE over a run's

# What Jia (2023) reports (section 4); the robust case has figures only.
PAPER_VALUES: dict[tuple[str, str], dict[str, float]] = {
    ("nominal", "proposed"): {"itae": 0.0093, "max_ss_error": 0.0018},
    ("nominal", "dsc"): {"itae": 0.4513, "max_ss_error": 0.0191},
}


# benchmark -> (its scenarios, experiment file name pattern in fjrun/paper/, linked from
# experiments/); "paper" is Jia (2023)'s single link, the others are the multi-joint arms
# of docs/multijoint.md
BENCHMARKS: dict[str, tuple[tuple[str, ...], str]] = {
    "paper": (SCENARIOS, "paper-{scenario}-{controller}.toml"),
    "two-link": (SCENARIOS, "two-link-{scenario}-{controller}.toml"),
    "panda": (("nominal",), "panda-{controller}.toml"),
}


def paper_spec_paths(scenarios=SCENARIOS, benchmark: str = "paper") -> list[tuple[str, str, Any]]:
    """(scenario, controller, path) of a packaged benchmark's experiments (scenarios the
    benchmark lacks are skipped)."""
    base = resources.files("fjrun.paper")
    known, pattern = BENCHMARKS[benchmark]
    return [(s, c, base / pattern.format(scenario=s, controller=c))
            for s in scenarios if s in known for c in CONTROLLERS]


def paper_run_ids(scenarios=SCENARIOS) -> dict[tuple[str, str], str]:
    """(scenario, controller) -> run id of the packaged paper experiment as it is,
    without any --set: the only runs shown beside the paper's values."""
    from fjrun.spec import load_spec, run_id

    return {(s, c): run_id(load_spec(p)) for s, c, p in paper_spec_paths(scenarios)}


def run_comparison(store, scenarios=SCENARIOS, overrides: list[str] | None = None,
                   benchmark: str = "paper"):
    """Run (or reuse from the store) a benchmark's experiments; returns SimResults."""
    from fjrun.simulation import simulate
    from fjrun.spec import load_spec

    specs = [(s, c, load_spec(p, overrides))
             for s, c, p in paper_spec_paths(scenarios, benchmark)]
    return [(s, c, simulate(spec, store)) for s, c, spec in specs]


def comparison_rows(results, overrides: list[str] | None = None,
                    benchmark: str = "paper") -> list[dict[str, Any]]:
    """One row per scenario x controller with metrics, paper values and ratios.

    With ``overrides`` (the --set strings) the runs are not the paper's
    experiments: each row carries them and no paper value is put beside it; nor
    for a benchmark other than the paper's."""
    return build_rows([
        (s, c, {"name": r.spec.name, "run_id": r.run_id, "status": r.status, "path": r.path,
                "reading": _reading(r.spec), "metrics": dict(r.metrics),
                "overrides": list(overrides or [])})
        for s, c, r in results
    ], PAPER_VALUES if benchmark == "paper" else {})


def build_rows(entries, paper_values=PAPER_VALUES) -> list[dict[str, Any]]:
    """The comparison rows from ``(scenario, controller, stored)`` triples, where
    ``stored`` has name, run_id, status, path, reading and metrics (shared by
    ``fjrun compare`` and ``fjrun report``, which builds them from the catalog)."""
    by_key = {(s, c): e for s, c, e in entries}
    rows = []
    for (s, c), e in by_key.items():
        other = by_key.get((s, BASELINE))
        itae = e["metrics"]["itae"]
        rows.append({
            "scenario": s,
            "controller": c,
            **{k: e[k] for k in ("name", "run_id", "status", "path", "reading")},
            "metrics": dict(e["metrics"]),
            "overrides": list(e.get("overrides") or []),
            # an overridden run is another experiment: never shown under the paper's values
            "paper": {} if e.get("overrides") else paper_values.get((s, c), {}),
            "itae_ratio_dsc_over_this": (other["metrics"]["itae"] / itae)
            if other is not None and c != BASELINE and itae > 0 else None,
        })
    return rows


def _reading(spec) -> str:
    from fjrun.spec import resolved_dict
    from fjrun.store import reading_of

    return reading_of(resolved_dict(spec))
