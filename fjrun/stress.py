"""``fjrun stress``: search an uncertainty box for the plant that maximises a
metric, and set the worst case found beside the Monte Carlo p95 of the same box.

The box is a set of ranges over spec fields (:mod:`fjrun.search`: ``a..b``,
``log:a..b``, ``-20%..+20%`` of the spec's own value), or the uniform and
relative-uniform parameters of a Monte Carlo file's ``[sweep.random]``
(``box_from``). The search works on the unit cube of the box:

- ``cmaes``: CMA-ES (optuna's CmaEsSampler, the ``cmaes`` package), asked and
  told a population at a time (the population runs in parallel);
- ``de``: differential evolution (``scipy.optimize.differential_evolution``,
  ``updating='deferred'``, no polishing), a generation at a time.

``budget`` is the number of runs the search may make (DE: whole generations of
``popsize * dimensions``, at least two). The Monte Carlo reference draws ``mc``
points uniformly from the same box, from ``numpy.random.default_rng(mc_seed)``
as :mod:`fjrun.sweep` draws (per sample ``U(0, 1)`` in sorted path order, then
the normal variates, unused): with a box from a Monte Carlo file and its seed,
the reference is that file's own draws, value for value.

A run that fails numerically is a plant at which the loop breaks: the worst
case there is, reported as such (the search treats it as +inf). A diverged run
(tracking error beyond metrics.error_bound) keeps its metric. Every run is an
ordinary stored run (catalog ``sweep`` = the stress name, the worst labelled
``<name> worst``, kept with its full time series).
"""

from __future__ import annotations

import hashlib
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fjrun.errors import SimulationError, SpecError, require_at_least
from fjrun.search import Param, base_mapping, parse_param, with_values

__all__ = ["Stress", "StressReport", "prepare", "run_stress", "METHODS"]

METHODS = ("cmaes", "de")


@dataclass(frozen=True)
class Stress:
    name: str
    raw: dict[str, Any]
    spec: Any
    box: tuple[Param, ...]
    metric: str
    source: str = ""
    mc_seed: int = 0

    def values(self, u) -> dict[str, Any]:
        return {p.path: p.value(p.from_unit(float(x))) for p, x in zip(self.box, u, strict=True)}

    def spec_at(self, u):
        return with_values(self.raw, self.values(u))[1]

    def key(self, method: str, seed: int, budget: int, mc: int) -> str:
        from fjrun.spec import run_id

        d = {"base": run_id(self.spec), "box": [p.text for p in self.box],
             "metric": self.metric, "method": method, "seed": seed, "budget": budget,
             "mc": mc, "mc_seed": self.mc_seed}
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:8]


def _box_from(path: str, raw, spec) -> list[str]:
    """--box texts of a Monte Carlo file's uniform and relative-uniform parameters."""
    from fjrun.search import parse_plants

    ps = parse_plants(path, opt="--box-from")
    out = []
    for p, d in sorted(ps.params.items()):
        if d.relative_uniform is not None:
            r = 100.0 * d.relative_uniform
            out.append(f"{p}=-{r:g}%..+{r:g}%")
        elif d.uniform is not None:
            out.append(f"{p}={d.uniform[0]!r}..{d.uniform[1]!r}")
        else:
            raise SpecError(f"--box-from {path}: {p} is drawn from a {d.kind} distribution, "
                            "which has no box (use --box)")
    return out


def prepare(spec_path: str | Path, *, boxes: list[str] | None = None,
            box_from: str | None = None, metric: str = "itae",
            overrides: list[str] | None = None, mc_seed: int | None = None) -> Stress:
    from fjrun.search import _metric, parse_plants

    raw, spec = base_mapping(spec_path, overrides)
    texts = list(boxes or [])
    seed = 0 if mc_seed is None else mc_seed
    if box_from:
        texts += _box_from(box_from, raw, spec)
        if mc_seed is None:
            seed = parse_plants(box_from, opt="--box-from").seed
    if not texts:
        raise SpecError("--box: give at least one (e.g. --box plant.actual.m=-20%..+20%), "
                        "or --box-from FILE")
    box = [parse_param(t, raw, spec, opt="--box") for t in texts]
    for p in box:
        if p.kind != "float":
            raise SpecError(f"--box {p.text}: a box range is a float range (a..b, log:a..b "
                            "or -20%..+20%)")
    paths = [p.path for p in box]
    dup = sorted({p for p in paths if paths.count(p) > 1})
    if dup:
        raise SpecError(f"--box {dup[0]}: named twice")
    box.sort(key=lambda p: p.path)  # sorted as the sweep's random columns
    _metric(f"--metric {metric!r}", metric, spec)
    require_at_least("--mc-seed", seed, 0)
    return Stress(spec.name, raw, spec, tuple(box), metric, str(Path(spec_path).resolve()),
                  seed)


