"""``fjrun tune``: tune chosen fields of a spec with optuna, every trial's runs
ordinary stored runs, the study itself in the store.

A trial sets the searched fields (:mod:`fjrun.search` ranges) on the base spec
and runs it, or, with a plant set (``--plants FILE:N``), runs it once per drawn
plant and scores it by the mean, p90 or worst of the per-plant values. The
objective is a metric or a weighted sum of metrics, minimised; several
objectives give a Pareto front (NSGA-II). A constraint holds for a trial when it
holds on every plant (its worst value is used); a trial whose run fails
numerically, diverges (tracking error beyond metrics.error_bound) or whose fields
do not validate together is a failed trial.

Storage
    The study is an optuna study in a journal file, ``<store>/studies/<study>.journal``;
    its name derives from everything that defines it (base spec's run id, ranges,
    objectives, plants, constraints, sampler and seed; not the budget), so running
    the same command again resumes it, and a larger ``--trials`` extends it.
    ``--trials N`` is the study's total budget of finished trials (complete or
    failed). A driver killed with kill -9 leaves its in-flight trials RUNNING: the
    next driver (one at a time per study, under a lock) marks each as failed with
    user attribute ``interrupted`` (not counted) and queues its parameters again
    (``retry_of``), so no trial is lost or counted twice.

Runs
    Each run goes to the store like a sweep point: skipped when its file is
    intact, catalog rows with ``sweep`` = the study name, ``label``
    ``<study>#<trial>`` (``/plant <s>``) and the trial's values as ``point``.
    Trial runs keep no time series by default (``timeseries='none'``: metrics
    only); the best trial's runs are written again in full at the end, so
    ``fjrun report`` draws their figures.

Seeding
    The sampler is seeded (``seed``); on one worker the trials are asked and
    told in order, so the same seed and budget give the same study, bit for bit.
    With several workers (``workers``, a local process pool, or a Dask
    ``scheduler``) ``workers`` runs are in flight while the sampler asks.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fjrun.errors import SimulationError, SpecError, require_at_least
from fjrun.search import (
    AGGREGATES,
    Constraint,
    Objective,
    Param,
    PlantSet,
    aggregate,
    base_mapping,
    check_plants,
    parse_constraint,
    parse_objective,
    parse_params,
    parse_plants,
    with_values,
)

__all__ = ["Tuning", "TuneReport", "prepare", "run_tuning", "SAMPLERS", "study_path",
           "load_study", "counted", "best_trials"]

SAMPLERS = ("tpe", "cmaes", "random", "nsga2")


@dataclass(frozen=True)
class Tuning:
    """A checked tuning problem (nothing run, nothing written)."""

    name: str  # the base spec's name
    raw: dict[str, Any]  # base mapping (--set applied, no [sweep])
    spec: Any  # its Experiment
    params: tuple[Param, ...]
    objectives: tuple[Objective, ...]
    constraints: tuple[Constraint, ...] = ()
    plants: PlantSet | None = None
    how: str = "mean"  # aggregate over plants
    sampler: str = "tpe"
    seed: int = 0
    study: str = ""  # study name ('' = derived)
    source: str = ""

    @property
    def directions(self) -> list[str]:
        return ["minimize"] * len(self.objectives)

    def definition(self) -> dict[str, Any]:
        """What defines the study (hashed into its name; kept as a study attribute)."""
        from fjrun.spec import run_id

        return {"base_run_id": run_id(self.spec), "name": self.name,
                "params": [p.text for p in self.params],
                "objectives": [o.text for o in self.objectives],
                "constraints": [c.text for c in self.constraints],
                "plants": self.plants.key() if self.plants else None,
                "aggregate": self.how if self.plants else None,
                "sampler": self.sampler, "seed": self.seed}

    @property
    def study_name(self) -> str:
        if self.study:
            return self.study
        digest = hashlib.sha256(json.dumps(self.definition(), sort_keys=True).encode())
        return f"tune-{self.name}-{digest.hexdigest()[:8]}"

    def trial_specs(self, values: dict[str, Any]):
        """[(plant index or None, spec)] of one trial's values (ValidationError
        when the values do not validate together)."""
        from fjrun.spec import resolved_dict

        data, spec = with_values(self.raw, {p.path: p.value(values[p.path])
                                            for p in self.params})
        if self.plants is None:
            return [(None, spec)]
        resolved = resolved_dict(spec)
        return [(s, with_values(data, self.plants.values(resolved, s))[1])
                for s in range(self.plants.samples)]


def prepare(spec_path: str | Path, *, params: list[str], objectives: list[str] | None = None,
            constraints: list[str] | None = None, plants: str | None = None,
            how: str = "mean", sampler: str | None = None, seed: int = 0,
            overrides: list[str] | None = None, study: str | None = None) -> Tuning:
    """Check every option against the spec (SpecError, one line, for bad input)."""
    raw, spec = base_mapping(spec_path, overrides)
    return prepare_spec(raw, spec, params=params, objectives=objectives,
                        constraints=constraints, plants=plants, how=how, sampler=sampler,
                        seed=seed, study=study, source=str(Path(spec_path).resolve()))


def prepare_spec(raw: dict, spec, *, params: list[str], objectives: list[str] | None = None,
                 constraints: list[str] | None = None, plants: str | None = None,
                 how: str = "mean", sampler: str | None = None, seed: int = 0,
                 study: str | None = None, source: str = "") -> Tuning:
    """:func:`prepare` on a raw mapping and its validated spec."""
    objectives = objectives or ["itae"]
    objs = tuple(parse_objective(o, spec) for o in objectives)
    texts = [o.text for o in objs]
    if len(set(texts)) != len(texts):
        raise SpecError("--objective: an objective is given twice")
    sampler = sampler or ("tpe" if len(objs) == 1 else "nsga2")
    if sampler not in SAMPLERS:
        raise SpecError(f"--sampler: {sampler!r} is not one of {', '.join(SAMPLERS)}")
    if sampler == "cmaes" and len(objs) > 1:
        raise SpecError("--sampler cmaes: single objective only (use nsga2 or tpe)")
    if how not in AGGREGATES:
        raise SpecError(f"--aggregate: {how!r} is not one of {', '.join(AGGREGATES)}")
    require_at_least("--seed", seed, 0)
    ps = tuple(parse_params(params, raw, spec))
    if sampler == "cmaes" and any(p.kind == "choice" for p in ps):
        raise SpecError("--sampler cmaes: searches numbers only (a choice --param needs tpe, "
                        "random or nsga2)")
    cons = tuple(parse_constraint(c, spec) for c in constraints or [])
    pset = None
    if plants:
        pset = parse_plants(plants)
        clash = sorted(set(pset.params) & {p.path for p in ps})
        if clash:
            raise SpecError(f"--plants: {clash[0]} is both drawn and tuned")
        check_plants(pset, raw, spec)
    if study is not None and (not study or any(c in study for c in "/\\\0") or study[0] == "."):
        raise SpecError(f"--study {study!r}: a study name is a plain file name")
    return Tuning(spec.name, raw, spec, ps, objs, cons, pset, how, sampler, seed, study or "",
                  source)


# ------------------------------------------------------------------- storage


def study_path(store, name: str) -> Path:
    return Path(store.root) / "studies" / f"{name}.journal"


def _quiet() -> None:
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)


def _storage(path: Path):
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    path.parent.mkdir(parents=True, exist_ok=True)
    return JournalStorage(JournalFileBackend(str(path)))


def _constraints_of(trial) -> list[float]:
    return list(trial.user_attrs.get("constraints", []))


def _set_constraint_api() -> bool:
    """optuna >= 5 takes constraints per trial (Trial.set_constraint), earlier
    releases through the sampler's constraints_func."""
    import optuna

    return hasattr(optuna.trial.Trial, "set_constraint")


