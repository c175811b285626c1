"""Figures from the store (matplotlib, Agg): the paper's figures and sweep plots.

Per scenario (one file per figure, e.g. ``tracking_error_nominal.png``):

* ``link_position_<s>``   link position against the reference (paper figs. 2, 5)
* ``tracking_error_<s>``  e = q_l - q_ld (figs. 3, 6)
* ``link_velocity_observer_error_<s>``  dq_l - dq_l_hat, proposed only (figs. 4, 7)
* ``motor_velocity_observer_error_<s>`` dq_r - dq_r_hat, proposed only
* ``control_torque_<s>``  tau in two panels: the start-up at full scale on a
  symlog axis (the proposed controller starts with a peak of about 4e4 N m)
  and the whole run with the axis clipped to the range reached after 1 s.

The error figures get a second panel zoomed on the steady-state window when
the start-up transient dwarfs the steady behaviour.

Per sweep: ``error_envelope_<sweep>`` (5-95 % band and median of |e| over
time across the sweep's runs, per controller) and ``itae_histogram_<sweep>``.

matplotlib is imported inside the functions only; figures are drawn on
:class:`matplotlib.figure.Figure` objects with the Agg canvas (no pyplot, no
global backend state).
"""

from __future__ import annotations

import re
from pathlib import Path

from fjrun.blocks.registry import controller_hook, figure_order

__all__ = ["write_figures", "scenario_figures", "sweep_figures", "parameter_figures",
           "parse_width", "WIDTHS"]

# column widths [in]: a journal's single column and full page width (IEEE: 3.5, 7.16)
WIDTHS = {"single": 3.5, "double": 7.16}
_FIG = {"width": WIDTHS["double"], "dpi": 300}  # set by write_figures for one call


def parse_width(value) -> float:
    """``--figure-width``: single, double or a width in inches (1 to 20)."""
    from fjrun.errors import SpecError

    if isinstance(value, str) and value in WIDTHS:
        return WIDTHS[value]
    try:
        w = float(value)
    except (TypeError, ValueError):
        raise SpecError(f"--figure-width: {value!r} is not single, double or a width in "
                        "inches") from None
    if not 1.0 <= w <= 20.0:
        raise SpecError(f"--figure-width: {w:g} in is outside 1..20 in")
    return w

def _from_registry(attr: str) -> dict:
    """Per controller kind, the module attribute ``attr`` where its block states one."""
    from fjrun.blocks.registry import CONTROLLERS

    return {k: getattr(m, attr) for _, k, m in CONTROLLERS.modules() if hasattr(m, attr)}


STYLE = _from_registry("STYLE")  # color, line style and legend label per controller kind
OTHER_COLORS = ("#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf")
ZOOM_RATIO = 5.0  # a zoom panel is added when the start-up peak exceeds the later range this much


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", str(name)).strip("_") or "unnamed"


def _rc():
    return {
        "font.size": 9, "axes.titlesize": 10, "axes.labelsize": 9, "legend.fontsize": 8,
        "xtick.labelsize": 8, "ytick.labelsize": 8, "axes.grid": True, "grid.alpha": 0.3,
        "grid.linewidth": 0.6, "lines.linewidth": 1.2, "axes.spines.top": False,
        "axes.spines.right": False, "savefig.dpi": 150, "figure.dpi": 100,
        "svg.fonttype": "none", "pdf.fonttype": 42,
    }


def _new_figure(nrows: int = 1, height: float = 2.9, ratios=None):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    width = _FIG["width"]
    scale = min(1.0, max(0.75, width / 6.4))  # panels a little lower in a narrow column
    fig = Figure(figsize=(width, scale * height * nrows + 0.9), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, 1, squeeze=False,
                        gridspec_kw={"height_ratios": ratios} if ratios else None)[:, 0]
    return fig, list(axes)


