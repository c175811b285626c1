"""Sweeps: expand a spec's ``[sweep]`` tables into points, run them, summarise.

This module is the facade (every name below is importable from here) and the
``fjrun sweep`` command. The work, and its documentation, is in
:mod:`fjrun.sweep_expand` (expansion: grids, random draws, resolved points),
:mod:`fjrun.sweep_run` (the driver, the local pool and Dask) and
:mod:`fjrun.sweep_summary` (summaries).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from fjrun.errors import SpecError, require_at_least
from fjrun.sweep_expand import (  # noqa: F401 - the public names and those other modules use
    _UNIFORM_KINDS,
    Point,
    _draw,
    _get_path,
    _set_path,
    _value,
    expand,
    expand_file,
    point_label,
    stream,
    stream_file,
)
from fjrun.sweep_run import (  # noqa: F401
    _WRITING,
    SchedulerLost,
    SweepReport,
    _entry,
    _iter_dask,
    _iter_local,
    _keeps_enough,
    _Recorder,
    _row_from_meta,
    _watch_driver,
    run_point,
    run_sweep,
)
from fjrun.sweep_summary import SUMMARY_METRICS, summarise  # noqa: F401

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
    if workers is not None:
        require_at_least("--workers", workers, 1)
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
