"""Sweeps: expand a spec's ``[sweep]`` tables into points, run them, summarise.

Expansion
    ``[sweep.grid]`` maps dotted paths to lists of values (Cartesian product, in
    the order the paths are written); ``[sweep.random]`` draws ``samples`` values
    of every path in ``[sweep.random.params]``. With both, every grid point gets
    every random sample: ``len(grid) * samples`` points, grid-major.

    Random draws come from ``numpy.random.default_rng(seed)`` as one matrix of
    standard variates (``U(0, 1)`` for the uniform kinds, ``N(0, 1)`` for the
    normal kinds; columns in sorted path order; sample by sample, so the first k
    samples do not depend on ``samples``) drawn once in the driver, so a
    sample is reproducible from the seed whatever the worker count, and every
    grid point sees the same draws (for example both controllers face the same
    perturbed plants: a paired comparison). The relative kinds scale the value
    the grid point's resolved spec holds at that path.

    Each point is a fully resolved :class:`fjrun.spec.Experiment` (the sweep
    table removed, the point's values set at their paths, validated); its run id
    is :func:`fjrun.spec.run_id`, so identical points are one run.

Execution
    Locally a :class:`concurrent.futures.ProcessPoolExecutor` (``forkserver``
    start method; default workers = ``os.cpu_count()``), or a running
    dask.distributed scheduler (``tcp://host:port``; ``"local"`` starts a
    LocalCluster on 127.0.0.1). Workers simulate and write their own run files
    (atomically, without the catalog); only the driver writes catalog rows, in
    batches as results come in, so a killed sweep loses no finished run and a
    rerun skips every point whose run file is present.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import sys
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fjrun.errors import SimulationError, SpecError
from fjrun.spec import Experiment, Sweep, resolved_dict, run_id, spec_from_dict

__all__ = [
    "Point",
    "SweepReport",
    "expand",
    "expand_file",
    "stream",
    "stream_file",
    "run_sweep",
    "SchedulerLost",
    "summarise",
    "SUMMARY_METRICS",
]

SUMMARY_METRICS = ("itae", "max_ss_error", "peak_torque")
_UNIFORM_KINDS = ("uniform", "relative_uniform")


@dataclass(frozen=True)
class Point:
    """One resolved sweep point."""

    index: int
    spec: Experiment | None  # None when the point's spec does not validate (see error)
    run_id: str
    overrides: dict[str, Any]  # path -> value set at this point (tables shown by kind)
    error: str | None = None  # why the point's spec is invalid (a failed point)
    data: dict[str, Any] | None = None  # the raw mapping of an invalid point
    label: str = ""  # the point named after its values, e.g. "tiny[kp=25, kd=10]"
    kind: str = "grid"  # 'grid' (deterministic) or 'random' (Monte Carlo draws)
    zipped: tuple[str, ...] = ()  # the [sweep.zip] paths (one axis, moved together)


# ------------------------------------------------------------------ expansion


def _set_path(data: dict[str, Any], path: str, value: Any, where: str) -> None:
    """Set ``value`` at dotted ``path`` in a raw spec mapping (tables created as needed)."""
    keys = path.split(".")
    if not all(keys):
        raise SpecError(f"{where}: empty key in path {path!r}")
    node: Any = data
    for depth, key in enumerate(keys):
        last = depth == len(keys) - 1
        here = ".".join(keys[: depth + 1])
        if isinstance(node, list):
            try:
                idx = int(key)
            except ValueError:
                raise SpecError(f"{where}: {here}: {key!r} is not a list index") from None
            if not 0 <= idx < len(node):
                raise SpecError(f"{where}: {here}: index {idx} out of range "
                                f"(length {len(node)})")
            if last:
                node[idx] = value
            else:
                node = node[idx]
            continue
        if not isinstance(node, dict):
            raise SpecError(f"{where}: {'.'.join(keys[:depth])} is a value, not a table")
        if last:
            node[key] = value
        else:
            if node.get(key) is None:
                node[key] = {}
            node = node[key]


def _get_path(data: Any, path: str) -> Any:
    node = data
    for key in path.split("."):
        if isinstance(node, list):
            try:
                node = node[int(key)]
            except (ValueError, IndexError):
                return None
        elif isinstance(node, dict):
            node = node.get(key)
        else:
            return None
    return node


def _label(value: Any) -> Any:
    if isinstance(value, dict):
        return value.get("kind", "{...}")
    return value


def _short_names(paths: list[str]) -> dict[str, str]:
    """Each swept path by its last key when that is unique among them, else in full."""
    last = [p.rsplit(".", 1)[-1] for p in paths]
    return {p: (k if last.count(k) == 1 else p) for p, k in zip(paths, last, strict=True)}


def _fmt_value(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, list):
        return "[" + ",".join(_fmt_value(x) for x in v) + "]"
    return str(v)


def point_label(name: str, values: dict[str, Any], short: dict[str, str],
                sample: int | None = None) -> str:
    """A point named after its values: ``name[kp=25, kd=10]``, a random draw
    ``name[kp=25]#7`` (sample 7). Display only: the run id hashes the spec, whose
    ``name`` stays the base spec's, so naming points changes no stored run id."""
    inner = ", ".join(f"{short.get(p, p)}={_fmt_value(v)}" for p, v in values.items())
    out = f"{name}[{inner}]" if inner else name
    return out if sample is None else f"{out}#{sample}"