def _sampler(t: Tuning):
    import optuna

    cf = _constraints_of if t.constraints and not _set_constraint_api() else None
    if t.sampler == "tpe":
        return optuna.samplers.TPESampler(seed=t.seed, constraints_func=cf)
    if t.sampler == "nsga2":
        return optuna.samplers.NSGAIISampler(seed=t.seed, constraints_func=cf)
    if t.sampler == "cmaes":
        return optuna.samplers.CmaEsSampler(seed=t.seed, warn_independent_sampling=False)
    return optuna.samplers.RandomSampler(seed=t.seed)


def load_study(store, name: str, tuning: Tuning | None = None):
    """The optuna study ``name`` of a store (created with ``tuning``'s definition)."""
    import optuna

    _quiet()
    path = study_path(store, name)
    if tuning is None:
        if not path.is_file():
            raise SpecError(f"study {name!r}: not in {store.root}")
        return optuna.load_study(study_name=name, storage=_storage(path))
    study = optuna.create_study(study_name=name, storage=_storage(path), load_if_exists=True,
                                directions=tuning.directions, sampler=_sampler(tuning))
    if "definition" not in study.user_attrs:
        study.set_user_attr("definition", tuning.definition())
    return study


def counted(trial) -> bool:
    """A finished trial that counts against the budget (not an interrupted one)."""
    from optuna.trial import TrialState

    return trial.state == TrialState.COMPLETE or (
        trial.state == TrialState.FAIL and not trial.user_attrs.get("interrupted"))


