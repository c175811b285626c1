"""``fjrun report``: tables (runs, paper comparison, sweep summary) from the store alone.

Nothing here simulates: every number comes from the catalog
(``STORE/catalog.parquet``) and every curve from the stored run files.

Output contract:

* ``table``: rich tables on the terminal;
* ``markdown`` / ``latex``: the tables one after another on stdout (a heading
  line ``### ...`` or a comment line ``% ...`` before each), so that
  ``fjrun report --format latex > table.tex`` gives a file to ``\\input``;
* ``csv``: exactly one table per output (a CSV stream holds one table):
  the runs table unless ``--table compare`` or ``--table sweep`` picks another;
* ``json``: one object ``{"store", "runs", "compare", "sweep_summary"}``
  (keys for tables that are absent or not asked for are left out); NaN is null.

Messages that are not tables (figure files written, notes) go to stderr in
the text formats so that stdout stays clean.
"""

from __future__ import annotations

import fnmatch
import json
import math
import re
import sys
from pathlib import Path
from typing import Any

from fjrun.errors import SpecError
from fjrun.metrics import METRIC_KEYS
from fjrun.rows import (  # noqa: F401 - re-exported
    RUN_COLUMNS,
    _text,
    overrides_of_row,
    point_values,
    provenance_of_row,
    sweep_kind,
    swept_params,
)

__all__ = [
    "report", "select_runs", "runs_rows", "compare_rows_from_catalog", "summarise",
    "summary_rows", "parse_metrics", "DEFAULT_METRICS", "TABLES", "FIGURE_FORMATS",
    "metrics_of_row",
]

FORMATS = ("table", "markdown", "csv", "latex", "json")
TABLES = ("all", "runs", "compare", "sweep")
FIGURE_FORMATS = ("png", "svg", "pdf")
DEFAULT_METRICS = ("itae", "iae", "max_abs_error", "max_ss_error", "rms_ss_error",
                   "peak_torque")
SUMMARY_STATS = ("mean", "std", "p5", "p50", "p95", "worst")
_PER_JOINT = re.compile(r"^(" + "|".join(METRIC_KEYS) + r")_\d+$")


# ------------------------------------------------------------------ options
def _split(values: list[str] | tuple[str, ...] | None) -> list[str]:
    """Repeated options, each possibly comma separated: ['a,b', 'c'] -> [a, b, c]."""
    out: list[str] = []
    for v in values or []:
        out += [p.strip() for p in str(v).split(",") if p.strip()]
    return out


def parse_metrics(text: str | list[str] | None) -> list[str]:
    """The ``--metrics`` list (comma separated and/or repeated), checked."""
    if text is None:
        return list(DEFAULT_METRICS)
    names = _split([text] if isinstance(text, str) else text)
    if not names:
        raise SpecError(f"--metrics: empty; valid metrics: {', '.join(METRIC_KEYS)}")
    bad = [m for m in names if m not in METRIC_KEYS and not _PER_JOINT.match(m)]
    if bad:
        raise SpecError(
            f"--metrics: unknown metric(s) {', '.join(repr(b) for b in bad)}; valid metrics: "
            f"{', '.join(METRIC_KEYS)} (or per joint, e.g. itae_1)"
        )
    return list(dict.fromkeys(names))


def _check_choice(option: str, value: str, valid: tuple[str, ...]) -> str:
    if value not in valid:
        raise SpecError(f"{option}: {value!r} is not one of {', '.join(valid)}")
    return value


# ----------------------------------------------------------------- catalog
def _finite(v: Any) -> Any:
    """JSON-friendly scalar: numpy types to Python, NaN to None."""
    if v is None:
        return None
    if hasattr(v, "item"):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def metrics_of_row(row) -> dict[str, float]:
    """The metrics of one catalog row (the flattened metric columns, NaN dropped)."""
    out = {}
    for key, value in row.items():
        if key in METRIC_KEYS or _PER_JOINT.match(str(key)):
            if value is not None and not (isinstance(value, float) and math.isnan(value)):
                out[key] = float(value)
    return out


def select_runs(cat, names=None, scenarios=None, controllers=None, sweeps=None):
    """Catalog rows matching every filter given (``names`` are shell patterns)."""
    if not len(cat):
        return cat
    import numpy as np

    mask = np.ones(len(cat), dtype=bool)
    names, scenarios, controllers, sweeps = map(_split, (names, scenarios, controllers, sweeps))
    if names:
        mask &= cat["name"].astype(str).map(
            lambda n: any(fnmatch.fnmatchcase(n, p) for p in names)).to_numpy(dtype=bool)
    if scenarios:
        mask &= cat["scenario"].isin(scenarios).to_numpy()
    if controllers:
        mask &= cat["controller"].isin(controllers).to_numpy()
    if sweeps:
        mask &= _sweep_col(cat).isin(sweeps).to_numpy()
    return cat[mask]


