"""Tables in every format: rich on a terminal, markdown, csv, latex, json as text."""

from __future__ import annotations

import json
import math
from typing import Any

__all__ = ["runs_table", "render_compare", "format_table", "FORMATS"]

FORMATS = ("table", "markdown", "csv", "latex", "json")
TEXT_COLUMNS = ("name", "scenario", "controller", "reading", "status", "run_id", "label",
                "overrides", "source", "sweep", "metric")

# LaTeX headers: readable, with units (ITAE = int t|e| dt is in rad s^2)
LATEX_HEADERS = {
    "name": "run", "label": "run", "scenario": "scenario", "controller": "controller",
    "reading": "reading", "status": "status", "sweep": "sweep", "overrides": "overrides",
    "metric": "metric", "n": "$n$", "failed": "failed",
    "itae": r"ITAE [rad\,s$^2$]", "paper_itae": r"ITAE, paper [rad\,s$^2$]",
    "iae": r"IAE [rad\,s]", "ise": r"ISE [rad$^2$\,s]",
    "max_abs_error": r"max $|e|$ [rad]", "max_ss_error": r"max ss $|e|$ [rad]",
    "paper_max_ss_error": r"max ss $|e|$, paper [rad]", "rms_ss_error": r"rms ss $e$ [rad]",
    "peak_torque": r"peak $|\tau|$ [N\,m]", "itae_ratio_dsc_over_this": "ITAE DSC / this",
    "mean": "mean", "std": "std", "p5": "p5", "p50": "median", "p95": "p95", "worst": "worst",
}
LATEX_HIDDEN = ("run_id", "path")  # machine columns: kept out of a paper's table


def latex_escape(s: str) -> str:
    out = []
    for ch in str(s):
        out.append({"\\": r"\textbackslash{}", "_": r"\_", "%": r"\%", "&": r"\&",
                    "#": r"\#", "$": r"\$", "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}",
                    "^": r"\textasciicircum{}"}.get(ch, ch))
    return "".join(out)


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def latex_table(columns: list[str], rows: list[dict[str, Any]]) -> str:
    """A booktabs tabular (\\usepackage{booktabs}): readable headers with units,
    numbers right-aligned, no run id column."""
    cols = [c for c in columns if c not in LATEX_HIDDEN]
    numeric = {c: any(_is_number(r.get(c)) for r in rows)
               and all(r.get(c) is None or _is_number(r.get(c)) for r in rows) for c in cols}
    align = "".join("r" if numeric[c] else "l" for c in cols)
    head = [LATEX_HEADERS.get(c, latex_escape(c)) for c in cols]
    lines = [r"\begin{tabular}{" + align + "}", r"\toprule", " & ".join(head) + r" \\",
             r"\midrule"]
    lines += [" & ".join(latex_escape(_num(r.get(c))) for c in cols) + r" \\" for r in rows]
    lines += [r"\bottomrule", r"\end{tabular}"]
    return "\n".join(lines)