def _validate(data: dict[str, Any], where: str) -> Experiment:
    try:
        return spec_from_dict(data)
    except SpecError as exc:
        raise SpecError(f"{where}: {exc}") from None


def _draw(random_sweep, n_params: int) -> tuple[np.ndarray, np.ndarray]:
    """Per sample, n U(0, 1) then n N(0, 1) variates: the first k samples are the
    same whatever ``samples`` is, so raising it extends a finished sweep."""
    rng = np.random.default_rng(random_sweep.seed)
    U = np.empty((random_sweep.samples, n_params))
    Z = np.empty((random_sweep.samples, n_params))
    for s in range(random_sweep.samples):
        U[s] = rng.random(n_params)
        Z[s] = rng.standard_normal(n_params)
    return U, Z


def _value(dist, u: float, z: float, base: Any, path: str) -> Any:
    kind = dist.kind
    if kind == "uniform":
        a, b = dist.uniform
        return float(a + (b - a) * u)
    if kind == "normal":
        mu, sigma = dist.normal
        return float(mu + sigma * z)
    factor = 1.0 + (dist.relative_uniform * (2.0 * u - 1.0) if kind == "relative_uniform"
                    else dist.relative_normal * z)

    def scale(v: Any) -> float:
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise SpecError(
                f"sweep.random.params.{path}: {kind} needs a number at {path} in the "
                f"resolved spec (got {v!r})"
            )
        return float(v * factor)

    if isinstance(base, list):
        return [scale(v) for v in base]
    return scale(base)


@dataclass(frozen=True)
class _Plan:
    """A checked sweep, ready to be expanded point by point."""

    name: str
    base: dict[str, Any]
    grid_paths: list[str]
    combos: list[tuple]
    zip_paths: list[str]
    kind: str
    rnd: Any
    rnd_paths: list[str]
    U: Any
    Z: Any

    @property
    def size(self) -> int:
        """Points before duplicates are dropped (an upper bound of the distinct points)."""
        return len(self.combos) * (self.rnd.samples if self.rnd else 1)


def _plan(data: dict[str, Any], overrides: list[str] | None) -> _Plan:
    from fjrun.spec import apply_overrides

    raw = apply_overrides(data, overrides or [])
    base_spec = spec_from_dict(raw)  # checks the sweep table and the base spec
    sweep: Sweep | None = base_spec.sweep
    if sweep is None:
        raise SpecError("sweep: the spec has no [sweep] table (use 'fjrun simulate' for one run)")
    grid_paths = list(sweep.grid)
    axes = [[(v,) for v in sweep.grid[q]] for q in grid_paths]
    zip_paths = list(sweep.zip)
    if zip_paths:  # one more axis: the zipped lists move together
        grid_paths += zip_paths
        axes.append(list(zip(*(sweep.zip[q] for q in zip_paths), strict=True)))
    rnd = sweep.random
    rnd_paths = sorted(rnd.params) if rnd else []
    U, Z = _draw(rnd, len(rnd_paths)) if rnd else (None, None)
    return _Plan(name=base_spec.name, base={k: v for k, v in raw.items() if k != "sweep"},
                 grid_paths=grid_paths,
                 combos=[sum(c, ()) for c in itertools.product(*axes)] or [()],
                 zip_paths=zip_paths, kind=sweep.kind,
                 rnd=rnd, rnd_paths=rnd_paths, U=U, Z=Z)


def _invalid_id(data: dict[str, Any]) -> str:
    """Id of a point whose spec does not validate (no run id exists): a hash of
    its raw mapping, 16 hex digits like a run id, stable across reruns."""
    import hashlib

    from fjrun._version import __version__

    payload = json.dumps({"invalid_point": data, "fjrun": __version__}, sort_keys=True,
                         separators=(",", ":"), default=str)
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


def _grid_point(plan: _Plan, combo: tuple) -> tuple[dict[str, Any], dict[str, Any], Experiment]:
    gdata = json.loads(json.dumps(plan.base))
    gset: dict[str, Any] = {}
    for path, value in zip(plan.grid_paths, combo, strict=True):
        where = f"sweep.{'zip' if path in plan.zip_paths else 'grid'}.{path}"
        _set_path(gdata, path, json.loads(json.dumps(value)), where)
        gset[path] = _label(value)
    return gdata, gset, _validate(gdata, f"sweep point {gset}")


