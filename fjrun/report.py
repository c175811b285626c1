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
RUN_COLUMNS = ["name", "scenario", "controller", "reading", "status"]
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


def runs_rows(cat, metrics: list[str]) -> list[dict[str, Any]]:
    """One dict per catalog row: run_id, name, scenario, controller, reading,
    status, sweep, the chosen metrics (stored values, unrounded)."""
    rows = []
    for _, r in _sorted(cat).iterrows():
        row = {"run_id": r["run_id"], **{c: _finite(r.get(c)) for c in RUN_COLUMNS}}
        row["sweep"] = _finite(r.get("sweep")) or ""
        for m in metrics:
            row[m] = _finite(r.get(m)) if m in r else None
        rows.append(row)
    return rows


def _latest(rows):
    """The most recently created of several catalog rows (ties: run id)."""
    keys = [k for k in ("created", "run_id") if k in rows]
    return rows.sort_values(keys, kind="stable").iloc[-1]


def compare_rows_from_catalog(cat, store=None) -> list[dict[str, Any]]:
    """The rows of :func:`fjrun.compare.comparison_rows`, built from the catalog:
    runs named ``paper-<scenario>-<controller>`` (status ok; the latest when a
    name occurs more than once). Empty when none is stored."""
    from fjrun.compare import CONTROLLERS, SCENARIOS, build_rows

    if not len(cat):
        return []
    ok = cat[cat["status"].isin(("ok", "diverged"))]
    entries = []
    for s in SCENARIOS:
        for c in CONTROLLERS:
            match = ok[ok["name"] == f"paper-{s}-{c}"]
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
    p95, worst) for every sweep in ``cat``, metrics in the order given."""
    import pandas as pd

    if not len(cat):
        return []
    sw = _sweep_col(cat)
    out = []
    for name in sorted(set(sw) - {""}):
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


# ---------------------------------------------------------------- rendering
_PRETTY = {"itae": "ITAE", "iae": "IAE", "ise": "ISE", "max_abs_error": "max |e|",
           "max_ss_error": "max ss |e|", "rms_ss_error": "rms ss |e|",
           "peak_torque": "peak |tau|"}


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
) -> int:
    """Print the report; write figures when ``figures`` is a folder. Returns 0."""
    from fjrun.store import Store
    from fjrun.tables import COMPARE_COLUMNS, compare_flat, format_table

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
    if not len(sel):
        print(f"store {store.root}: no runs match the filters ({len(cat)} run(s) stored)")
        return 0

    sw = _sweep_col(sel)
    single = sel[sw == ""]
    # sweep points are listed one by one only when their sweep is asked for by name
    listed = sel if _split(sweeps) else single
    run_rows = runs_rows(listed, chosen)
    comp = compare_rows_from_catalog(single, store)
    summ = summary_rows(sel, chosen)

    want = {"runs", "compare", "sweep"} if table == "all" else {table}
    if fmt == "csv" and table == "all":
        want = {"runs"}
    if fmt != "json" and "runs" in want and not run_rows and table == "all":
        want.discard("runs")
        if fmt == "csv":
            want = {"sweep"} if summ else {"compare"}
    run_cols = ["run_id", *RUN_COLUMNS, *(["sweep"] if _split(sweeps) else []), *chosen]
    n_sweeps = sw[sw != ""].nunique()

    if fmt == "json":
        out: dict[str, Any] = {"store": str(store.root)}
        if "runs" in want:
            out["runs"] = run_rows
        if "compare" in want and comp:
            out["compare"] = [{k: _finite(v) for k, v in r.items()} for r in compare_flat(comp)]
        if "sweep" in want and summ:
            out["sweep_summary"] = summ
        print(json.dumps(out, indent=2))
    else:
        sections = []
        if "runs" in want:
            sections.append((f"Runs in {store.root}", run_cols, run_rows))
        if "compare" in want and comp:
            sections.append(("Jia (2023): proposed vs standard DSC (paper values beside)",
                             COMPARE_COLUMNS, compare_flat(comp)))
        if "sweep" in want and summ:
            sections.append(("Sweep summary (per sweep, controller and metric)",
                             ["sweep", "controller", "metric", "n", "failed", "diverged",
                              *SUMMARY_STATS],
                             summ))
        if not sections:
            print(f"no {table} table in {store.root} for these filters", file=sys.stderr)
        if fmt == "table":
            if console is None:
                from rich.console import Console

                console = Console()
            for title, cols, rows in sections:
                if cols is run_cols:  # the terminal table: short headers, no run id
                    cols = [_pretty(c) for c in cols if c != "run_id"]
                    rows = [{_pretty(k): v for k, v in r.items()} for r in rows]
                tbl = format_table(cols, rows, "table", title=title)
                for col in tbl.columns:  # wrap rather than cut numbers on narrow terminals
                    col.overflow = "fold"
                console.print(tbl)
            if n_sweeps and not _split(sweeps):
                console.print(f"{int((sw != '').sum())} sweep point(s) in {n_sweeps} sweep(s) "
                              "are summarised, not listed (--sweep NAME lists them)")
            if comp:
                console.print("reading: 'surrogate' = velocity-free (implementable); 'true' "
                              "uses simulator velocities (not implementable on hardware)")
        else:
            for i, (title, cols, rows) in enumerate(sections):
                _emit_text(fmt, title, format_table(cols, rows, fmt, title=title), i == 0)

    if figures is not None:
        from fjrun.figures import write_figures

        written = write_figures(store, sel, Path(figures), figure_format)
        where = sys.stdout if fmt == "table" else sys.stderr
        print(f"wrote {len(written)} figure(s) to {figures}:", file=where)
        for p in written:
            print(f"  {p}", file=where)
    return 0