def _save(fig, path: Path, fmt: str) -> Path:
    path = path.parent / f"{path.name}.{fmt}"  # (a name may hold dots: controller.kp)
    if fmt == "png":
        # line art on white: a 256-colour palette is visually lossless and about
        # 2.5 x smaller than RGBA (figures go into READMEs and theses)
        import io

        from PIL import Image

        buf = io.BytesIO()
        dpi = _FIG["dpi"]
        fig.savefig(buf, format="png", metadata={"Software": None}, dpi=dpi)
        buf.seek(0)
        with Image.open(buf) as im:  # dpi= writes the pHYs chunk: the size prints as set
            im.convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT) \
                .save(path, format="png", optimize=True, dpi=(dpi, dpi))
        return path
    meta = {"Creator": None, "Producer": None} if fmt == "pdf" else {"Date": None}
    fig.savefig(path, format=fmt, metadata=meta, dpi=_FIG["dpi"])
    return path


def _n_joints(table) -> int:
    return sum(1 for c in table.columns if c.startswith("e_") and c[2:].isdigit())


def _pick_runs(cat):
    """One row per run name (the latest when a name was run more than once),
    status ok, proposed first then dsc then others, then by name."""
    if not len(cat):
        return []
    ok = cat[cat["status"].isin(("ok", "diverged"))]
    keys = [k for k in ("created", "run_id") if k in ok]
    # one per name and --set: runs of the same name with other overrides are told apart
    dedup = ["name", "overrides"] if "overrides" in ok else ["name"]
    ok = ok.assign(overrides=ok["overrides"].fillna("")) if "overrides" in ok else ok
    ok = ok.sort_values(keys, kind="stable").drop_duplicates(dedup, keep="last")
    rows = [r for _, r in ok.iterrows()]
    return sorted(rows, key=lambda r: (figure_order(r["controller"]), str(r["name"])))


def _overrides_text(r) -> str:
    from fjrun.rows import overrides_of_row

    sets = overrides_of_row(r)
    return f"; --set {' '.join(sets)}" if sets else ""


def _legend_label(kind, reading) -> str | None:
    """The kind's own legend label of a run with this reading (its module's
    legend_label hook), None where it states none."""
    fn = controller_hook(kind, "legend_label")
    return fn(reading) if fn is not None else None


def _labels(rows):
    """Legend label and style per run: by controller when each controller has one
    run in the scenario, otherwise by run name."""
    counts: dict[str, int] = {}
    for r in rows:
        counts[r["controller"]] = counts.get(r["controller"], 0) + 1
    out = []
    extra = iter(OTHER_COLORS * 10)
    for r in rows:
        base = STYLE.get(r["controller"], {"color": next(extra), "ls": "-",
                                          "label": str(r["controller"])})
        style = dict(base)
        if counts[r["controller"]] > 1 or r["controller"] not in STYLE:
            label = r.get("label") if isinstance(r.get("label"), str) and r.get("label") \
                else r["name"]
            sets = _overrides_text(r)
            style["label"] = f"{label} ({r['controller']}, {r['reading']}{sets})"
            if counts[r["controller"]] > 1:
                style["color"] = next(extra)
        elif (legend := _legend_label(r["controller"], r.get("reading"))) is not None:
            style["label"] = legend  # the kind's own label of a reading not its default
        sets = _overrides_text(r)
        if sets and sets not in style["label"]:  # an overridden run says what was overridden
            style["label"] = f"{style['label']} ({sets.removeprefix('; ')})"
        out.append(style)
    return out


def _plot(ax, series, lw=1.2):
    for t, y, st in series:
        ax.plot(t, y, color=st["color"], ls=st["ls"], label=st["label"], lw=lw)