def _sample_point(plan: _Plan, gdata, gspec_bases, s: int, where: str):
    """(point values, raw mapping, Experiment or None, error or None) of random
    sample ``s``: a drawn value that fails validation (a negative mass from a
    normal draw) is a failed point, not bad input."""
    from pydantic import ValidationError

    from fjrun.errors import format_validation_error

    sample = {p: _value(plan.rnd.params[p], plan.U[s, j], plan.Z[s, j], gspec_bases[p], p)
              for j, p in enumerate(plan.rnd_paths)}
    pdata = json.loads(json.dumps(gdata))
    for path, value in sample.items():
        _set_path(pdata, path, value, f"sweep.random.params.{path}")
    try:
        return sample, pdata, Experiment.model_validate(pdata), None
    except ValidationError as exc:
        return sample, pdata, None, f"{where}: {format_validation_error(exc, Experiment)}"


def _check_plan(plan: _Plan) -> None:
    """Refuse bad sweep tables before anything runs: every grid point must
    validate (its values are written in the table), and so must every grid
    point with each random path at the centre of its distribution (the mean
    of a normal, the middle of a uniform, the grid point's own value for the
    relative kinds): a random path that is no spec field, or a distribution
    centred on a value the field refuses, is a table error, while a draw that
    strays outside the field's range is a failed point."""
    for combo in plan.combos:
        gdata, gset, gspec = _grid_point(plan, combo)
        if plan.rnd is None:
            continue
        resolved = resolved_dict(gspec)
        cdata = json.loads(json.dumps(gdata))
        for p in plan.rnd_paths:
            centre = _value(plan.rnd.params[p], 0.5, 0.0, _get_path(resolved, p), p)
            _set_path(cdata, p, centre, f"sweep.random.params.{p}")
        _validate(cdata, f"sweep.random.params (centre of the distributions, "
                         f"{gset or 'base'})")


def _iter_plan(plan: _Plan):
    """The distinct points of a checked plan, one at a time (duplicates by run id
    dropped, first kept): only a set of run ids is kept, never the points."""
    seen: set[str] = set()
    n = 0
    idx = 0
    short = _short_names(plan.grid_paths)
    named = {"kind": plan.kind, "zipped": tuple(plan.zip_paths)}
    for combo in plan.combos:
        gdata, gset, gspec = _grid_point(plan, combo)
        if plan.rnd is None:
            rid = run_id(gspec)
            idx += 1
            if rid not in seen:
                seen.add(rid)
                yield Point(n, gspec, rid, dict(gset),
                            label=point_label(plan.name, gset, short), **named)
                n += 1
            continue
        resolved = resolved_dict(gspec)
        bases = {p: _get_path(resolved, p) for p in plan.rnd_paths}
        for s in range(plan.rnd.samples):
            sample, pdata, spec, error = _sample_point(
                plan, gdata, bases, s, f"sweep point {idx} (sample {s} of {gset or 'base'})")
            point_set = {**gset, "sample": s, **sample}
            rid = run_id(spec) if spec is not None else _invalid_id(pdata)
            idx += 1
            if rid in seen:
                continue
            seen.add(rid)
            yield Point(n, spec, rid, point_set, error=error, data=pdata if error else None,
                        label=point_label(plan.name, gset, short, s), **named)
            n += 1


def expand(data: dict[str, Any], overrides: list[str] | None = None) -> tuple[str, list[Point]]:
    """Expand a raw spec mapping with a ``sweep`` table into resolved points.

    ``overrides`` (``--set`` strings) apply to the base spec first (they may
    also change the sweep table itself, e.g. ``sweep.random.samples=10``).
    Returns the base spec's name and the distinct points (duplicates by run id
    dropped, first kept). Raises :class:`SpecError` for an invalid base spec or
    sweep table (every grid point is checked); a random draw that does not
    validate is a point with ``error`` set (run as a failed point).
    """
    plan = _plan(data, overrides)
    _check_plan(plan)
    return plan.name, list(_iter_plan(plan))


def stream(data: dict[str, Any], overrides: list[str] | None = None):
    """Like :func:`expand`, but the points come one at a time: returns (name,
    upper bound of the number of points, iterator of points). The base spec and
    the sweep table are checked before this returns."""
    plan = _plan(data, overrides)
    _check_plan(plan)
    return plan.name, plan.size, _iter_plan(plan)


def stream_file(path: str | Path, overrides: list[str] | None = None):
    """:func:`stream` on a TOML or JSON spec file (errors prefixed with the path)."""
    from fjrun.spec import _read_mapping, with_path_prefix

    path = Path(path)
    return with_path_prefix(path, lambda: stream(_read_mapping(path), overrides))


def expand_file(path: str | Path, overrides: list[str] | None = None) -> tuple[str, list[Point]]:
    """:func:`expand` on a TOML or JSON spec file (errors prefixed with the path)."""
    from fjrun.spec import _read_mapping, with_path_prefix

    path = Path(path)
    return with_path_prefix(path, lambda: expand(_read_mapping(path), overrides))


# ------------------------------------------------------------------ execution