# ------------------------------------------------------------------ running


@dataclass
class _Evaluator:
    stress: Stress
    store: Any
    name: str
    workers: int
    timeseries: str = "none"
    n: int = 0
    rows: list = field(default_factory=list)

    def __call__(self, us: list, tag: str) -> list[dict[str, Any]]:
        """Run (or read from the store) the plants at unit points ``us``: one dict each,
        status, value (+inf for a failed run), run id, values."""
        from pydantic import ValidationError

        from fjrun.spec import resolved_dict, run_id
        from fjrun.sweep import _row_from_meta, run_point

        out: list[dict[str, Any] | None] = [None] * len(us)
        todo = []
        for i, u in enumerate(us):
            vals = self.stress.values(u)
            try:
                spec = self.stress.spec_at(u)
            except (ValidationError, SpecError) as exc:
                out[i] = {"status": "invalid", "value": math.nan, "run_id": None,
                          "values": vals, "reason": str(exc).splitlines()[0]}
                continue
            rid = run_id(spec)
            entry = {"run_id": rid, "values": vals, "spec": spec, "label": f"{self.name} {tag}"
                     f"#{self.n + i}"}
            if self.store.intact(rid):
                meta = self.store.read_meta(rid)
                entry.update(status="diverged" if meta.get("status") == "diverged" else "ok",
                             metrics=meta.get("metrics", {}))
                row = _row_from_meta(self.store, rid, self.name)
                row["status"] = entry["status"]
                self._row(row, entry)
                out[i] = entry
            else:
                out[i] = entry
                todo.append(i)
        root = str(self.store.root.resolve())
        tasks = [(_T(out[i]["run_id"], i), resolved_dict(out[i]["spec"])) for i in todo]
        if self.workers == 1 or len(tasks) <= 1:
            results = ((t, run_point(d, root, t.run_id, self.timeseries)) for t, d in tasks)
        else:  # one pool for the whole search (a pool per population costs its start-up)
            pool = self._pool()
            futs = [pool.submit(run_point, d, root, t.run_id, self.timeseries)
                    for t, d in tasks]
            results = ((t, _result(f)) for (t, _), f in zip(tasks, futs, strict=True))
        for t, res in results:
            e = out[t.i]
            e["status"] = res["status"]
            if res["status"] in ("ok", "diverged"):
                e["metrics"] = res["metrics"]
                row = self.store._row(resolved_dict(e["spec"]), e["run_id"], res["status"], "",
                                      metrics=res["metrics"], stats=res.get("stats"),
                                      wall_time=res.get("wall_time"))
                row["timeseries"] = self.timeseries
            else:
                e["reason"] = res.get("reason", "")
                row = self.store._row(resolved_dict(e["spec"]), e["run_id"], "failed",
                                      e["reason"])
            self._row(row, e)
        for e in out:
            if e["status"] in ("ok", "diverged"):
                v = float(e["metrics"].get(self.stress.metric, math.nan))
                e["value"] = v if math.isfinite(v) else math.inf
            elif e["status"] == "failed":
                e["value"] = math.inf
        self.n += len(us)
        return out  # type: ignore[return-value]

    def _pool(self):
        if getattr(self, "pool", None) is None:
            import multiprocessing as mp
            import os
            from concurrent.futures import ProcessPoolExecutor

            from fjrun.sweep import _watch_driver

            self.pool = ProcessPoolExecutor(max_workers=self.workers,
                                            mp_context=mp.get_context("forkserver"),
                                            initializer=_watch_driver,
                                            initargs=(os.getpid(),))
        return self.pool

    def close(self) -> None:
        if getattr(self, "pool", None) is not None:
            self.pool.shutdown(cancel_futures=True)
            self.pool = None

    def _row(self, row: dict, e: dict) -> None:
        row.update(sweep=self.name, label=e["label"], source=self.stress.source,
                   overrides="[]", point=json.dumps({**e["values"], "_kind": "stress"},
                                                    default=str))
        self.rows.append(row)
        if len(self.rows) >= 200:
            self.flush()

    def flush(self) -> None:
        self.store.record(self.rows, compact=False)
        self.rows = []


def _result(fut) -> dict[str, Any]:
    try:
        return fut.result()
    except Exception as exc:  # noqa: BLE001 - a worker lost (killed, out of memory)
        return {"status": "failed", "reason": f"{type(exc).__name__}: {exc}"}


@dataclass(frozen=True)
class _T:
    run_id: str
    i: int