def _legend_and_title(fig, axes, title: str, ncol: int | None = None):
    handles, labels = [], []
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in labels and not lab.startswith("_"):
                handles.append(h)
                labels.append(lab)
    del title  # no title inside a figure: a paper's caption says what it shows
    if ncol and ncol > 1:  # one legend column per group ('group: what'), groups in order
        groups = list(dict.fromkeys(lab.split(":")[0] for lab in labels))
        pairs = sorted(zip(handles, labels, strict=True),
                       key=lambda hl: groups.index(hl[1].split(":")[0]))
        handles, labels = [h for h, _ in pairs], [lab for _, lab in pairs]
    if handles:
        # three columns of long labels (e.g. six controllers) would not fit the width
        wide = max(len(lab) for lab in labels) > 30
        fig.legend(handles, labels, loc="outside lower center",
                   ncol=ncol or min(2 if wide else 3, len(handles)), frameon=False)


def _panel_title(ax, text: str):
    ax.set_title(text, loc="left", fontsize=8.5, color="0.25")


def _max_abs(series, t_from: float = -1.0) -> float:
    import numpy as np

    vals = [np.abs(y[t >= t_from]) for t, y, _ in series]
    return max((float(v.max()) for v in vals if len(v)), default=0.0)


def _steady_limits(series, t_from: float, pad: float = 0.1):
    import numpy as np

    lo = min(float(np.min(y[t >= t_from])) for t, y, _ in series)
    hi = max(float(np.max(y[t >= t_from])) for t, y, _ in series)
    span = hi - lo or max(abs(hi), 1.0)
    return lo - pad * span, hi + pad * span


def _signal_figure(per_joint, title: str, ylabel: str, unit: str, t_ss: float,
                   zero_line: bool = True, reference=None):
    """One or two panels per joint: the whole run, plus a zoom on the
    steady-state window t >= t_ss when the start-up transient dominates."""
    zoom = [(_max_abs(s, t_ss) > 0 and _max_abs(s) > ZOOM_RATIO * _max_abs(s, t_ss))
            for s in per_joint]
    nrows = sum(2 if z else 1 for z in zoom)
    fig, axes = _new_figure(nrows, height=2.15 if nrows > 1 else 3.0)
    k = 0
    n = len(per_joint)
    for j, (series, z) in enumerate(zip(per_joint, zoom, strict=True), start=1):
        lab = ylabel if n == 1 else f"joint {j}: {ylabel}"
        ax = axes[k]
        if reference is not None:
            t, y = reference[j - 1]
            ax.plot(t, y, color="k", ls=":", lw=1.6, label="reference $q_{ld}$", zorder=3)
        _plot(ax, series)
        if zero_line:
            ax.axhline(0.0, color="k", lw=0.6, alpha=0.5, zorder=0)
        ax.set_ylabel(lab)
        ax.margins(x=0)
        if _max_abs(series) == 0.0:
            ax.set_ylim(-1, 1)
            ax.text(0.5, 0.62, f"identically zero over the whole run (max |.| = 0 {unit})",
                    transform=ax.transAxes, ha="center", va="center", fontsize=8.5,
                    color="0.25", bbox={"fc": "white", "ec": "0.8", "boxstyle": "round"})
        if z:
            _panel_title(ax, "(a) whole run")
            ax2 = axes[k + 1]
            ss = [(t[t >= t_ss], y[t >= t_ss], st) for t, y, st in series]
            _plot(ax2, ss)
            if zero_line:
                ax2.axhline(0.0, color="k", lw=0.6, alpha=0.5, zorder=0)
            ax2.set_ylabel(lab)
            ax2.margins(x=0)
            _panel_title(ax2, f"(b) steady state, $t \\geq {t_ss:g}$ s (zoom)")
            ax2.ticklabel_format(axis="y", style="sci", scilimits=(-2, 3))
            k += 2
        else:
            k += 1
        for a in axes[:k]:
            a.set_xlabel("time $t$ [s]")
    _legend_and_title(fig, axes, title)
    return fig


