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
    "run_sweep",
    "summarise",
    "SUMMARY_METRICS",
]

SUMMARY_METRICS = ("itae", "max_ss_error", "peak_torque")
_UNIFORM_KINDS = ("uniform", "relative_uniform")


@dataclass(frozen=True)
class Point:
    """One resolved sweep point."""

    index: int
    spec: Experiment
    run_id: str
    overrides: dict[str, Any]  # path -> value set at this point (tables shown by kind)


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


def expand(data: dict[str, Any], overrides: list[str] | None = None) -> tuple[str, list[Point]]:
    """Expand a raw spec mapping with a ``sweep`` table into resolved points.

    ``overrides`` (``--set`` strings) apply to the base spec first (they may
    also change the sweep table itself, e.g. ``sweep.random.samples=10``).
    Returns the base spec's name and the distinct points (duplicates by run id
    dropped, first kept). Raises :class:`SpecError` for any invalid point.
    """
    from fjrun.spec import apply_overrides

    raw = apply_overrides(data, overrides or [])
    base_spec = spec_from_dict(raw)  # checks the sweep table and the base spec
    sweep: Sweep | None = base_spec.sweep
    if sweep is None:
        raise SpecError("sweep: the spec has no [sweep] table (use 'fjrun simulate' for one run)")
    base = {k: v for k, v in raw.items() if k != "sweep"}

    grid_paths = list(sweep.grid)
    combos = list(itertools.product(*(sweep.grid[p] for p in grid_paths))) or [()]
    rnd = sweep.random
    rnd_paths = sorted(rnd.params) if rnd else []
    U, Z = _draw(rnd, len(rnd_paths)) if rnd else (None, None)

    points: list[Point] = []
    seen: set[str] = set()
    idx = 0
    for combo in combos:
        gdata = json.loads(json.dumps(base))
        gset: dict[str, Any] = {}
        for path, value in zip(grid_paths, combo, strict=True):
            _set_path(gdata, path, json.loads(json.dumps(value)), f"sweep.grid.{path}")
            gset[path] = _label(value)
        gspec = _validate(gdata, f"sweep point {gset}")
        if rnd is None:
            samples: Iterable[dict[str, Any] | None] = [None]
        else:
            resolved = resolved_dict(gspec)
            bases = {p: _get_path(resolved, p) for p in rnd_paths}
            samples = (
                {p: _value(rnd.params[p], U[s, j], Z[s, j], bases[p], p)
                 for j, p in enumerate(rnd_paths)}
                for s in range(rnd.samples)
            )
        for s, sample in enumerate(samples):
            if sample is None:
                spec, point_set = gspec, dict(gset)
            else:
                pdata = json.loads(json.dumps(gdata))
                for path, value in sample.items():
                    _set_path(pdata, path, value, f"sweep.random.params.{path}")
                point_set = {**gset, "sample": s, **sample}
                spec = _validate(pdata, f"sweep point {idx} (sample {s} of {gset or 'base'})")
            rid = run_id(spec)
            idx += 1
            if rid in seen:
                continue
            seen.add(rid)
            points.append(Point(len(points), spec, rid, point_set))
    return base_spec.name, points


def expand_file(path: str | Path, overrides: list[str] | None = None) -> tuple[str, list[Point]]:
    """:func:`expand` on a TOML or JSON spec file (errors prefixed with the path)."""
    from fjrun.spec import _read_mapping, with_path_prefix

    path = Path(path)
    return with_path_prefix(path, lambda: expand(_read_mapping(path), overrides))


# ------------------------------------------------------------------ execution


def run_point(spec_dict: dict[str, Any], root: str, expected: str | None = None
              ) -> dict[str, Any]:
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
            path = Store(root).write(result, catalog=False)
    except SimulationError as exc:
        return {"run_id": rid, "status": "failed", "reason": str(exc)}
    except Exception as exc:  # noqa: BLE001 - a point's bug must not stop the sweep
        return {"run_id": rid, "status": "failed", "reason": f"{type(exc).__name__}: {exc}"}
    status = "diverged" if result.status == "diverged" else "ok"
    return {"run_id": rid, "status": status, "metrics": result.metrics, "stats": result.stats,
            "wall_time": result.wall_time, "path": str(path)}