def run_point(spec_dict: dict[str, Any], root: str, expected: str | None = None,
              timeseries: str = "full") -> dict[str, Any]:
    """Worker task: simulate one resolved spec and write its run file (no catalog).

    Returns a small picklable dict: ``status`` 'ok' with metrics, stats, wall
    time and path, or 'failed' with ``reason``. With ``expected`` (the driver's
    run id) a worker whose fjrun computes another id (other code or version)
    refuses the point instead of storing it under an id the driver does not know.
    """
    from fjrun.simulation import simulate
    from fjrun.store import Store

    try:
        spec = Experiment.model_validate(spec_dict)
        rid = run_id(spec)
    except Exception as exc:  # noqa: BLE001 - other fjrun code on the worker
        return {"run_id": expected, "status": "failed",
                "reason": f"worker cannot read the spec: {type(exc).__name__}: {exc}"}
    if expected is not None and rid != expected:
        return {"run_id": expected, "status": "failed",
                "reason": f"worker computes run id {rid}, driver {expected}: the worker runs "
                          "other fjrun code"}
    try:
        result = simulate(spec)
        with _WRITING:  # the orphan watchdog waits for a write in progress
            path = Store(root).write(result, catalog=False, timeseries=timeseries)
    except SimulationError as exc:
        return {"run_id": rid, "status": "failed", "reason": str(exc)}
    except Exception as exc:  # noqa: BLE001 - a point's bug must not stop the sweep
        return {"run_id": rid, "status": "failed", "reason": f"{type(exc).__name__}: {exc}"}
    status = "diverged" if result.status == "diverged" else "ok"
    return {"run_id": rid, "status": status, "metrics": result.metrics, "stats": result.stats,
            "wall_time": result.wall_time, "path": str(path)}


class SchedulerLost(SimulationError):
    """The Dask scheduler went away mid-sweep (CLI exit 1, one line): finished
    runs are stored and recorded; rerunning the sweep completes the rest."""


@dataclass
class SweepReport:
    """What a sweep did. ``runs``: one entry per distinct point, in point order
    (empty when the sweep ran with ``keep_runs=False``); ``failed``: the entries
    of the failed points (always kept), each with its point values and reason."""

    name: str
    runs: list[dict[str, Any]]
    wall_time: float = 0.0
    backend: str = ""
    counts: dict[str, int] = field(default_factory=dict)
    failures: list[dict[str, Any]] = field(default_factory=list)

    @property
    def failed(self) -> list[dict[str, Any]]:
        return sorted(self.failures, key=lambda r: r["point"])

    def to_json(self) -> dict[str, Any]:
        return {"runs": self.runs, "counts": dict(self.counts),
                "skipped": self.counts.get("cached", 0), "failed": self.failed,
                "diverged": self.counts.get("diverged", 0)}


def _entry(point: Point, status: str, path: str | None, metrics: dict[str, float],
           reason: str | None = None) -> dict[str, Any]:
    if point.spec is not None:
        name, scenario, ctrl = point.spec.name, point.spec.scenario, point.spec.controller.kind
    else:  # a point whose spec does not validate: what its raw mapping says
        raw = point.data or {}
        ctrl_table = raw.get("controller")
        name, scenario = raw.get("name"), raw.get("scenario", "nominal")
        ctrl = ctrl_table.get("kind") if isinstance(ctrl_table, dict) else None
    out = {
        "run_id": point.run_id,
        "name": name,
        "label": point.label or name,
        "scenario": scenario,
        "controller": ctrl,
        "status": status,
        "path": path,
        "metrics": metrics,
        "point": point.index,
        "overrides": point.overrides,
    }
    if reason:
        out["reason"] = reason
    return out


def _row_from_meta(store, rid: str, sweep_name: str) -> dict[str, Any]:
    meta = store.read_meta(rid)
    row = store._row(meta["spec"], rid, "ok", "", metrics=meta["metrics"],
                     stats=meta["solver_stats"])
    row["sweep"] = sweep_name
    return row


def _provenance_columns(source: str | os.PathLike, overrides: list[str] | None) -> dict[str, str]:
    return {"source": str(source or ""), "overrides": json.dumps(list(overrides or []))}


def _point_columns(point: Point) -> dict[str, str]:
    """A point's catalog provenance: its label and its values (JSON, in sweep order;
    a random draw adds 'sample' and the drawn values)."""
    values = {**point.overrides, "_kind": point.kind}
    if point.zipped:
        values["_zip"] = list(point.zipped)
    name = point.spec.name if point.spec is not None else (point.data or {}).get("name", "")
    return {"label": point.label or name,
            "point": json.dumps(values, allow_nan=False, default=str)}


def _keeps_enough(stored: str, wanted: str) -> bool:
    if stored == wanted or stored == "full":
        return True
    if wanted == "none":
        return True
    if stored.startswith("every:") and wanted.startswith("every:"):
        return int(wanted.split(":")[1]) % int(stored.split(":")[1]) == 0
    return False


_WRITING = threading.Lock()


def _watch_driver(driver_pid: int, interval: float = 0.5) -> None:
    """Pool initializer: exit this worker soon after the driver is gone (killed
    with kill -9, say), instead of waiting on the task queue for ever. A run
    file being written is finished first; a simulation in progress is dropped."""

    def watch() -> None:
        while True:
            time.sleep(interval)
            try:
                os.kill(driver_pid, 0)
            except ProcessLookupError:
                break
            except PermissionError:
                continue
        _WRITING.acquire()
        os._exit(1)

    threading.Thread(target=watch, name="fjrun-driver-watchdog", daemon=True).start()