def _torque_figure(per_joint, title: str, t_from: float = 1.0, t_start: float = 0.25):
    """Per joint: (a) the start-up on a symlog axis (full peak), (b) the whole
    run with the axis clipped to the range reached after ``t_from``."""
    import numpy as np

    n = len(per_joint)
    fig, axes = _new_figure(2 * n, height=2.15, ratios=[1, 1.3] * n)
    for j, series in enumerate(per_joint, start=1):
        lab = r"torque $\tau$ [N m]" if n == 1 else f"joint {j}: $\\tau$ [N m]"
        a, b = axes[2 * (j - 1)], axes[2 * (j - 1) + 1]
        peak = _max_abs(series)
        later = _max_abs(series, t_from)
        start = [(t[t <= t_start] * 1e3, y[t <= t_start], st) for t, y, st in series]
        _plot(a, start, lw=1.1)
        lin = max(10 ** np.floor(np.log10(max(later, 1e-9))), 1e-9)
        a.set_yscale("symlog", linthresh=lin, linscale=0.6)
        a.axhline(0.0, color="k", lw=0.6, alpha=0.5, zorder=0)
        a.set_xlim(0, t_start * 1e3)
        a.set_xlabel("time $t$ [ms]")
        a.set_ylabel(lab)
        _panel_title(a, f"(a) start-up, full scale (symlog; peak |τ| = {peak:.3g} N m)")
        _plot(b, series, lw=1.0)
        b.axhline(0.0, color="k", lw=0.6, alpha=0.5, zorder=0)
        b.margins(x=0)
        b.set_xlabel("time $t$ [s]")
        b.set_ylabel(lab)
        if peak > ZOOM_RATIO * later and later > 0:
            b.set_ylim(*_steady_limits(series, t_from))
            _panel_title(b, f"(b) whole run, axis clipped to the range after {t_from:g} s")
        else:
            _panel_title(b, "(b) whole run")
    _legend_and_title(fig, axes, title)
    return fig


def _t_ss(store, rows) -> float:
    """The steady-state window start of the first run (spec metrics)."""
    try:
        spec = store.read_meta(rows[0]["run_id"])["spec"]
        ss = spec.get("metrics", {}).get("steady_state_from")
        return float(ss) if ss is not None else float(spec["sim"]["t_end"]) / 2
    except Exception:  # noqa: BLE001 - fall back on half the run
        return float("nan")


def _own_figures(rows) -> list[tuple[str, str, str, str]]:
    """(column, file name, title, y label) of the figures the listed runs' controller
    kinds draw of their own signals (each module's FIGURES), in figure order."""
    kinds = sorted({r["controller"] for r in rows}, key=lambda c: (figure_order(c), str(c)))
    out, seen = [], set()
    for kind in kinds:
        for sig, fname, title, ylab in controller_hook(kind, "FIGURES", ()):
            if fname not in seen:
                seen.add(fname)
                out.append((f"{kind}.{sig}", fname, title, ylab))
    return out


def scenario_figures(store, rows, scenario: str, outdir: Path, fmt: str) -> list[Path]:
    """The five per-scenario figures for the given catalog rows (one scenario)."""
    import matplotlib
    import numpy as np

    if not rows:
        return []
    tables = [store.read_table(r["run_id"]) for r in rows]
    styles = _labels(rows)
    n = max(_n_joints(tb) for tb in tables)
    t_ss = _t_ss(store, rows)
    if not np.isfinite(t_ss):
        t_ss = float(tables[0]["t"].iloc[-1]) / 2
    s_name = _safe(scenario)
    where = f"{scenario} scenario"

    def series(col, j):
        return [(tb["t"].to_numpy(float), tb[f"{col}_{j}"].to_numpy(float), st)
                for tb, st in zip(tables, styles, strict=True) if f"{col}_{j}" in tb]

    written = []
    with matplotlib.rc_context(_rc()):
        ref = [(tables[0]["t"].to_numpy(float), tables[0][f"q_ref_{j}"].to_numpy(float))
               for j in range(1, n + 1)]
        fig = _signal_figure([series("q_link", j) for j in range(1, n + 1)],
                             f"Link position against the reference, {where}",
                             "link position $q_l$ [rad]", "rad", np.inf, zero_line=False,
                             reference=ref)
        written.append(_save(fig, outdir / f"link_position_{s_name}", fmt))

        fig = _signal_figure([series("e", j) for j in range(1, n + 1)],
                             f"Tracking error, {where}", "$e = q_l - q_{ld}$ [rad]", "rad", t_ss)
        written.append(_save(fig, outdir / f"tracking_error_{s_name}", fmt))

        for col, fname, title, ylab in _own_figures(rows):
            per_joint = [series(col, j) for j in range(1, n + 1)]
            if not any(per_joint):  # no listed run has the signal
                continue
            fig = _signal_figure(per_joint, f"{title}, {where}", ylab, "rad/s", t_ss)
            written.append(_save(fig, outdir / f"{fname}_{s_name}", fmt))

        fig = _torque_figure([series("tau", j) for j in range(1, n + 1)],
                             f"Control torque, {where}")
        written.append(_save(fig, outdir / f"control_torque_{s_name}", fmt))
    return written