def _search_cmaes(ev: _Evaluator, d: int, budget: int, seed: int) -> list[dict]:
    import warnings

    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    # (starts at the box's centre, step size a sixth of its width: optuna's defaults)
    sampler = optuna.samplers.CmaEsSampler(seed=seed, warn_independent_sampling=False)
    study = optuna.create_study(direction="maximize", sampler=sampler)
    pop = 4 + int(3 * math.log(d)) if d > 1 else 4
    found: list[dict] = []
    while len(found) < budget:
        batch = [study.ask() for _ in range(min(pop, budget - len(found)))]
        us = [[t.suggest_float(f"u{j}", 0.0, 1.0) for j in range(d)] for t in batch]
        for t, e in zip(batch, ev(us, "search"), strict=True):
            if math.isfinite(e["value"]):
                study.tell(t, e["value"])
            else:
                study.tell(t, state=optuna.trial.TrialState.FAIL)
            found.append(e)
    return found


def _search_de(ev: _Evaluator, d: int, budget: int, seed: int) -> list[dict]:
    from scipy.optimize import differential_evolution

    popsize = 5
    per_gen = popsize * d
    maxiter = max(1, budget // per_gen - 1)
    found: list[dict] = []

    def mapper(func, xs):
        es = ev([list(x) for x in xs], "search")
        found.extend(es)
        return [-e["value"] if not math.isnan(e["value"]) else 0.0 for e in es]

    differential_evolution(_neg, [(0.0, 1.0)] * d, maxiter=maxiter, popsize=popsize,
                           seed=seed, polish=False, updating="deferred", workers=mapper,
                           init="latinhypercube", tol=0.0, atol=0.0)
    return found


def _neg(x):  # the function DE hands the mapper (the mapper evaluates in batches)
    raise NotImplementedError


@dataclass
class StressReport:
    name: str
    metric: str
    method: str
    budget: int
    searched: int
    worst: dict[str, Any]
    mc: dict[str, Any]
    wall_time: float
    base: dict[str, Any]
    failed_points: list[dict[str, Any]]

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "metric": self.metric, "method": self.method,
                "budget": self.budget, "searched": self.searched, "worst": self.worst,
                "monte_carlo": self.mc, "base": self.base, "wall_time": self.wall_time,
                "failed": self.failed_points}


def _public(e: dict) -> dict[str, Any]:
    out = {"run_id": e.get("run_id"), "status": e.get("status"), "value": e.get("value"),
           "values": e.get("values")}
    if "reason" in e:
        out["reason"] = e["reason"]
    return out


def _check_options(method: str, budget: int, mc: int, workers: int) -> None:
    """The search's options, refused in one line before anything is run or written."""
    if method not in METHODS:
        raise SpecError(f"--method: {method!r} is not one of {', '.join(METHODS)}")
    require_at_least("--budget", budget, 2)
    require_at_least("--mc", mc, 0)
    require_at_least("--workers", workers, 1)


def run_stress(stress: Stress, store, *, method: str = "cmaes", budget: int = 200,
               seed: int = 0, mc: int = 200, workers: int = 1) -> StressReport:
    """Search the box, run the Monte Carlo reference, store the worst in full."""
    from fjrun.simulation import simulate
    from fjrun.store import Store

    _check_options(method, budget, mc, workers)
    store = store if isinstance(store, Store) else Store(store)
    t0 = time.monotonic()
    d = len(stress.box)
    name = f"stress-{stress.name}-{stress.key(method, seed, budget, mc)}"
    ev = _Evaluator(stress, store, name, workers)
    try:
        found = (_search_cmaes if method == "cmaes" else _search_de)(ev, d, budget, seed)
        from fjrun.search import _lookup
        from fjrun.spec import resolved_dict

        resolved = resolved_dict(stress.spec)
        u0 = [_unit_of(p, _lookup(resolved, p.path)) for p in stress.box]
        base = ev([u0], "base")[0] if all(u is not None for u in u0) else None
        ref = []
        if mc:
            rng = np.random.default_rng(stress.mc_seed)
            us = []
            for _ in range(mc):
                us.append(rng.random(d))
                rng.standard_normal(d)  # as fjrun.sweep draws: the file's samples exactly
            ref = ev(us, "mc")
    finally:
        ev.close()
        ev.flush()
        store.compact()
    scored = [e for e in found if not math.isnan(e.get("value", math.nan))]
    worst = max(scored, key=lambda e: e["value"]) if scored else None
    if worst is not None and worst.get("spec") is not None and worst["status"] != "failed":
        try:
            r = simulate(worst["spec"])
            store.write(r, catalog=False)
            row = store.catalog_row(r)
            row.update(sweep=name, label=f"{name} worst", source=stress.source,
                       overrides="[]", timeseries="full",
                       point=json.dumps({**worst["values"], "_kind": "stress"}, default=str))
            store.record([row])
        except SimulationError:
            pass
    vals = np.array([e["value"] for e in ref if math.isfinite(e.get("value", math.nan))])
    mcrep: dict[str, Any] = {"n": len(ref), "failed": sum(e["status"] == "failed" for e in ref)}
    if vals.size:
        mcrep.update(p50=float(np.percentile(vals, 50)), p95=float(np.percentile(vals, 95)),
                     worst=float(vals.max()), mean=float(vals.mean()))
    w = _public(worst) if worst else {}
    if worst and "p95" in mcrep:
        w["over_p95"] = worst["value"] / mcrep["p95"] if mcrep["p95"] else math.inf
        w["worse_than_p95"] = bool(worst["value"] > mcrep["p95"])
        w["over_mc_worst"] = worst["value"] / mcrep["worst"] if mcrep["worst"] else math.inf
    return StressReport(name=name, metric=stress.metric, method=method, budget=budget,
                        searched=len(found), worst=w, mc=mcrep,
                        wall_time=time.monotonic() - t0,
                        base=_public(base) if base else {},
                        failed_points=[_public(e) for e in found + ref
                                       if e["status"] == "failed"][:20])