def _iter_local(tasks, root: str, workers: int, window: int | None = None,
                timeseries: str = "full"):
    """Run ``tasks`` (an iterator of (Point, spec dict)) on a local process pool,
    at most ``window`` in flight (default 4 per worker), yielding (Point, outcome)
    as they finish.

    A worker process that dies (killed by the OS, out of memory, a crash in
    compiled code) breaks the pool: a new pool takes over, and the points that
    were in flight are run again one at a time, so that a point which kills its
    worker by itself fails alone (reason given) and the others are not lost."""
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    window = window or 4 * workers
    first = next(tasks, None)
    if first is None:
        return
    suspects: list[tuple[Point, dict]] = []  # in flight when a pool broke
    pending: list[tuple[Point, dict]] = [first]
    exhausted = False
    ctx = mp.get_context("forkserver")

    def take():
        nonlocal exhausted
        if pending:
            return pending.pop(0)
        if exhausted:
            return None
        item = next(tasks, None)
        exhausted = item is None
        return item

    def top_up(pool, inflight) -> bool:
        """Submit up to the window; False when the pool is found broken."""
        while True:
            if suspects:  # run them alone: a break then names its point
                if inflight:
                    return True
                item, alone = suspects.pop(0), True
            elif len(inflight) < window:
                item, alone = take(), False
                if item is None:
                    return True
            else:
                return True
            try:
                inflight[pool.submit(run_point, item[1], root, item[0].run_id, timeseries)] = (
                    item, alone)
            except BrokenProcessPool:  # broke since the last result: not run, not suspect
                (suspects if alone else pending).insert(0, item)
                return False

    broken = True
    while broken:  # a new pool after each break
        inflight: dict[Any, tuple[tuple[Point, dict], bool]] = {}
        broken = False
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_watch_driver,
                                 initargs=(os.getpid(),)) as pool:
            try:
                broken = not top_up(pool, inflight)
                while inflight and not broken:
                    done, _ = wait(inflight, return_when=FIRST_COMPLETED)
                    for fut in done:
                        item, alone = inflight.pop(fut)
                        try:
                            out = fut.result()
                        except BrokenProcessPool:
                            broken = True
                            if not alone:
                                suspects.append(item)
                                continue
                            out = {"status": "failed", "reason": "the worker process running "
                                   "it died (killed by the OS, out of memory, or a crash in "
                                   "compiled code), also when run alone"}
                        except Exception as exc:  # noqa: BLE001 - e.g. an unpicklable result
                            out = {"status": "failed", "reason": f"{type(exc).__name__}: {exc}"}
                        yield item[0], out
                    if not broken:
                        broken = not top_up(pool, inflight)
                    if broken:
                        suspects.extend(item for item, _ in inflight.values())
                        inflight.clear()
            except BaseException:
                for fut in inflight:
                    fut.cancel()
                raise


def _scheduler_gone(client, exc: BaseException) -> bool:
    """True when a future's error means the scheduler connection is lost (as
    opposed to the point's own error, or a KilledWorker the point caused)."""
    from distributed import CancelledError

    return isinstance(exc, CancelledError | OSError) or client.status not in ("running",
                                                                               "connecting")