def feasible(trial) -> bool:
    return all(v <= 0 for v in _constraints_of(trial))


def best_trials(study) -> list:
    """The best feasible complete trial (single objective), or the feasible Pareto
    front (several), in trial order."""
    from optuna.trial import TrialState

    ok = [t for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
          if feasible(t)]
    if not ok:
        return []
    if len(study.directions) == 1:
        return [min(ok, key=lambda t: (t.values[0], t.number))]
    front = []
    for a in ok:
        dominated = any(all(x <= y for x, y in zip(b.values, a.values, strict=True))
                        and any(x < y for x, y in zip(b.values, a.values, strict=True))
                        for b in ok)
        if not dominated:
            front.append(a)
    return front


def _recover(study) -> int:
    """Interrupted trials (RUNNING, left by a killed driver: this one holds the
    study's lock) -> failed and ``interrupted``, their parameters queued again once.
    Returns how many."""
    from optuna.trial import TrialState

    trials = study.get_trials(deepcopy=False)
    queued = {t.user_attrs.get("retry_of") for t in trials if t.state == TrialState.WAITING}
    storage = study._storage
    n = 0
    for t in trials:
        if t.state != TrialState.RUNNING:
            continue
        if t.params and t.user_attrs.get("complete_params") and t.number not in queued:
            study.enqueue_trial(t.params, user_attrs={"retry_of": t.number})
        storage.set_trial_user_attr(t._trial_id, "interrupted", True)
        storage.set_trial_state_values(t._trial_id, TrialState.FAIL)
        n += 1
    return n


# -------------------------------------------------------------------- driver


@dataclass
class TuneReport:
    study: str
    path: str
    budget: int | None
    counts: dict[str, int]
    new: int
    recovered: int
    wall_time: float
    backend: str
    best: list[dict[str, Any]] = field(default_factory=list)
    objectives: list[str] = field(default_factory=list)
    definition: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"study": self.study, "journal": self.path, "budget": self.budget,
                "counts": self.counts, "new_trials": self.new, "recovered": self.recovered,
                "wall_time": self.wall_time, "backend": self.backend,
                "objectives": self.objectives, "best": self.best,
                "definition": self.definition}


@dataclass
class _Pending:
    trial: Any
    values: dict[str, Any]
    specs: list  # [(plant, spec)]
    outs: dict[int, dict[str, Any]] = field(default_factory=dict)


@dataclass
class _Task:
    run_id: str
    trial: int
    k: int  # index in the trial's specs


def _outcome_of_meta(meta: dict[str, Any]) -> dict[str, Any]:
    status = "diverged" if meta.get("status") == "diverged" else "ok"
    return {"status": status, "metrics": meta.get("metrics", {}), "cached": True}