def _sweep_col(cat):
    if "sweep" not in cat.columns:
        import pandas as pd

        return pd.Series([""] * len(cat), index=cat.index)
    return cat["sweep"].fillna("").astype(str)


def _sorted(cat):
    keys = [k for k in ("scenario", "name", "controller", "created", "run_id") if k in cat]
    return cat.sort_values(keys, kind="stable") if len(cat) else cat


def runs_rows(cat, metrics: list[str], params: list[str] | None = None
              ) -> list[dict[str, Any]]:
    """One dict per catalog row: run_id, name, scenario, controller, reading,
    status, sweep, label, overrides (the --set strings, space separated), source,
    the swept ``params`` (values of the point) and the chosen metrics (stored
    values, unrounded). With ``params`` rows are ordered by their values."""
    params = list(params or [])
    rows = []
    for _, r in _sorted(cat).iterrows():
        row = {"run_id": r["run_id"], **{c: _finite(r.get(c)) for c in RUN_COLUMNS}}
        row["sweep"] = _finite(r.get("sweep")) or ""
        row.update(provenance_of_row(r))
        values = point_values(r)
        for p in params:
            row[p] = _finite(values.get(p))
        for m in metrics:
            row[m] = _finite(r.get(m)) if m in r else None
        rows.append(row)
    return order_by_params(rows, params)


# --------------------------------------------------------------- provenance
def _sort_key(v: Any):
    if v is None:
        return (2, 0.0, "")
    if isinstance(v, int | float) and not isinstance(v, bool):
        return (0, float(v), "")
    return (1, 0.0, str(v))


def order_by_params(rows: list[dict[str, Any]], params: list[str]) -> list[dict[str, Any]]:
    """Rows ordered by the swept values (numbers numerically, in sweep order),
    then controller; unchanged without params."""
    if not params:
        return rows
    return sorted(rows, key=lambda r: ([_sort_key(r.get(p)) for p in params],
                                       str(r.get("controller"))))


def _latest(rows):
    """The most recently created of several catalog rows (ties: run id)."""
    keys = [k for k in ("created", "run_id") if k in rows]
    return rows.sort_values(keys, kind="stable").iloc[-1]


def compare_rows_from_catalog(cat, store=None) -> list[dict[str, Any]]:
    """The rows of :func:`fjrun.compare.comparison_rows`, built from the catalog:
    exactly the paper experiments' runs, i.e. the runs whose id is that of a
    packaged ``paper-<scenario>-<controller>`` spec without any --set (a run of
    the same name with overrides is another experiment and is left out). Empty
    when none is stored."""
    from fjrun.compare import CONTROLLERS, SCENARIOS, build_rows, paper_run_ids

    if not len(cat):
        return []
    ok = cat[cat["status"].isin(("ok", "diverged"))]
    ids = paper_run_ids()
    entries = []
    for s in SCENARIOS:
        for c in CONTROLLERS:
            match = ok[ok["run_id"] == ids[(s, c)]]
            if not len(match):
                continue
            r = _latest(match)
            entries.append((s, c, {
                "name": r["name"], "run_id": r["run_id"], "status": r["status"],
                "path": str(store.path_for(r["run_id"])) if store is not None
                else (r.get("path") or ""), "reading": r["reading"],
                "metrics": metrics_of_row(r),
            }))
    return build_rows(entries)


# ------------------------------------------------------------------ sweeps
def summarise(cat, sweep: str | None = None, metrics=DEFAULT_METRICS):
    """Sweep summary per controller and metric (see :func:`fjrun.sweep.summarise`)."""
    from fjrun.sweep import summarise as sweep_summarise

    return sweep_summarise(cat, sweep=sweep, metrics=tuple(metrics))


def summary_rows(cat, metrics: list[str]) -> list[dict[str, Any]]:
    """Summary records (sweep, controller, metric, n, failed, mean, std, p5, p50,
    p95, worst) for every random (Monte Carlo) sweep in ``cat``, metrics in the
    order given. A grid sweep is deterministic: a distribution summary of its
    points would mean nothing, so it gets :func:`sweep_point_rows` instead."""
    import pandas as pd

    if not len(cat):
        return []
    sw = _sweep_col(cat)
    out = []
    for name in sorted(set(sw) - {""}):
        if sweep_kind(cat[sw == name]) == "grid":
            continue
        df = summarise(cat, sweep=name, metrics=metrics)
        if not isinstance(df, pd.DataFrame):
            df = pd.DataFrame(list(df))
        if not len(df):
            continue
        df = df[df["metric"].isin(metrics)].copy()
        df["_order"] = df["metric"].map({m: i for i, m in enumerate(metrics)})
        df = df.sort_values(["_order", "controller"], kind="stable").drop(columns="_order")
        for r in df.to_dict("records"):
            out.append({"sweep": name, **{k: _finite(v) for k, v in r.items() if k != "sweep"}})
    return out