def _iter_dask(tasks, root: str, scheduler: str, workers: int | None, window: int | None = None,
               timeseries: str = "full"):
    """Run ``tasks`` on a dask.distributed cluster, at most ``window`` in flight
    (default 4 per worker thread, at least 16). A lost worker's points are run
    again by the scheduler on the others; a lost scheduler raises SchedulerLost."""
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise SpecError("--scheduler: dask.distributed is not installed "
                        "(pip install 'fjrun[dask]')") from None
    first = next(tasks, None)
    if first is None:
        return
    cluster = None
    if scheduler == "local":
        cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                               processes=True, host="127.0.0.1", dashboard_address=None)
        address: Any = cluster
    else:
        address = scheduler
    done = 0
    import logging

    # the client logs each failed reconnection with a traceback (also after the
    # sweep has given up): a lost scheduler is reported by SchedulerLost in one
    # line instead, and the loggers stay quiet after it
    quiet = [logging.getLogger(n) for n in ("distributed", "distributed.client",
                                             "distributed.comm", "distributed.core")]
    levels = [q.level for q in quiet]
    for q in quiet:
        q.setLevel(logging.CRITICAL)
    lost_it = False
    try:
        try:
            client = Client(address, timeout="20s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise SpecError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
        try:
            window = window or max(16, 4 * sum(client.nthreads().values()))
            ac = as_completed()
            inflight: dict[str, Point] = {}

            def submit(item) -> None:
                p, d = item
                fut = client.submit(run_point, d, root, p.run_id, timeseries, key=f"fjrun-run-{p.run_id}",
                                    pure=False)
                inflight[fut.key] = p
                ac.add(fut)

            def lost(exc: BaseException) -> SchedulerLost:
                return SchedulerLost(
                    f"--scheduler {scheduler}: lost the scheduler after {done} point(s) of this "
                    f"run ({type(exc).__name__}); finished runs are stored, rerun the same "
                    "command to complete the rest")

            try:
                submit(first)
                for item in itertools.islice(tasks, window - 1):
                    submit(item)
                for fut in ac:
                    p = inflight.pop(fut.key)
                    try:
                        out = fut.result()
                    except Exception as exc:  # noqa: BLE001 - worker lost, task erred
                        if _scheduler_gone(client, exc):
                            raise lost(exc) from None
                        out = {"status": "failed", "reason": f"{type(exc).__name__}: {exc}"}
                    fut.release()
                    done += 1
                    yield p, out
                    item = next(tasks, None)
                    if item is not None:
                        submit(item)
            except (OSError, TimeoutError) as exc:  # submitting to a scheduler that is gone
                raise lost(exc) from None
        finally:
            try:
                client.close(timeout=5)
            except Exception:  # noqa: BLE001 - closing a client whose scheduler is gone
                pass
    except SchedulerLost:
        lost_it = True
        raise
    finally:
        if cluster is not None:
            cluster.close()
        if not lost_it:
            for q, level in zip(quiet, levels, strict=True):
                q.setLevel(level)


class _Recorder:
    """Catalog rows waiting to be recorded: written every ``flush_every`` seconds
    (or less often when a catalog write is slow: it takes at most about a tenth
    of the sweep's time), whenever MAX_PENDING rows wait, and at the end. Each
    batch is appended as one catalog segment (``Store.record(compact=False)``:
    the catalog is not read); the store compacts them when enough wait."""

    MAX_PENDING = 500

    def __init__(self, store, flush_every: float):
        self.store, self.flush_every = store, flush_every
        self.pending: list[dict[str, Any]] = []
        self.last = time.monotonic()
        self.cost = 0.0

    def add(self, row: dict[str, Any]) -> None:
        self.pending.append(row)
        if (len(self.pending) >= self.MAX_PENDING
                or time.monotonic() - self.last >= max(self.flush_every, 10 * self.cost)):
            self.flush()

    def flush(self) -> None:
        t = time.monotonic()
        self.store.record(self.pending, compact=False)
        self.pending = []
        _release_arrow_memory()
        self.last = time.monotonic()
        self.cost = self.last - t


def _release_arrow_memory() -> None:
    """Hand the memory Arrow's pool kept from the last catalog write (or
    compaction) back, so the pool (mimalloc) does not keep the largest of them
    (when every batch rewrote the whole catalog: 5 000 rows recorded 25 at a
    time, +97 MiB without this, +51 MiB with it, measured)."""
    import pyarrow as pa

    pa.default_memory_pool().release_unused()


def run_sweep(
    points: Iterable[Point],
    store,
    *,
    name: str,
    workers: int | None = None,
    scheduler: str | None = None,
    force: bool = False,
    progress: Callable[[int, int | None], None] | None = None,
    flush_every: float = 2.0,
    total: int | None = None,
    keep_runs: bool = True,
    window: int | None = None,
    timeseries: str = "full",
    source: str = "",
    overrides: list[str] | None = None,
) -> SweepReport:
    """Run every point not already in ``store`` (all with ``force``).

    ``points`` may be a list or an iterator (see :func:`stream`): points are
    taken one at a time, at most ``window`` run at once, and with
    ``keep_runs=False`` only the counts and the failed points are kept, so the
    driver's memory does not grow with the points' results.

    A point is skipped ('cached') when its run file is intact (present, readable,
    checksum matching: :meth:`fjrun.store.Store.intact`); a damaged one is run
    again and its file replaced. If a skipped run is missing from the catalog
    (a sweep killed between writing a file and recording it), its row is
    recorded from the file's metadata. A point whose spec does not validate, or
    whose run fails, is a failed point (catalog row with its reason); the other
    points run. Catalog rows (``sweep`` = ``name``) are recorded by the driver in
    batches (see :class:`_Recorder`) and at the end, also when interrupted.
    ``progress(done, total)`` is called for each point done (skipped included).

    ``timeseries`` ('full', 'none', 'every:N') is what each run file keeps
    (metrics always come from the full solution); a stored point that keeps
    fewer samples than asked for is run again. ``source`` (the spec file) and
    ``overrides`` (the --set strings) are recorded with every point's values
    and label as catalog provenance (never part of the run id).
    """
    from fjrun.store import Store, parse_timeseries

    timeseries = parse_timeseries(timeseries)
    prov = _provenance_columns(source, overrides)

    store = store if isinstance(store, Store) else Store(store)
    root = str(store.root.resolve())
    t0 = time.perf_counter()
    if total is None and hasattr(points, "__len__"):
        total = len(points)  # type: ignore[arg-type]
    # the run ids listed as stored: two columns read, never the rows' specs
    listed = {rid for rid, status in store.catalog_status().items()
              if status in ("ok", "diverged")}
    rec = _Recorder(store, flush_every)
    runs: dict[int, dict[str, Any]] | None = {} if keep_runs else None
    failures: list[dict[str, Any]] = []
    counts = {"ok": 0, "cached": 0, "failed": 0, "diverged": 0}
    done = 0

    def finish(p: Point, entry: dict[str, Any], row: dict[str, Any] | None) -> None:
        nonlocal done
        counts[entry["status"]] += 1
        if entry["status"] == "failed":
            failures.append(entry)
        if runs is not None:
            runs[p.index] = entry
        if row is not None:
            row["sweep"] = name
            row.update(prov, **_point_columns(p))
            rec.add(row)
        done += 1
        if progress is not None:
            progress(done, total)

    def todo():
        for p in points:
            if p.spec is None:  # its spec does not validate: failed, never run
                finish(p, _entry(p, "failed", None, {}, p.error),
                       store._row(p.data or {}, p.run_id, "failed", p.error or ""))
                continue
            if not force and store.intact(p.run_id):
                try:
                    meta = store.read_meta(p.run_id)
                except Exception:  # noqa: BLE001 - removed meanwhile: run it again
                    yield p, resolved_dict(p.spec)
                    continue
                if not _keeps_enough(meta.get("timeseries", "full"), timeseries):
                    yield p, resolved_dict(p.spec)  # keeps fewer samples than asked for
                    continue
                backfill = None
                if p.run_id not in listed:
                    backfill = _row_from_meta(store, p.run_id, name)
                    backfill["timeseries"] = meta.get("timeseries", "full")
                status = "diverged" if meta.get("status") == "diverged" else "cached"
                finish(p, _entry(p, status, str(store.path_for(p.run_id)),
                                 meta.get("metrics", {})), backfill)
                continue
            yield p, resolved_dict(p.spec)

    if scheduler:
        backend = f"dask {scheduler}"
        stream_ = _iter_dask(todo(), root, scheduler, workers, window, timeseries)
    else:
        workers = max(1, workers or os.cpu_count() or 1)
        backend = f"{workers} local process(es)"
        stream_ = _iter_local(todo(), root, workers, window, timeseries)

    try:
        for p, out in stream_:
            if out["status"] in ("ok", "diverged"):  # diverged: stored, error out of bound
                row = store._row(resolved_dict(p.spec), p.run_id, out["status"], "",
                                 metrics=out["metrics"], stats=out["stats"],
                                 wall_time=out["wall_time"])
                row["timeseries"] = timeseries
                finish(p, _entry(p, out["status"], out["path"], out["metrics"]), row)
            else:
                row = store._row(resolved_dict(p.spec), p.run_id, "failed", out["reason"])
                finish(p, _entry(p, "failed", None, {}, out["reason"]), row)
    finally:
        rec.flush()
        store.compact()  # catalog.parquet complete again for readers without fjrun

    ordered = [runs[i] for i in sorted(runs)] if runs is not None else []
    return SweepReport(name=name, runs=ordered, wall_time=time.perf_counter() - t0,
                       backend=backend, counts=counts, failures=failures)


# ---------------------------------------------------------------- summaries


def summarise(catalog_df, sweep: str | None = None,
              metrics: Iterable[str] = SUMMARY_METRICS):
    """Per controller and metric: n, failed, mean, std, p5, p50, p95, worst.

    ``catalog_df`` is a store catalog (``Store.catalog()``); ``sweep`` keeps the
    rows of one sweep (the ``sweep`` column, the base spec's name); by default
    every row with a non-empty ``sweep`` is used. ``worst`` is the largest value
    (every summarised metric is lower-is-better); ``std`` is the sample standard
    deviation (ddof = 1); percentiles use numpy's linear interpolation. Failed
    runs are counted in ``failed`` and left out of the statistics; diverged runs
    (tracking error beyond metrics.error_bound) are counted in ``diverged`` and
    kept in the statistics (their metrics are real).

    A sweep's rows are every run recorded under its name: when the spec, or an
    fjrun version that changes run ids, changed between sweeps into the same
    store, both generations are summarised together. Use one store per
    generation, or filter the catalog first (e.g. on ``git_commit``).
    """
    import pandas as pd

    cols = ["controller", "metric", "n", "failed", "diverged", "mean", "std", "p5", "p50", "p95",
            "worst"]
    df = catalog_df
    if "sweep" in df.columns:
        df = df[df["sweep"] == sweep] if sweep is not None else df[
            df["sweep"].fillna("").astype(str) != ""]
    rows = []
    for ctrl, g in df.groupby("controller", sort=True):
        ok = g[g["status"].isin(("ok", "diverged"))]
        n_failed = int((~g["status"].isin(("ok", "diverged"))).sum())
        n_div = int((g["status"] == "diverged").sum())
        for m in metrics:
            v = ok[m].to_numpy(dtype=float) if m in ok.columns else np.array([])
            v = v[np.isfinite(v)]
            if v.size == 0:
                rows.append({"controller": ctrl, "metric": m, "n": 0, "failed": n_failed,
                             "diverged": n_div, **{k: math.nan for k in cols[5:]}})
                continue
            rows.append({
                "controller": ctrl, "metric": m, "n": int(v.size), "failed": n_failed,
                "diverged": n_div, "mean": float(v.mean()),
                "std": float(v.std(ddof=1)) if v.size > 1 else 0.0,
                "p5": float(np.percentile(v, 5)), "p50": float(np.percentile(v, 50)),
                "p95": float(np.percentile(v, 95)), "worst": float(v.max()),
            })
    return pd.DataFrame(rows, columns=cols)


# ---------------------------------------------------------------------- CLI


TABLE_POINTS = 100  # fjrun sweep lists the points of a sweep up to this size
POINT_METRICS = (("itae", "ITAE"), ("max_abs_error", "max|e|"), ("max_ss_error", "ss|e|"),
                 ("peak_torque", "peak|τ|"))


def points_table(report: SweepReport):
    """A rich table of a sweep's points, in point order: the point, its controller, its
    status ('stored' when it was already in the store), its swept values and metrics."""
    from fjrun.tables import format_table

    paths: list[str] = []
    for r in report.runs:
        paths += [p for p in r["overrides"] if p not in paths]
    short = {p: p.rsplit(".", 1)[-1] for p in paths}
    if len(set(short.values())) < len(short):  # two paths end alike: full paths
        short = {p: p for p in paths}
    rows = []
    for r in report.runs:
        row = {"point": r["point"], "controller": r["controller"],
               "status": "stored" if r["status"] == "cached" else r["status"]}
        for p in paths:
            v = r["overrides"].get(p)
            row[short[p]] = v if isinstance(v, int | float | str) or v is None else json.dumps(v)
        row.update({label: r["metrics"].get(key) for key, label in POINT_METRICS})
        rows.append(row)
    cols = ["point", "controller", "status", *short.values(), *(lab for _, lab in POINT_METRICS)]
    return format_table(cols, rows, "table", title=f"sweep {report.name}: {len(rows)} point(s)")


def _print_points(report: SweepReport, listed: bool) -> None:
    from rich.console import Console

    console = Console() if sys.stdout.isatty() else Console(width=200)
    if listed and report.runs:
        console.print(points_table(report))
    elif not listed:
        console.print(f"(more than {TABLE_POINTS} points: `fjrun report --sweep "
                      f"{report.name}` lists them)")


def sweep_command(spec_path: Path, store_path: Path | None, workers: int | None,
                  scheduler: str | None, overrides: list[str], force: bool,
                  as_json: bool, timeseries: str = "full") -> int:
    """The body of ``fjrun sweep``; returns the exit code (1 if any point failed)."""
    from fjrun.store import Store, parse_timeseries

    if workers is not None and scheduler is not None and scheduler != "local":
        raise SpecError("--workers and --scheduler: give one (the cluster sets its workers)")
    if workers is not None and workers < 1:
        raise SpecError(f"--workers: must be >= 1 (got {workers})")
    if scheduler is not None and scheduler != "local" and "://" not in scheduler:
        raise SpecError(f"--scheduler: {scheduler!r} is not an address such as "
                        "tcp://127.0.0.1:8786 or 'local'")
    timeseries = parse_timeseries(timeseries)
    name, total, points = stream_file(spec_path, overrides)  # bad input: exit 2, nothing run
    store = Store(store_path)
    tty = sys.stdout.isatty() and not as_json
    # without --json only the counts and the failed points are kept (bounded memory),
    # unless the sweep is small enough for its table of points
    listed = total is not None and total <= TABLE_POINTS
    kw = {"name": name, "workers": workers, "scheduler": scheduler, "force": force,
          "total": total, "keep_runs": as_json or listed, "timeseries": timeseries,
          "source": str(Path(spec_path).resolve()), "overrides": overrides}
    if tty:
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        bar = Progress(TextColumn(f"sweep {name}"), BarColumn(), MofNCompleteColumn(),
                       TimeElapsedColumn(), TimeRemainingColumn())
        with bar:
            task = bar.add_task("run", total=total)

            def progress(done: int, total: int | None) -> None:
                bar.update(task, completed=done, total=total)

            report = run_sweep(points, store, progress=progress, **kw)
    else:
        report = run_sweep(points, store, **kw)
    c = report.counts
    n = sum(c.values())
    if as_json:
        print(json.dumps(report.to_json(), indent=2, allow_nan=True))
    elif c["ok"] == 0 and c["failed"] == 0 and c["diverged"] == 0:
        _print_points(report, listed)
        print(f"sweep {name}: nothing to do, all {n} point(s) already in {store.root}")
    else:
        _print_points(report, listed)
        print(f"sweep {name}: {n} point(s): {c['ok']} run, {c['cached']} already "
              f"stored, {c['failed']} failed, {c['diverged']} diverged (tracking error beyond "
              f"metrics.error_bound) ({report.backend}, {report.wall_time:.1f} s); "
              f"store {store.root}")
    for r in report.failed:
        values = json.dumps(r["overrides"], sort_keys=True, default=str)
        print(f"failed: point {r['point']} run {r['run_id']} {values}: {r['reason']}",
              file=sys.stderr)
    return 1 if report.failed else 0