# ------------------------------------------------------------------ sweeps
def _abs_error_matrix(store, run_ids, joint: int = 1):
    """|e_joint| of every run on a common time grid (the shortest run's grid)."""
    import numpy as np
    import pandas as pd

    series = []
    for rid in run_ids:
        try:
            tb = pd.read_parquet(store.path_for(rid), columns=["t", f"e_{joint}"])
        except Exception:  # noqa: BLE001 - a missing or unreadable file is skipped
            continue
        if len(tb) < 2:  # stored with --timeseries none: metrics only
            continue
        series.append((tb["t"].to_numpy(float), np.abs(tb[f"e_{joint}"].to_numpy(float))))
    if not series:
        return None, None
    t = min((s[0] for s in series), key=lambda a: a[-1])
    return t, np.vstack([np.interp(t, ts, es) for ts, es in series])


ENVELOPE_WINDOW = 1.0  # [s] sliding window of the peak envelope (sweep figures)
SHORT_LABEL = _from_registry("SHORT_LABEL")


def _moving_max(E, t, window: float):
    """Centred sliding maximum over ``window`` seconds along each row of E."""
    from scipy.ndimage import maximum_filter1d

    dt = float(t[1] - t[0])
    size = max(1, int(round(window / dt)) | 1)
    return maximum_filter1d(E, size=size, axis=1, mode="nearest")


def sweep_figures(store, cat, sweep: str, outdir: Path, fmt: str) -> list[Path]:
    """Error envelope and (random sweeps) ITAE histogram of one sweep, per controller."""
    import matplotlib

    from fjrun.rows import sweep_kind

    ok = cat[cat["status"].isin(("ok", "diverged"))]
    if not len(ok):
        return []
    ctrls = sorted(ok["controller"].unique(), key=lambda c: (figure_order(c), c))
    extra = iter(OTHER_COLORS)
    style = {c: {**STYLE.get(c, {"color": next(extra), "ls": "-"}),
                 "label": SHORT_LABEL.get(c, c)} for c in ctrls}
    written = []
    s_name = _safe(sweep)
    with matplotlib.rc_context(_rc()):
        path = _error_envelope(store, ok, ctrls, style, outdir / f"error_envelope_{s_name}", fmt)
        written += [path] if path is not None else []
        if sweep_kind(cat) == "random":  # a grid has no distribution to histogram
            path = _itae_histogram(ok, ctrls, style, sweep,
                                   outdir / f"itae_histogram_{s_name}", fmt)
            written += [path] if path is not None else []
    return written