class _Driver:
    def __init__(self, tuning: Tuning, store, study, budget: int | None,
                 timeout: float | None, timeseries: str, rec, t0: float):
        self.t, self.store, self.study = tuning, store, study
        self.budget, self.timeout, self.timeseries = budget, timeout, timeseries
        self.rec, self.t0 = rec, t0
        self.pending: dict[int, _Pending] = {}
        self.done = sum(1 for tr in study.get_trials(deepcopy=False) if counted(tr))
        self.asked = 0
        self.new = 0
        self.listed = {rid for rid, s in store.catalog_status().items() if s in ("ok", "diverged")}

    def more(self) -> bool:
        if self.budget is not None and self.done + len(self.pending) >= self.budget:
            return False
        return self.timeout is None or time.monotonic() - self.t0 < self.timeout

    def ask(self) -> _Pending | None:
        """A new trial with its specs; None (trial told failed) when they do not validate."""
        from pydantic import ValidationError

        from fjrun.errors import format_validation_error
        from fjrun.spec import Experiment

        trial = self.study.ask()
        values = {p.path: p.suggest(trial) for p in self.t.params}
        trial.set_user_attr("complete_params", True)
        try:
            specs = self.t.trial_specs(values)
        except (ValidationError, SpecError) as exc:
            msg = format_validation_error(exc, Experiment) if isinstance(
                exc, ValidationError) else str(exc)
            self._fail(trial, f"the values do not validate: {msg}")
            return None
        pend = _Pending(trial, values, specs)
        self.pending[trial.number] = pend
        return pend

    def _fail(self, trial, reason: str, run_ids: list[str] | None = None) -> None:
        from optuna.trial import TrialState

        trial.set_user_attr("reason", reason)
        trial.set_user_attr("run_ids", run_ids or [])
        self.study.tell(trial, state=TrialState.FAIL)
        self.done += 1
        self.new += 1

    def _row(self, pend: _Pending, k: int, out: dict[str, Any]) -> None:
        from fjrun.spec import resolved_dict
        from fjrun.sweep import _row_from_meta

        plant, spec = pend.specs[k]
        from fjrun.spec import run_id

        rid = run_id(spec)
        label = f"{self.t.study_name}#{pend.trial.number}" + (
            f"/plant {plant}" if plant is not None else "")
        point = json.dumps({**pend.values, "trial": pend.trial.number,
                            **({"plant": plant} if plant is not None else {}),
                            "_kind": "tune"}, default=str)
        if out.get("cached"):
            if rid in self.listed:
                return
            row = _row_from_meta(self.store, rid, self.t.study_name)
            row["status"] = out["status"]
        elif out["status"] in ("ok", "diverged"):
            row = self.store._row(resolved_dict(spec), rid, out["status"], "",
                                  metrics=out["metrics"], stats=out.get("stats"),
                                  wall_time=out.get("wall_time"))
            row["timeseries"] = self.timeseries
        else:
            row = self.store._row(resolved_dict(spec), rid, "failed", out.get("reason", ""))
        row.update(sweep=self.t.study_name, label=label, point=point,
                   source=self.t.source, overrides="[]")
        self.rec.add(row)
        self.listed.add(rid)

    def cached(self, spec) -> dict[str, Any] | None:
        from fjrun.spec import run_id

        rid = run_id(spec)
        if not self.store.intact(rid):
            return None
        try:
            return _outcome_of_meta(self.store.read_meta(rid))
        except Exception:  # noqa: BLE001 - removed meanwhile: run it again
            return None

    def receive(self, number: int, k: int, out: dict[str, Any]) -> None:
        pend = self.pending[number]
        pend.outs[k] = out
        self._row(pend, k, out)
        if len(pend.outs) == len(pend.specs):
            del self.pending[number]
            self.tell(pend)

    def tell(self, pend: _Pending) -> None:
        from fjrun.spec import run_id

        t = self.t
        trial = pend.trial
        rids = [run_id(s) for _, s in pend.specs]
        outs = [pend.outs[k] for k in range(len(pend.specs))]
        bad = next((k for k, o in enumerate(outs) if o["status"] != "ok"), None)
        if bad is not None:
            o, plant = outs[bad], pend.specs[bad][0]
            where = f"plant {plant}: " if plant is not None else ""
            why = ("diverged: tracking error beyond metrics.error_bound"
                   if o["status"] == "diverged" else f"failed: {o.get('reason', '')}")
            self._fail(trial, f"{where}run {rids[bad]} {why}", rids)
            return
        metrics = [o["metrics"] for o in outs]
        try:
            per = [[obj.of(m) for m in metrics] for obj in t.objectives]
            cons = [max(c.violation(float(m[c.metric])) for m in metrics)
                    for c in t.constraints]
        except KeyError as exc:
            self._fail(trial, f"metric {exc.args[0]!r} missing from a run", rids)
            return
        values = [aggregate(v, t.how) for v in per]
        if not all(math.isfinite(v) for v in values):
            self._fail(trial, "objective not finite", rids)
            return
        trial.set_user_attr("run_ids", rids)
        if cons:
            trial.set_user_attr("constraints", cons)
            if _set_constraint_api() and t.sampler != "cmaes":
                for c, v in zip(t.constraints, cons, strict=True):
                    trial.set_constraint(c.text, v)
            if t.sampler == "cmaes" and any(c > 0 for c in cons):
                # CMA-ES takes no constraints: an infeasible trial is kept out of its
                # distribution update (a failed trial), its values kept as attributes
                trial.set_user_attr("infeasible_values", values)
                self._fail(trial, "infeasible (constraints violated)", rids)
                return
        if t.plants is not None:
            trial.set_user_attr("per_plant", per)
        self.study.tell(trial, values)
        self.done += 1
        self.new += 1

    def tasks(self):
        """(task, spec dict) of the runs still to do, asking trials as the pool
        takes them; trials whose runs are all stored are told here."""
        from fjrun.spec import resolved_dict, run_id

        while self.more():
            pend = self.ask()
            if pend is None:
                continue
            number = pend.trial.number
            todo = []
            for k, (_, spec) in enumerate(pend.specs):
                out = self.cached(spec)
                if out is not None:
                    self.receive(number, k, out)
                else:
                    todo.append(k)
            for k in todo:
                spec = pend.specs[k][1]
                yield _Task(run_id(spec), number, k), resolved_dict(spec)


