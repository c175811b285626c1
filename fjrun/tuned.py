"""``fjrun compare KIND... --tune N``: every listed controller tuned with the same
budget, the same space rule, objective, constraints and seed, then compared
beside its untuned self.

The space rule: each gain of the controller kind (``GAINS``) log-uniform over
[v / 10, 10 v], v the value the benchmark's spec holds (the paper's gains for
the paper's own controllers, the module's defaults for the others). Each
(scenario, controller) is its own study (:mod:`fjrun.tune`), in the store, so a
rerun is a cache hit and a larger budget extends it.
"""

from __future__ import annotations

import math
from typing import Any

from fjrun.errors import SimulationError, SpecError

__all__ = ["GAINS", "tuned_gains", "space_of", "tuned_rows", "render_tuned"]  # noqa: F822 - GAINS: __getattr__

# the gains a comparison tunes, per controller kind: its module's TUNED_GAINS (filter
# time constants, adaptation rates of the RBF network and initial values are left as
# they are); fjrun.tuned.GAINS is that table


def tuned_gains() -> dict[str, tuple[str, ...]]:
    """Controller kind -> the gains ``compare --tune`` tunes (kinds that state them)."""
    from fjrun.blocks.registry import CONTROLLERS

    return {k: tuple(m.TUNED_GAINS) for _, k, m in CONTROLLERS.modules()
            if getattr(m, "TUNED_GAINS", None)}


def __getattr__(name: str):
    if name == "GAINS":
        return tuned_gains()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


SPREAD = 10.0


def space_of(spec) -> list[str]:
    """--param texts of the space rule for ``spec``'s controller."""
    kind = spec.controller.kind
    gains = tuned_gains()
    if kind not in gains:
        raise SpecError(f"--tune: no gains known for controller {kind!r} (tunable kinds: "
                        f"{', '.join(gains)}); use fjrun tune with --param")
    out = []
    for g in gains[kind]:
        v = getattr(spec.controller, g)
        if isinstance(v, list):
            raise SpecError(f"--tune: controller {kind!r} gain {g} is per joint; use fjrun "
                            "tune with --param")
        out.append(f"controller.{g}=log:{v / SPREAD!r}..{v * SPREAD!r}")
    return out


def tuned_rows(specs, store, *, trials: int, objectives: list[str] | None = None,
               constraints: list[str] | None = None, plants: str | None = None,
               how: str = "mean", seed: int = 0, workers: int = 1,
               sampler: str | None = None) -> list[dict[str, Any]]:
    """[(scenario, label, spec)] -> one row per (scenario, controller, untuned|tuned)."""
    from fjrun.simulation import simulate
    from fjrun.spec import resolved_dict
    from fjrun.tune import load_study, prepare_spec, run_tuning

    objectives = objectives or ["itae"]
    if len(objectives) > 1:
        raise SpecError("--tune: one --objective (a Pareto front has no single tuned version)")
    tunings = []
    for s, label, spec in specs:  # every option checked before anything runs
        raw = resolved_dict(spec)
        raw.pop("sweep", None)
        t = prepare_spec(raw, spec, params=space_of(spec), objectives=objectives,
                         constraints=constraints, plants=plants, how=how, sampler=sampler,
                         seed=seed, source=f"fjrun compare {label}")
        tunings.append((s, label, spec, t))
    if callable(store):  # opened once every option is checked (bad input writes nothing)
        store = store()
    rows = []
    for s, label, spec, t in tunings:
        rep = run_tuning(t, store, trials=trials, workers=workers)
        study = load_study(store, rep.study)
        best = rep.best[0] if rep.best else None
        versions = [("untuned", spec, None)]
        if best is not None:
            tuned = t.trial_specs(best["params"])
            versions.append(("tuned", tuned[0][1] if t.plants is None else
                             _nominal(t, best["params"]), best))
        for which, sp, b in versions:
            row: dict[str, Any] = {"scenario": s, "controller": label, "version": which,
                                   "budget": trials, "study": rep.study,
                                   "gains": _gains(sp), "status": "ok"}
            try:
                r = simulate(sp, store)
                row.update(run_id=r.run_id, metrics=dict(r.metrics),
                           status="diverged" if r.status == "diverged" else "ok")
            except SimulationError as exc:
                row.update(run_id=None, status="failed", reason=str(exc), metrics={})
            obj = t.objectives[0]
            if row["metrics"]:
                row["objective"] = obj.of(row["metrics"])
                row["feasible"] = all(c.violation(row["metrics"][c.metric]) <= 0
                                      for c in t.constraints)
            if which == "tuned":
                row["trial"] = b["trial"]
                row["study_value"] = b["values"][0]
            rows.append(row)
        if best is None:
            rows.append({"scenario": s, "controller": label, "version": "tuned",
                         "budget": trials, "study": rep.study, "gains": "", "status": "failed",
                         "reason": f"no feasible complete trial in {rep.counts['finished']}",
                         "metrics": {}})
        del study
    for s in {r["scenario"] for r in rows}:
        for which in ("untuned", "tuned"):
            ok = [r for r in rows if r["scenario"] == s and r["version"] == which
                  and r.get("feasible") and r["status"] == "ok"]
            order = sorted(ok, key=lambda r: r["objective"])
            for rank, r in enumerate(order, 1):
                r["rank"] = rank
    return rows


def _nominal(t, params):
    """The tuned gains on the base spec's own plant (no drawn perturbation)."""
    from fjrun.search import with_values

    return with_values(t.raw, {p.path: p.value(params[p.path]) for p in t.params})[1]


def _gains(spec) -> str:
    kind = spec.controller.kind
    return ", ".join(f"{g}={getattr(spec.controller, g):.4g}" for g in tuned_gains().get(kind, ()))


COLUMNS = ["scenario", "controller", "version", "rank", "itae", "max_ss_error", "peak_torque",
           "torque_limit_fraction", "feasible", "gains"]


def render_tuned(rows, benchmark: str, fmt: str, console, constraints, trials: int) -> None:
    import json

    from fjrun.tables import FORMATS, format_table

    if fmt not in FORMATS:
        raise SpecError(f"--format: {fmt!r} is not one of {', '.join(FORMATS)}")
    if fmt == "json":
        print(json.dumps({"benchmark": benchmark, "budget": trials, "rows": rows}, indent=2,
                         allow_nan=True, default=str))
        return
    flat = []
    for r in rows:
        m = r.get("metrics") or {}
        flat.append({**{k: r.get(k) for k in ("scenario", "controller", "version", "rank",
                                              "gains")},
                     **{k: m.get(k, math.nan) for k in COLUMNS[4:8]},
                     "feasible": {True: "yes", False: "no"}.get(r.get("feasible"),
                                                                 r["status"])})
    cons = "; ".join(constraints or []) or "none"
    title = (f"{benchmark}: each controller tuned with {trials} trials, gains log-uniform in "
             f"[v/10, 10 v]; constraints: {cons}; rank by the objective among feasible runs")
    out = format_table(COLUMNS, flat, fmt, title=title)
    if fmt == "table":
        console.print(out)
    else:
        print(out)