def _error_envelope(store, ok, ctrls, style, path: Path, fmt: str) -> Path | None:
    """|e| across a sweep's runs (median and 5-95 % band) and its sliding-window peak."""
    import numpy as np

    fig, axes = _new_figure(2, height=2.3)
    a, b = axes
    drawn = 0
    window = None
    for c in ctrls:
        ids = ok[ok["controller"] == c]["run_id"].tolist()
        t, E = _abs_error_matrix(store, ids)
        if t is None or len(t) < 2:
            continue
        st = style[c]
        p5, p50, p95 = np.percentile(E, [5, 50, 95], axis=0)
        a.fill_between(t, p5, p95, color=st["color"], alpha=0.25, lw=0)
        a.plot(t, p50, color=st["color"], ls=st["ls"], lw=1.0,
               label=f"{st['label']} (n = {len(E)})")
        window = ENVELOPE_WINDOW if t[-1] >= 10 * ENVELOPE_WINDOW else t[-1] / 10
        M = _moving_max(E, t, window)
        q5, q50, q95 = np.percentile(M, [5, 50, 95], axis=0)
        b.fill_between(t, q5, q95, color=st["color"], alpha=0.25, lw=0)
        b.plot(t, q50, color=st["color"], ls=st["ls"], lw=1.1)
        b.plot(t, M.max(axis=0), color=st["color"], lw=0.8, ls=":")
        drawn += 1
    if not drawn:
        return None
    for ax in (a, b):
        ax.set_ylim(bottom=0)
        ax.set_xlabel("time $t$ [s]")
        ax.margins(x=0)
    a.set_ylabel(r"$|e|$ [rad]")
    b.set_ylabel(r"peak $|e|$ [rad]")
    _panel_title(a, r"(a) $|e| = |q_l - q_{ld}|$ at each instant, across the runs")
    _panel_title(b, f"(b) peak envelope: max of $|e|$ over a sliding {window:.3g} s "
                    "window, across the runs")
    _envelope_legend(fig, a)
    return _save(fig, path, fmt)


def _itae_histogram(ok, ctrls, style, sweep: str, path: Path, fmt: str) -> Path | None:
    """The distribution of ITAE across a random sweep's runs, per controller (log bins
    where it spans more than a factor 20)."""
    import numpy as np
    from matplotlib.ticker import MaxNLocator

    vals = {}
    if "itae" in ok:
        for c in ctrls:
            v = ok[ok["controller"] == c]["itae"].to_numpy(float)
            v = v[np.isfinite(v) & (v > 0)]
            if len(v):
                vals[c] = v
    fig, axes = _new_figure(1, height=3.0)
    ax = axes[0]
    if not vals:
        return None
    allv = np.concatenate(list(vals.values()))
    log = allv.max() / allv.min() > 20
    nb = int(np.clip(np.sqrt(len(allv)) * 2, 10, 40))
    if allv.min() == allv.max():
        bins = 10
    elif log:
        bins = np.geomspace(allv.min(), allv.max(), nb + 1)
    else:
        bins = np.linspace(allv.min(), allv.max(), nb + 1)
    for c, v in vals.items():
        st = style[c]
        ax.hist(v, bins=bins, color=st["color"], alpha=0.55, edgecolor=st["color"],
                linewidth=0.6, label=f"{st['label']} (n = {len(v)}, "
                                     f"median {np.median(v):.3g}, worst {v.max():.3g})")
    if log:
        ax.set_xscale("log")
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel(r"ITAE $= \int t\,|e|\,dt$ [rad s$^2$]")
    ax.set_ylabel("number of runs")
    _legend_and_title(fig, axes, f"ITAE distribution across sweep '{sweep}'", ncol=1)
    return _save(fig, path, fmt)