def sweep_point_rows(cat, metrics: list[str]) -> tuple[list[str], list[dict[str, Any]]]:
    """Every point of the grid sweeps in ``cat``: (swept params, rows with sweep,
    label, controller, status, the swept values and the metrics), ordered by sweep,
    then the swept values."""
    if not len(cat):
        return [], []
    sw = _sweep_col(cat)
    params: list[str] = []
    rows: list[dict[str, Any]] = []
    for name in sorted(set(sw) - {""}):
        part = cat[sw == name]
        if sweep_kind(part) != "grid":
            continue
        mine = swept_params(part)
        params += [p for p in mine if p not in params]
        rows += runs_rows(part, metrics, mine)
    return params, rows


# ---------------------------------------------------------------- rendering
_PRETTY = {"itae": "ITAE", "iae": "IAE", "ise": "ISE", "max_abs_error": "max |e|",
           "max_ss_error": "max ss |e|", "rms_ss_error": "rms ss |e|",
           "peak_torque": "peak |tau|", "label": "name"}


def _pretty(col: str) -> str:
    m = re.match(r"^(.*)_(\d+)$", col)
    if col not in _PRETTY and m and m.group(1) in _PRETTY:
        return f"{_PRETTY[m.group(1)]} ({m.group(2)})"
    return _PRETTY.get(col, col)


def _emit_text(fmt: str, title: str, text: str, first: bool) -> None:
    if not first:
        print()
    if fmt == "markdown":
        print(f"### {title}\n")
    elif fmt == "latex":
        print(f"% {title}")
    print(text)


def _warn_margins(sel) -> None:
    """One stderr line per listed run whose surrogate adaptation loop failed its stability
    condition along the run (catalog column adapt_margin_min, fjrun.stability)."""
    import sys

    from fjrun.stability import warning_of

    cols = [c for c in sel.columns if str(c).startswith("adapt_margin_min")]
    if not cols:
        return
    for _, row in sel.iterrows():
        metrics = {c: row[c] for c in cols if row[c] == row[c]}  # NaN: not a proposed run
        msg = warning_of(metrics)
        if msg is not None:
            print(f"warning: run {row['run_id']} ({row.get('label') or row['name']}): {msg}",
                  file=sys.stderr)


def _wanted(fmt: str, table: str, have_runs: bool, have_sweeps: bool) -> set[str]:
    """The tables a report prints: the one asked for, or all; csv, one table only; the
    runs table left out of 'all' when no single run is listed."""
    want = {"runs", "compare", "sweep"} if table == "all" else {table}
    if fmt == "csv" and table == "all":
        want = {"runs"}
    if fmt != "json" and "runs" in want and not have_runs and table == "all":
        want.discard("runs")
        if fmt == "csv":
            want = {"sweep"} if have_sweeps else {"compare"}
    return want


def _print_tables(console, sections, run_cols, split: bool, sw, compared: bool) -> None:
    """The report's rich tables: short headers, the run id only where names repeat,
    numbers wrapped rather than cut, then the notes on sweeps and readings."""
    from fjrun.tables import format_table

    if console is None:
        from rich.console import Console

        console = Console()
    for title, cols, rows in sections:
        if cols is run_cols:  # the terminal table: short headers, no run id
            # ... unless names repeat: then the id tells the rows apart
            keys = [(r["name"], r.get("label"), r["overrides"]) for r in rows]
            hide = {"run_id"} if len(set(keys)) == len(keys) else set()
            if split:
                hide.add("name")  # the label is the point's name
            cols = [_pretty(c) for c in cols if c not in hide]
            rows = [{_pretty(k): v for k, v in r.items()} for r in rows]
        tbl = format_table(cols, rows, "table", title=title)
        for col in tbl.columns:  # wrap rather than cut numbers on narrow terminals
            col.overflow = "fold"
            if str(col.header) == "name":  # a point's label reads in one piece
                col.no_wrap = True
        console.print(tbl)
    n_sweeps = sw[sw != ""].nunique()
    if n_sweeps and not split:
        console.print(f"{int((sw != '').sum())} sweep point(s) in {n_sweeps} sweep(s) "
                      "are summarised, not listed (--sweep NAME lists them)")
    if compared:
        console.print("reading: 'surrogate' = velocity-free (implementable); 'true' "
                      "uses simulator velocities (not implementable on hardware)")