@dataclass
class SweepReport:
    """What a sweep did: one entry per distinct point, in point order."""

    name: str
    runs: list[dict[str, Any]]
    wall_time: float = 0.0
    backend: str = ""
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def failed(self) -> list[dict[str, Any]]:
        return [r for r in self.runs if r["status"] == "failed"]

    def to_json(self) -> dict[str, Any]:
        return {"runs": self.runs, "skipped": self.counts.get("cached", 0),
                "failed": self.counts.get("failed", 0),
                "diverged": self.counts.get("diverged", 0)}


def _entry(point: Point, status: str, path: str | None, metrics: dict[str, float],
           reason: str | None = None) -> dict[str, Any]:
    out = {
        "run_id": point.run_id,
        "name": point.spec.name,
        "scenario": point.spec.scenario,
        "controller": point.spec.controller.kind,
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


def _iter_local(tasks: list[tuple[Point, dict]], root: str, workers: int):
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = mp.get_context("forkserver")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_watch_driver,
                             initargs=(os.getpid(),)) as pool:
        futures = {pool.submit(run_point, d, root, p.run_id): p for p, d in tasks}
        try:
            for fut in as_completed(futures):
                try:
                    out = fut.result()
                except Exception as exc:  # noqa: BLE001 - e.g. a worker killed by the OS
                    out = {"status": "failed", "reason": f"{type(exc).__name__}: {exc}"}
                yield futures[fut], out
        except BaseException:
            for fut in futures:
                fut.cancel()
            raise