def _envelope_legend(fig, ax) -> None:
    """One entry per controller (its colour and n) and a key to the line styles,
    short enough that three controllers fit a single column's width."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles, labels = ax.get_legend_handles_labels()
    key = [(Patch(color="0.6", alpha=0.5, lw=0), "5-95 % of the runs"),
           (Line2D([], [], color="0.3", lw=1.0), "median"),
           (Line2D([], [], color="0.3", lw=0.8, ls=":"), "maximum (b)")]
    handles += [h for h, _ in key]
    labels += [lab for _, lab in key]
    ncol = 3 if _FIG["width"] >= 5 else (2 if _FIG["width"] >= 4.5 else 1)
    fig.legend(handles, labels, loc="outside lower center", ncol=ncol, frameon=False)


def _others_suffix(rows) -> str:
    """What the figures of a scenario's runs other than the paper's are named after: the
    --set overrides they share (``set-controller.kp_50``), else their one run name,
    else ``other``."""
    from fjrun.rows import overrides_of_row

    sets = {" ".join(overrides_of_row(r)) for r in rows}
    if len(sets) == 1 and "" not in sets:
        return "set-" + _safe(sets.pop())[:60].rstrip("_")
    names = {str(r["name"]) for r in rows}
    if len(names) == 1:
        return _safe(names.pop())[:60]
    return "other"


def _exact_paper_ids() -> set[str]:
    from fjrun.compare import paper_run_ids

    return set(paper_run_ids().values())


def write_figures(store, cat, outdir: Path, fmt: str = "png", *, width="double",
                  dpi: int = 300) -> list[Path]:
    """Every figure for the selected catalog rows; returns the files written.

    Per scenario, when the paper experiments' own runs (their packaged specs, no
    --set) are stored, the figures ``<figure>_<scenario>`` show exactly those and
    every other single run of the scenario goes to ``<figure>_<scenario>-<what>``, named
    after the --set overrides those runs share (``robust-set-controller.kp_50``), else
    after their one run name, else ``other``; the legend of an overridden run lists its
    overrides (an overridden run never passes for the paper's). ``width`` is single, double
    or inches; PNG files carry ``dpi`` in their pHYs chunk."""
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    _FIG.update(width=parse_width(width), dpi=int(dpi))
    sweep_col = cat["sweep"].fillna("").astype(str) if "sweep" in cat else None
    single = cat[sweep_col == ""] if sweep_col is not None else cat
    if "timeseries" in single:  # runs kept without a time series have no curves
        single = single[single["timeseries"].fillna("full").astype(str) != "none"]
    written: list[Path] = []
    paper = _exact_paper_ids()
    for scen in sorted(single["scenario"].dropna().unique()) if len(single) else []:
        here = single[single["scenario"] == scen]
        exact = here["run_id"].isin(paper)
        if exact.any() and (~exact).any():
            written += scenario_figures(store, _pick_runs(here[exact]), scen, outdir, fmt)
            others = _pick_runs(here[~exact])
            written += scenario_figures(store, others, f"{scen}-{_others_suffix(others)}",
                                        outdir, fmt)
        else:
            written += scenario_figures(store, _pick_runs(here), scen, outdir, fmt)
    if sweep_col is not None:
        for sw in sorted(s for s in sweep_col.unique() if s):
            part = cat[sweep_col == sw]
            written += sweep_figures(store, part, sw, outdir, fmt)
            written += parameter_figures(part, sw, outdir, fmt)
    return written


PARAM_METRICS = ("itae", "max_ss_error")
METRIC_AXIS = {"itae": r"ITAE [rad s$^2$]", "max_ss_error": r"max steady-state $|e|$ [rad]",
               "iae": "IAE [rad s]", "max_abs_error": r"max $|e|$ [rad]",
               "peak_torque": r"peak $|\tau|$ [N m]"}


def _axes_of(cat) -> list[list[str]]:
    """The swept axes of a grid sweep: each numeric path its own axis, the zipped
    paths one axis (first path on the axis, the others in its label)."""
    from fjrun.rows import point_values, swept_params

    params = swept_params(cat)
    zipped: list[str] = []
    for _, r in cat.iterrows():
        zipped = point_values(r).get("_zip") or zipped
    axes: list[list[str]] = []
    for p in params:
        if p in zipped:
            if p == zipped[0] or zipped[0] not in params:
                axes.append([q for q in zipped if q in params])
            continue
        axes.append([p])
    return axes


def _numeric(values) -> bool:
    return all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)


def parameter_figures(cat, sweep: str, outdir: Path, fmt: str,
                      metrics=PARAM_METRICS) -> list[Path]:
    """Metric against the swept parameter of a grid sweep: a line per controller
    for one numeric axis (``<metric>_vs_<param>_<sweep>``), a heat map per
    controller for two (``<metric>_map_<sweep>``). Random sweeps get none."""
    import matplotlib
    import numpy as np

    from fjrun.rows import point_values, sweep_kind

    ok = cat[cat["status"] == "ok"]
    if not len(ok) or sweep_kind(cat) != "grid":
        return []
    axes = _axes_of(ok)
    vals = [point_values(r) for _, r in ok.iterrows()]
    axes = [ax for ax in axes if _numeric([v.get(ax[0]) for v in vals])]
    if not axes or len(axes) > 2:
        return []
    ctrls = sorted(ok["controller"].unique(), key=lambda c: (figure_order(c), c))
    extra = iter(OTHER_COLORS)
    style = {c: {**STYLE.get(c, {"color": next(extra), "ls": "-"}),
                 "label": SHORT_LABEL.get(c, c)} for c in ctrls}

    def axis_label(ax):
        return ax[0] if len(ax) == 1 else f"{ax[0]} (with {', '.join(ax[1:])})"

    def spread(v):
        v = np.asarray(v, float)
        return bool(np.all(v > 0) and v.max() / v.min() > 20)

    written = []
    s_name = _safe(sweep)
    with matplotlib.rc_context(_rc()):
        for m in metrics:
            if m not in ok:
                continue
            if len(axes) == 1:
                p = axes[0][0]
                fig, (ax,) = _new_figure(1, height=2.8)
                ys = []
                for c in ctrls:
                    g = ok[ok["controller"] == c]
                    x = np.array([point_values(r).get(p) for _, r in g.iterrows()], float)
                    y = g[m].to_numpy(float)
                    o = np.argsort(x)
                    st = style[c]
                    ax.plot(x[o], y[o], color=st["color"], ls=st["ls"], marker="o", ms=3,
                            label=st["label"])
                    ys += list(y[np.isfinite(y)])
                if spread([point_values(r).get(p) for _, r in ok.iterrows()]):
                    ax.set_xscale("log")
                if ys and spread(ys):
                    ax.set_yscale("log")
                ax.set_xlabel(axis_label(axes[0]))
                ax.set_ylabel(METRIC_AXIS.get(m, m))
                _legend_and_title(fig, [ax], "")
                written.append(_save(fig, outdir / f"{m}_vs_{_safe(p)}_{s_name}", fmt))
            else:
                (px, py) = axes[0][0], axes[1][0]
                fig, axs = _new_figure(len(ctrls), height=2.6)
                for ax, c in zip(axs, ctrls, strict=True):
                    g = ok[ok["controller"] == c]
                    pv = [point_values(r) for _, r in g.iterrows()]
                    xs = sorted({v[px] for v in pv})
                    ys_ = sorted({v[py] for v in pv})
                    Z = np.full((len(ys_), len(xs)), np.nan)
                    for v, z in zip(pv, g[m].to_numpy(float), strict=True):
                        Z[ys_.index(v[py]), xs.index(v[px])] = z
                    im = ax.imshow(Z, origin="lower", aspect="auto", cmap="viridis",
                                   interpolation="nearest")
                    ax.set_xticks(range(len(xs)), [f"{v:.3g}" for v in xs])
                    ax.set_yticks(range(len(ys_)), [f"{v:.3g}" for v in ys_])
                    ax.set_xlabel(axis_label(axes[0]))
                    ax.set_ylabel(axis_label(axes[1]))
                    ax.grid(False)
                    _panel_title(ax, style[c]["label"])
                    fig.colorbar(im, ax=ax, label=METRIC_AXIS.get(m, m))
                written.append(_save(fig, outdir / f"{m}_map_{s_name}", fmt))
    return written