def _run_inline(spec_dict: dict, root: str, rid: str, timeseries: str) -> dict[str, Any]:
    from fjrun.sweep import run_point

    return run_point(spec_dict, root, rid, timeseries)


def run_tuning(tuning: Tuning, store, *, trials: int | None = None,
               timeout: float | None = None, workers: int = 1, scheduler: str | None = None,
               timeseries: str = "none", progress=None) -> TuneReport:
    """Run the study until ``trials`` trials have finished (all invocations
    together) or ``timeout`` seconds have passed in this one. See the module
    docstring for storage, resumption and seeding."""
    from filelock import FileLock, Timeout

    from fjrun.store import Store, parse_timeseries
    from fjrun.sweep import _iter_dask, _iter_local, _Recorder

    if trials is not None:
        require_at_least("--trials", trials, 1)
    if timeout is not None and not timeout > 0:
        raise SpecError(f"--timeout: must be > 0 s (got {timeout})")
    require_at_least("--workers", workers, 1)
    if trials is None and timeout is None:
        trials = 100
    timeseries = parse_timeseries(timeseries)
    store = store if isinstance(store, Store) else Store(store)
    name = tuning.study_name
    path = study_path(store, name)
    path.parent.mkdir(parents=True, exist_ok=True)
    lock = FileLock(str(path.with_suffix(".driver.lock")))
    try:
        lock.acquire(timeout=0)
    except Timeout:
        raise SpecError(f"study {name}: another fjrun process is running it "
                        f"({path.with_suffix('.driver.lock')})") from None
    t0 = time.monotonic()
    try:
        study = load_study(store, name, tuning)
        if study.user_attrs.get("definition", tuning.definition()) != tuning.definition():
            raise SpecError(f"--study {name}: holds another tuning problem (its definition "
                            "differs); choose another name")
        recovered = _recover(study)
        rec = _Recorder(store, 2.0)
        drv = _Driver(tuning, store, study, trials, timeout, timeseries, rec, t0)
        root = str(store.root.resolve())
        try:
            if workers == 1 and not scheduler:
                backend = "in process"
                for task, d in drv.tasks():
                    drv.receive(task.trial, task.k, _run_inline(d, root, task.run_id,
                                                                timeseries))
                    if progress is not None:
                        progress(drv.done, trials)
            else:
                if scheduler:
                    backend = f"dask {scheduler}"
                    it = _iter_dask(drv.tasks(), root, scheduler, workers, 2 * workers,
                                    timeseries)
                else:
                    backend = f"{workers} local process(es)"
                    it = _iter_local(drv.tasks(), root, workers, 2 * workers, timeseries)
                for task, out in it:
                    drv.receive(task.trial, task.k, out)
                    if progress is not None:
                        progress(drv.done, trials)
        finally:
            rec.flush()
            store.compact()
        best = best_trials(study)
        _write_best_full(tuning, store, best)
        report = summary(study, tuning.objectives, path)
        report.budget, report.new, report.recovered = trials, drv.new, recovered
        report.wall_time, report.backend = time.monotonic() - t0, backend
        return report
    finally:
        lock.release()