def _sections(want, root, runs, comp, grid, summ, split: bool) -> list[tuple]:
    """(title, columns, rows) of each text table asked for and not empty."""
    from fjrun.tables import COMPARE_COLUMNS, compare_flat

    sections = []
    if "runs" in want:
        sections.append((f"Runs in {root}", *runs))
    if "compare" in want and comp:
        sections.append(("Jia (2023): proposed vs standard DSC (paper values beside)",
                         COMPARE_COLUMNS, compare_flat(comp)))
    if "sweep" in want and grid[1] and not (split and "runs" in want):
        sections.append(("Grid sweep points (swept values, ordered by them)", *grid))
    if "sweep" in want and summ:
        sections.append(("Sweep summary (per sweep, controller and metric)",
                         ["sweep", "controller", "metric", "n", "failed", "diverged",
                          *SUMMARY_STATS], summ))
    return sections


def _check_figure_options(width, dpi: int) -> None:
    """SpecError naming --figure-width or --dpi when either is not usable."""
    from fjrun.figures import parse_width

    parse_width(width)
    if dpi < 10 or dpi > 2400:
        raise SpecError(f"--dpi: {dpi} is outside 10..2400")


def _write_report_figures(store, sel, figures, figure_format, width, dpi, where) -> None:
    """The report's figures into the folder ``figures``, and the list of files written."""
    from fjrun.figures import write_figures

    written = write_figures(store, sel, Path(figures), figure_format, width=width, dpi=dpi)
    print(f"wrote {len(written)} figure(s) to {figures}:", file=where)
    for p in written:
        print(f"  {p}", file=where)


def report(
    store_path=None,
    *,
    fmt: str = "table",
    table: str = "all",
    figures: str | Path | None = None,
    figure_format: str = "png",
    names=None,
    scenarios=None,
    controllers=None,
    sweeps=None,
    metrics=None,
    console=None,
    figure_width: str | float = "double",
    dpi: int = 300,
) -> int:
    """Print the report; write figures when ``figures`` is a folder. Returns 0."""
    from fjrun.store import Store
    from fjrun.tables import compare_flat, format_table

    _check_choice("--format", fmt, FORMATS)
    _check_choice("--table", table, TABLES)
    _check_choice("--figure-format", figure_format, FIGURE_FORMATS)
    chosen = parse_metrics(metrics)
    store = Store(store_path, create=False)
    cat = store.catalog()
    if not len(cat):
        print(f"store {store.root} is empty: no runs")
        return 0
    sel = select_runs(cat, names, scenarios, controllers, sweeps)
    sel = store.drop_damaged(sel)  # one warning line on stderr per damaged run file
    _warn_margins(sel)
    if not len(sel):
        print(f"store {store.root}: no runs match the filters ({len(cat)} run(s) stored)")
        return 0

    sw = _sweep_col(sel)
    single = sel[sw == ""]
    # sweep points are listed one by one only when their sweep is asked for by name
    listed = sel if _split(sweeps) else single
    params = swept_params(listed) if _split(sweeps) else []
    run_rows = runs_rows(listed, chosen, params)
    comp = compare_rows_from_catalog(single, store)
    summ = summary_rows(sel, chosen)
    grid_params, grid_rows = sweep_point_rows(sel, chosen)
    if figures is not None:
        _check_figure_options(figure_width, dpi)  # bad input refused before any output

    want = _wanted(fmt, table, bool(run_rows), bool(summ or grid_rows))
    run_cols = ["run_id", *RUN_COLUMNS, *(["sweep", "label"] if _split(sweeps) else []),
                *(["overrides"] if any(r["overrides"] for r in run_rows) else []),
                *params, *chosen]
    grid_cols = ["sweep", "label", "controller", "status", *grid_params, *chosen]

    if fmt == "json":
        out: dict[str, Any] = {"store": str(store.root)}
        if "runs" in want:
            out["runs"] = run_rows
        if "compare" in want and comp:
            out["compare"] = [{k: _finite(v) for k, v in r.items()} for r in compare_flat(comp)]
        if "sweep" in want and summ:
            out["sweep_summary"] = summ
        if "sweep" in want and grid_rows:
            out["sweep_points"] = grid_rows
        print(json.dumps(out, indent=2))
    else:
        sections = _sections(want, store.root, (run_cols, run_rows), comp,
                             (grid_cols, grid_rows), summ, bool(_split(sweeps)))
        if not sections:
            print(f"no {table} table in {store.root} for these filters", file=sys.stderr)
        if fmt == "table":
            _print_tables(console, sections, run_cols, bool(_split(sweeps)), sw, bool(comp))
        else:
            for i, (title, cols, rows) in enumerate(sections):
                _emit_text(fmt, title, format_table(cols, rows, fmt, title=title), i == 0)

    if figures is not None:
        _write_report_figures(store, sel, figures, figure_format, figure_width, dpi,
                              sys.stdout if fmt == "table" else sys.stderr)
    return 0
