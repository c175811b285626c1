"""Sweep execution: the driver (:func:`run_sweep`) and its backends, a local process
pool and a dask.distributed cluster (fjrun.sweep).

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

import contextlib
import itertools
import json
import os
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from fjrun.errors import SimulationError, SpecError
from fjrun.spec import Experiment, resolved_dict, run_id
from fjrun.sweep_expand import Point

__all__ = ["run_point", "run_sweep", "SchedulerLost", "SweepReport"]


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
    worker by itself fails alone (reason given) and the others are not lost.

    Longer than 80 lines on purpose: the pool, the window, the pending points and
    the suspects are one state machine, clearer in one place than split."""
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


@contextlib.contextmanager
def _dask_session(cluster):
    """The Dask loggers quiet while a sweep runs, and ``cluster`` (a LocalCluster, or
    None) closed at the end. The client logs each failed reconnection with a
    traceback (also after the sweep has given up): a lost scheduler is reported by
    SchedulerLost in one line instead, and the loggers stay quiet after it."""
    import logging

    quiet = [logging.getLogger(n) for n in ("distributed", "distributed.client",
                                             "distributed.comm", "distributed.core")]
    levels = [q.level for q in quiet]
    for q in quiet:
        q.setLevel(logging.CRITICAL)
    lost_it = False
    try:
        yield
    except SchedulerLost:
        lost_it = True
        raise
    finally:
        if cluster is not None:
            cluster.close()
        if not lost_it:
            for q, level in zip(quiet, levels, strict=True):
                q.setLevel(level)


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
    with _dask_session(cluster):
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
    store = store if isinstance(store, Store) else Store(store)
    root = str(store.root.resolve())
    t0 = time.perf_counter()
    if total is None and hasattr(points, "__len__"):
        total = len(points)  # type: ignore[arg-type]
    # the run ids listed as stored: two columns read, never the rows' specs
    listed = {rid for rid, status in store.catalog_status().items()
              if status in ("ok", "diverged")}
    tally = _Tally(name, _provenance_columns(source, overrides), _Recorder(store, flush_every),
                   keep_runs, progress, total)
    todo = _todo(points, store, tally, force, listed, timeseries)
    if scheduler:
        backend = f"dask {scheduler}"
        stream_ = _iter_dask(todo, root, scheduler, workers, window, timeseries)
    else:
        workers = max(1, workers or os.cpu_count() or 1)
        backend = f"{workers} local process(es)"
        stream_ = _iter_local(todo, root, workers, window, timeseries)

    try:
        for p, out in stream_:
            _record_outcome(store, tally, p, out, timeseries)
    finally:
        tally.rec.flush()
        store.compact()  # catalog.parquet complete again for readers without fjrun

    runs = tally.runs
    ordered = [runs[i] for i in sorted(runs)] if runs is not None else []
    return SweepReport(name=name, runs=ordered, wall_time=time.perf_counter() - t0,
                       backend=backend, counts=tally.counts, failures=tally.failures)


class _Tally:
    """What a sweep's driver has seen: counts, failed entries, the entries kept
    (``keep_runs``), the catalog rows waiting (:class:`_Recorder`) and progress."""

    def __init__(self, name: str, prov: dict[str, str], rec: _Recorder, keep_runs: bool,
                 progress: Callable[[int, int | None], None] | None, total: int | None):
        self.name, self.prov, self.rec = name, prov, rec
        self.runs: dict[int, dict[str, Any]] | None = {} if keep_runs else None
        self.failures: list[dict[str, Any]] = []
        self.counts = {"ok": 0, "cached": 0, "failed": 0, "diverged": 0}
        self.done = 0
        self.progress, self.total = progress, total

    def finish(self, p: Point, entry: dict[str, Any], row: dict[str, Any] | None) -> None:
        self.counts[entry["status"]] += 1
        if entry["status"] == "failed":
            self.failures.append(entry)
        if self.runs is not None:
            self.runs[p.index] = entry
        if row is not None:
            row["sweep"] = self.name
            row.update(self.prov, **_point_columns(p))
            self.rec.add(row)
        self.done += 1
        if self.progress is not None:
            self.progress(self.done, self.total)


def _todo(points, store, tally: _Tally, force: bool, listed: set[str], timeseries: str):
    """The (point, resolved spec dict) pairs to run; a point that is not run (an
    invalid spec, an intact stored run) is finished in ``tally`` as it comes."""
    for p in points:
        if p.spec is None:  # its spec does not validate: failed, never run
            tally.finish(p, _entry(p, "failed", None, {}, p.error),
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
                backfill = _row_from_meta(store, p.run_id, tally.name)
                backfill["timeseries"] = meta.get("timeseries", "full")
            status = "diverged" if meta.get("status") == "diverged" else "cached"
            tally.finish(p, _entry(p, status, str(store.path_for(p.run_id)),
                                   meta.get("metrics", {})), backfill)
            continue
        yield p, resolved_dict(p.spec)


def _record_outcome(store, tally: _Tally, p: Point, out: dict[str, Any],
                    timeseries: str) -> None:
    """A run point's outcome from its backend into the tally (and its catalog row)."""
    if out["status"] in ("ok", "diverged"):  # diverged: stored, error out of bound
        row = store._row(resolved_dict(p.spec), p.run_id, out["status"], "",
                         metrics=out["metrics"], stats=out["stats"],
                         wall_time=out["wall_time"])
        row["timeseries"] = timeseries
        tally.finish(p, _entry(p, out["status"], out["path"], out["metrics"]), row)
    else:
        row = store._row(resolved_dict(p.spec), p.run_id, "failed", out["reason"])
        tally.finish(p, _entry(p, "failed", None, {}, out["reason"]), row)