def _write_best_full(tuning: Tuning, store, best: list) -> None:
    """The best trials' runs written again with their full time series (for figures)."""
    from fjrun.simulation import simulate

    rows: list[dict[str, Any]] = []
    for tr in best[:1] if len(tuning.objectives) == 1 else best:
        for rid in tr.user_attrs.get("run_ids", []):
            try:
                if store.read_meta(rid).get("timeseries", "full") == "full":
                    continue
            except Exception:  # noqa: BLE001 - missing file: rebuilt below
                pass
            spec = _spec_of_run(tuning, tr, rid)
            if spec is None:
                continue
            try:
                r = simulate(spec)
                r.path = str(store.write(r, catalog=False))
            except SimulationError:
                continue
            row = store.catalog_row(r)
            row.update(sweep=tuning.study_name, label=f"{tuning.study_name}#{tr.number} best",
                       source=tuning.source, overrides="[]", timeseries="full",
                       point=json.dumps({**tr.params, "trial": tr.number, "_kind": "tune"},
                                        default=str))
            rows.append(row)
    store.record(rows)


def _spec_of_run(tuning: Tuning, trial, rid: str):
    from fjrun.spec import run_id

    for _, spec in tuning.trial_specs(trial.params):
        if run_id(spec) == rid:
            return spec
    return None


def summary(study, objectives, path: Path) -> TuneReport:
    """Counts and best trials of a stored study."""
    from optuna.trial import TrialState

    trials = study.get_trials(deepcopy=False)
    counts = {"complete": 0, "failed": 0, "infeasible": 0, "interrupted": 0, "running": 0}
    for t in trials:
        if t.state == TrialState.COMPLETE:
            counts["complete"] += 1
            counts["infeasible"] += not feasible(t)
        elif t.state == TrialState.FAIL:
            if t.user_attrs.get("interrupted"):
                counts["interrupted"] += 1
            else:
                counts["failed"] += 1
                counts["infeasible"] += "infeasible_values" in t.user_attrs
        elif t.state in (TrialState.RUNNING, TrialState.WAITING):
            counts["running"] += 1
    counts["finished"] = counts["complete"] + counts["failed"]
    best = [{"trial": t.number, "values": list(t.values), "params": dict(t.params),
             "run_ids": list(t.user_attrs.get("run_ids", []))} for t in best_trials(study)]
    return TuneReport(study=study.study_name, path=str(path), budget=None, counts=counts,
                      new=0, recovered=0, wall_time=0.0, backend="",
                      best=best, objectives=[o.text if hasattr(o, "text") else str(o)
                                             for o in objectives],
                      definition=dict(study.user_attrs.get("definition", {})))


def workers_default(workers: int | None) -> int:
    return max(1, workers if workers is not None else 1)


def env_workers() -> int:
    return os.cpu_count() or 1