def _iter_dask(tasks: list[tuple[Point, dict]], root: str, scheduler: str, workers: int | None):
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise SpecError("--scheduler: dask.distributed is not installed "
                        "(pip install 'fjrun[dask]')") from None
    cluster = None
    if scheduler == "local":
        cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                               processes=True, host="127.0.0.1", dashboard_address=None)
        address: Any = cluster
    else:
        address = scheduler
    try:
        try:
            client = Client(address, timeout="20s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise SpecError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
        try:
            futures = client.map(run_point, [d for _, d in tasks], [root] * len(tasks),
                                 [p.run_id for p, _ in tasks],
                                 key=[f"fjrun-run-{p.run_id}" for p, _ in tasks], pure=False)
            by_key = {f.key: p for f, (p, _) in zip(futures, tasks, strict=True)}
            for fut in as_completed(futures):
                try:
                    out = fut.result()
                except Exception as exc:  # noqa: BLE001 - worker lost, task erred
                    out = {"status": "failed", "reason": f"{type(exc).__name__}: {exc}"}
                yield by_key[fut.key], out
        finally:
            client.close()
    finally:
        if cluster is not None:
            cluster.close()


def run_sweep(
    points: list[Point],
    store,
    *,
    name: str,
    workers: int | None = None,
    scheduler: str | None = None,
    force: bool = False,
    progress: Callable[[int, int], None] | None = None,
    flush_every: float = 2.0,
) -> SweepReport:
    """Run every point not already in ``store`` (all with ``force``).

    Catalog rows (``sweep`` = ``name``) are recorded by the driver in batches
    (every ``flush_every`` seconds and at the end, also when interrupted).
    Points whose run file is present are 'cached'; if such a run is missing
    from the catalog (a sweep killed between writing a file and recording it),
    its row is recorded from the file's metadata. ``progress(done, total)`` is
    called for each finished point to run.
    """
    from fjrun.store import Store

    store = store if isinstance(store, Store) else Store(store)
    root = str(store.root.resolve())
    t0 = time.perf_counter()
    entries: dict[str, dict[str, Any]] = {}
    todo: list[tuple[Point, dict]] = []
    catalog = store.catalog()
    listed = (set(catalog.loc[catalog["status"].isin(("ok", "diverged")), "run_id"])
              if len(catalog) else set())
    backfill = []
    for p in points:
        if not force and store.has(p.run_id):
            try:
                meta = store.read_meta(p.run_id)
            except Exception:  # noqa: BLE001 - unreadable file: run it again
                todo.append((p, resolved_dict(p.spec)))
                continue
            entries[p.run_id] = _entry(
                p, "diverged" if meta.get("status") == "diverged" else "cached",
                str(store.path_for(p.run_id)), meta.get("metrics", {}))
            if p.run_id not in listed:
                backfill.append(_row_from_meta(store, p.run_id, name))
        else:
            todo.append((p, resolved_dict(p.spec)))
    store.record(backfill)

    if scheduler:
        backend = f"dask {scheduler}"
        stream = _iter_dask(todo, root, scheduler, workers) if todo else iter(())
    else:
        workers = max(1, workers or os.cpu_count() or 1)
        backend = f"{workers} local process(es)"
        stream = _iter_local(todo, root, min(workers, len(todo))) if todo else iter(())

    pending: list[dict[str, Any]] = []
    last = time.monotonic()
    done = 0
    try:
        for p, out in stream:
            if out["status"] in ("ok", "diverged"):  # diverged: stored, error out of bound
                row = store._row(resolved_dict(p.spec), p.run_id, out["status"], "",
                                 metrics=out["metrics"], stats=out["stats"],
                                 wall_time=out["wall_time"])
                entries[p.run_id] = _entry(p, out["status"], out["path"], out["metrics"])
            else:
                row = store._row(resolved_dict(p.spec), p.run_id, "failed", out["reason"])
                entries[p.run_id] = _entry(p, "failed", None, {}, out["reason"])
            row["sweep"] = name
            pending.append(row)
            done += 1
            if progress is not None:
                progress(done, len(todo))
            if time.monotonic() - last >= flush_every:
                store.record(pending)
                pending, last = [], time.monotonic()
    finally:
        store.record(pending)

    runs = [entries[p.run_id] for p in points if p.run_id in entries]
    counts = {s: sum(r["status"] == s for r in runs)
              for s in ("ok", "cached", "failed", "diverged")}
    return SweepReport(name=name, runs=runs, wall_time=time.perf_counter() - t0,
                       backend=backend, counts=counts)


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


def sweep_command(spec_path: Path, store_path: Path | None, workers: int | None,
                  scheduler: str | None, overrides: list[str], force: bool,
                  as_json: bool) -> int:
    """The body of ``fjrun sweep``; returns the exit code (1 if any point failed)."""
    from fjrun.store import Store

    if workers is not None and scheduler is not None and scheduler != "local":
        raise SpecError("--workers and --scheduler: give one (the cluster sets its workers)")
    if workers is not None and workers < 1:
        raise SpecError(f"--workers: must be >= 1 (got {workers})")
    if scheduler is not None and scheduler != "local" and "://" not in scheduler:
        raise SpecError(f"--scheduler: {scheduler!r} is not an address such as "
                        "tcp://127.0.0.1:8786 or 'local'")
    name, points = expand_file(spec_path, overrides)
    store = Store(store_path)
    tty = sys.stdout.isatty() and not as_json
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
            task = bar.add_task("run", total=None)

            def progress(done: int, total: int) -> None:
                bar.update(task, completed=done, total=total)

            report = run_sweep(points, store, name=name, workers=workers,
                               scheduler=scheduler, force=force, progress=progress)
    else:
        report = run_sweep(points, store, name=name, workers=workers, scheduler=scheduler,
                           force=force)
    c = report.counts
    if as_json:
        print(json.dumps(report.to_json(), indent=2, allow_nan=True))
    elif c["ok"] == 0 and c["failed"] == 0 and c["diverged"] == 0:
        print(f"sweep {name}: nothing to do, all {len(points)} point(s) already in "
              f"{store.root}")
    else:
        print(f"sweep {name}: {len(points)} point(s): {c['ok']} run, {c['cached']} already "
              f"stored, {c['failed']} failed, {c['diverged']} diverged (tracking error beyond "
              f"metrics.error_bound) ({report.backend}, {report.wall_time:.1f} s); "
              f"store {store.root}")
    for r in report.failed:
        print(f"failed: point {r['point']} run {r['run_id']}: {r['reason']}", file=sys.stderr)
    return 1 if report.failed else 0