def _unit_of(p: Param, value: Any) -> float | None:
    """The spec's own value as a point of the box's unit interval (None outside it)."""
    if p.relative:
        x = 1.0
    elif isinstance(value, int | float) and not isinstance(value, bool):
        x = float(value)
    else:
        return None
    lo, hi = p.low, p.high
    if p.log:
        u = (math.log(x) - math.log(lo)) / (math.log(hi) - math.log(lo)) if x > 0 else -1.0
    else:
        u = (x - lo) / (hi - lo)
    return u if 0.0 <= u <= 1.0 else None


def stress_command(spec: Path, *, boxes: list[str] | None, box_from: str | None, metric: str,
                   method: str, budget: int, seed: int, mc: int, mc_seed: int | None,
                   workers: int | None, store, overrides: list[str], as_json: bool,
                   console) -> int:
    """The body of ``fjrun stress`` (all input checked before the store is touched)."""
    from fjrun.store import Store

    _check_options(method, budget, mc, 1 if workers is None else workers)
    st = prepare(spec, boxes=boxes, box_from=box_from, metric=metric, overrides=overrides,
                 mc_seed=mc_seed)
    rep = run_stress(st, Store(store), method=method, budget=budget, seed=seed, mc=mc,
                     workers=workers or 1)
    if as_json:
        print(json.dumps(rep.to_json(), indent=2, allow_nan=True, default=str))
        return 0
    w, m = rep.worst, rep.mc
    from fjrun.tables import format_table

    def fmt_vals(v: dict) -> str:
        return ", ".join(f"{k}={x:.5g}" if isinstance(x, float) else f"{k}={x}"
                         for k, x in (v or {}).items())

    rows = []
    if rep.base:
        rows.append({"case": "spec as written", "metric": rep.base["value"],
                     "run_id": rep.base["run_id"], "values": fmt_vals(rep.base["values"])})
    if w:
        rows.append({"case": f"worst found by {rep.method}",
                     "metric": w["value"], "run_id": w["run_id"],
                     "values": fmt_vals(w["values"])})
    if "p95" in m:
        rows.append({"case": f"Monte Carlo p95 of {m['n']}", "metric": m["p95"],
                     "run_id": "", "values": f"p50 {m['p50']:.4g}, worst draw {m['worst']:.4g}"})
    print(f"stress {rep.name}: {rep.metric} over a box of {len(st.box)} field(s), "
          f"{rep.method}, {rep.searched} search run(s) + {m['n']} Monte Carlo draw(s); "
          f"{rep.wall_time:.1f} s")
    console.print(format_table(["case", "metric", "run_id", "values"], rows, "table",
                               labels={"metric": rep.metric}))
    if w and "p95" in m:
        verdict = (f"worst found is {w['over_p95']:.3g} x the Monte Carlo p95"
                   if math.isfinite(w["value"]) else
                   "worst found: the run failed numerically (the loop breaks there)")
        if not w["worse_than_p95"]:
            verdict = (f"the search found nothing worse than the Monte Carlo p95 "
                       f"({w['value']:.4g} vs p95 {m['p95']:.4g})")
        elif math.isfinite(w["value"]):
            verdict += (f", {w['over_mc_worst']:.3g} x the worst of the {m['n']} draws")
        print(verdict)
    for f in rep.failed_points[:5]:
        print(f"failed: run {f['run_id']} {fmt_vals(f['values'])}: {f.get('reason', '')}",
              file=sys.stderr)
    return 0