def _num(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        if math.isnan(v):
            return ""
        return f"{v:.4g}"
    return str(v)


def format_table(columns: list[str], rows: list[dict[str, Any]], fmt: str, title: str = "",
                 labels: dict[str, str] | None = None):
    """A rich Table for ``table`` (headers from ``labels``), else text for
    markdown/csv/latex/json (headers are the column keys, for machines)."""
    if fmt == "table":
        from rich import box
        from rich.markup import escape
        from rich.table import Table

        # escaped: a point label such as "run[kp=25]" is text, not rich markup
        t = Table(title=escape(title) if title else None, box=box.SIMPLE_HEAD)
        for c in columns:
            justify = "left" if c in TEXT_COLUMNS else "right"
            t.add_column(escape((labels or {}).get(c, c)), overflow="fold", justify=justify)
        for r in rows:
            t.add_row(*(escape(_num(r.get(c))) for c in columns))
        return t
    if fmt == "json":
        return json.dumps(rows, indent=2)
    if fmt == "csv":
        import csv
        import io

        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(columns)
        for r in rows:
            w.writerow([("" if r.get(c) is None else r.get(c)) for c in columns])
        return buf.getvalue().rstrip("\n")
    if fmt == "markdown":
        lines = ["| " + " | ".join(columns) + " |", "|" + "|".join("---" for _ in columns) + "|"]
        lines += ["| " + " | ".join(_num(r.get(c)) for c in columns) + " |" for r in rows]
        return "\n".join(lines)
    if fmt == "latex":
        return latex_table(columns, rows)
    raise ValueError(f"unknown format {fmt!r}")


def runs_table(runs: list[dict[str, Any]], wall: list[float]):
    rows = []
    for r, w in zip(runs, wall, strict=True):
        m = r.get("metrics", {})
        rows.append({
            "name": r["name"], "scenario": r["scenario"], "controller": r["controller"],
            "status": r["status"], "ITAE": m.get("itae"), "IAE": m.get("iae"),
            "max |e|": m.get("max_abs_error"), "max ss |e|": m.get("max_ss_error"),
            "peak |tau|": m.get("peak_torque"), "wall [s]": w,
        })
    cols = ["name", "scenario", "controller", "status", "ITAE", "IAE", "max |e|",
            "max ss |e|", "peak |tau|", "wall [s]"]
    return format_table(cols, rows, "table", title="fjrun simulate")


# the ratio sits beside the ITAE it divides: DSC's ITAE over this row's
COMPARE_COLUMNS = ["scenario", "controller", "reading", "status", "itae", "paper_itae",
                   "itae_ratio_dsc_over_this", "max_abs_error", "max_ss_error",
                   "paper_max_ss_error", "peak_torque"]


COMPARE_LABELS = {
    "scenario": "scenario", "controller": "ctrl", "reading": "reading", "status": "run",
    "itae": "ITAE", "paper_itae": "paper", "max_abs_error": "max|e|",
    "max_ss_error": "ss|e|", "paper_max_ss_error": "paper", "peak_torque": "peak|τ|",
    "itae_ratio_dsc_over_this": "ITAE DSC/this",
}


def compare_flat(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    flat = []
    for r in rows:
        m = r["metrics"]
        flat.append({
            "scenario": r["scenario"], "controller": r["controller"], "reading": r["reading"],
            "status": r["status"], "run_id": r["run_id"],
            "itae": m["itae"], "paper_itae": r["paper"].get("itae"),
            "max_abs_error": m["max_abs_error"], "max_ss_error": m["max_ss_error"],
            "paper_max_ss_error": r["paper"].get("max_ss_error"),
            "peak_torque": m["peak_torque"],
            "itae_ratio_dsc_over_this": r["itae_ratio_dsc_over_this"],
            "overrides": " ".join(r.get("overrides") or []),
        })
    return flat


PAPER_TITLE = "Jia (2023): proposed vs standard DSC (paper values beside)"


def compare_title(rows: list[dict[str, Any]], benchmark: str = "paper") -> str:
    """The comparison's title: "paper values beside" only where there are some (the
    paper's own runs on the paper's benchmark)."""
    sets = sorted({o for r in rows for o in (r.get("overrides") or [])})
    if sets and benchmark == "paper":
        return ("NOT the paper's experiments (--set " + ", ".join(sets)
                + "): paper values left out")
    if sets:
        return f"{benchmark}: proposed vs standard DSC (--set {', '.join(sets)})"
    if any(r.get("paper") for r in rows):
        return PAPER_TITLE
    return f"{benchmark}: proposed vs standard DSC (the paper reports no values for it)"


def render_compare(rows: list[dict[str, Any]], fmt: str, console,
                   benchmark: str = "paper") -> None:
    if fmt not in FORMATS:
        from fjrun.errors import SpecError

        raise SpecError(f"--format: {fmt!r} is not one of {', '.join(FORMATS)}")
    if fmt == "json":
        print(json.dumps({"runs": rows}, indent=2))
        return
    cols = COMPARE_COLUMNS
    if not any(r.get("paper") for r in rows):  # no paper value to put beside
        cols = [c for c in cols if not c.startswith("paper_")]
    if any(r.get("overrides") for r in rows):
        cols = cols + ["overrides"]
    out = format_table(cols, compare_flat(rows), fmt, title=compare_title(rows, benchmark),
                       labels=COMPARE_LABELS)
    if fmt == "table":
        console.print(out)
        console.print("reading: 'surrogate' = velocity-free (implementable); 'true' uses "
                      "simulator velocities (not implementable on hardware)")
    else:
        print(out)
