"""Tables and figures of a tuning study, from the store alone: the optimisation
history, parameter importances (optuna's PED-ANOVA evaluator), the Pareto front
of a multi-objective study; and the body of ``fjrun tune``."""

from __future__ import annotations

import json
import sys
import warnings
from pathlib import Path
from typing import Any

from fjrun.errors import SpecError, require_at_least

__all__ = ["tune_command", "trials_rows", "importances", "study_figures"]

TRIAL_COLUMNS = ["trial", "state", "value", "feasible", "params", "reason"]


def _fmt_params(params: dict[str, Any]) -> str:
    return ", ".join(f"{k.rsplit('.', 1)[-1] if k.startswith('controller.') else k}="
                     + (f"{v:.5g}" if isinstance(v, float) else str(v))
                     for k, v in params.items())


def trials_rows(study) -> list[dict[str, Any]]:
    """One row per trial: number, state, values, feasibility, params, reason."""
    from fjrun.tune import feasible

    rows = []
    for t in study.get_trials(deepcopy=False):
        state = t.state.name.lower()
        if t.user_attrs.get("interrupted"):
            state = "interrupted"
        rows.append({"trial": t.number, "state": state,
                     "values": list(t.values) if t.values else None,
                     "feasible": feasible(t) if t.values else None,
                     "params": dict(t.params), "run_ids": t.user_attrs.get("run_ids", []),
                     "reason": t.user_attrs.get("reason", ""),
                     "retry_of": t.user_attrs.get("retry_of")})
    return rows


def importances(study, objective: int = 0) -> dict[str, float]:
    """optuna's parameter importances of the complete trials (PED-ANOVA: no extra
    dependency); {} with fewer than 4 complete trials or one parameter."""
    import optuna
    from optuna.trial import TrialState

    done = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    if len(done) < 4 or len({k for t in done for k in t.params}) < 2:
        return {}
    ev = optuna.importance.PedAnovaImportanceEvaluator()
    target = (lambda t: t.values[objective]) if len(study.directions) > 1 else None
    try:
        with warnings.catch_warnings():  # (its note that low values are the aim: they are)
            warnings.simplefilter("ignore", UserWarning)
            return dict(optuna.importance.get_param_importances(study, evaluator=ev,
                                                                target=target))
    except (ValueError, RuntimeError, ZeroDivisionError):
        return {}


def study_figures(study, outdir: Path, fmt: str = "png", objectives: list[str] | None = None
                  ) -> list[Path]:
    """history (every complete trial's value and the best so far, feasible ones
    filled), importances, and for two or more objectives the Pareto front of the
    first two (front joined, infeasible trials hollow)."""
    import matplotlib

    from fjrun.figures import _new_figure, _rc, _save
    from fjrun.tune import best_trials, feasible

    outdir.mkdir(parents=True, exist_ok=True)
    objectives = objectives or [f"objective {i}" for i in range(len(study.directions))]
    done = [t for t in study.get_trials(deepcopy=False) if t.values]
    name = study.study_name
    out: list[Path] = []
    with matplotlib.rc_context(_rc()):
        if len(study.directions) == 1:
            fig, (ax,) = _new_figure()
            xs = [t.number for t in done]
            ys = [t.values[0] for t in done]
            ok = [feasible(t) for t in done]
            ax.scatter([x for x, f in zip(xs, ok, strict=True) if f],
                       [y for y, f in zip(ys, ok, strict=True) if f], s=10, label="trial")
            if not all(ok):
                ax.scatter([x for x, f in zip(xs, ok, strict=True) if not f],
                           [y for y, f in zip(ys, ok, strict=True) if not f], s=10,
                           facecolors="none", edgecolors="C3", label="infeasible")
            best, bx, by = float("inf"), [], []
            for x, y, f in zip(xs, ys, ok, strict=True):
                if f and y < best:
                    best = y
                if best < float("inf"):
                    bx.append(x)
                    by.append(best)
            ax.step(bx, by, where="post", color="k", lw=1.2, label="best so far")
            if ys and min(ys) > 0 and max(ys) / min(ys) > 30:
                ax.set_yscale("log")
            ax.set_xlabel("trial")
            ax.set_ylabel(objectives[0])
            ax.set_title(f"{name}: optimisation history")
            ax.legend()
            out.append(_save(fig, outdir / f"{name}-history", fmt))
        else:
            fig, (ax,) = _new_figure()
            front = {t.number for t in best_trials(study)}
            pts = [(t.values[0], t.values[1], feasible(t), t.number in front) for t in done]
            ax.scatter([p[0] for p in pts if p[2]], [p[1] for p in pts if p[2]], s=10,
                       color="0.6", label="trial")
            if any(not p[2] for p in pts):
                ax.scatter([p[0] for p in pts if not p[2]], [p[1] for p in pts if not p[2]],
                           s=10, facecolors="none", edgecolors="C3", label="infeasible")
            fr = sorted((p[0], p[1]) for p in pts if p[3])
            ax.plot([p[0] for p in fr], [p[1] for p in fr], "o-", color="C0", ms=4,
                    label="Pareto front")
            ax.set_xlabel(objectives[0])
            ax.set_ylabel(objectives[1])
            for axis, vals in (("x", [p[0] for p in pts]), ("y", [p[1] for p in pts])):
                if vals and min(vals) > 0 and max(vals) / min(vals) > 30:
                    getattr(ax, f"set_{axis}scale")("log")
            ax.set_title(f"{name}: Pareto front")
            ax.legend()
            out.append(_save(fig, outdir / f"{name}-pareto", fmt))
        imp = importances(study)
        if imp:
            fig, (ax,) = _new_figure(height=0.35 * len(imp) + 1.2)
            names = list(imp)[::-1]
            ax.barh(names, [imp[k] for k in names])
            ax.set_xlabel("importance (PED-ANOVA)")
            ax.set_title(f"{name}: parameter importances")
            out.append(_save(fig, outdir / f"{name}-importances", fmt))
    return out


def tune_command(spec: Path, *, params: list[str], objectives: list[str] | None,
                 constraints: list[str] | None, plants: str | None, how: str,
                 trials: int | None, timeout: float | None, sampler: str | None, seed: int,
                 workers: int | None, scheduler: str | None, study: str | None, store,
                 overrides: list[str], as_json: bool, fmt: str, figures: Path | None,
                 figure_format: str, timeseries: str, console) -> int:
    """The body of ``fjrun tune``: all input checked before the store is touched."""
    from fjrun.store import Store, parse_timeseries
    from fjrun.tables import FORMATS, format_table
    from fjrun.tune import prepare, run_tuning

    if fmt not in FORMATS:
        raise SpecError(f"--format: {fmt!r} is not one of {', '.join(FORMATS)}")
    if figure_format not in ("png", "svg", "pdf"):
        raise SpecError(f"--figure-format: {figure_format!r} is not one of png, svg, pdf")
    if workers is not None and scheduler is not None and scheduler != "local":
        raise SpecError("--workers and --scheduler: give one (the cluster sets its workers)")
    if scheduler is not None and scheduler != "local" and "://" not in scheduler:
        raise SpecError(f"--scheduler: {scheduler!r} is not an address such as "
                        "tcp://127.0.0.1:8786 or 'local'")
    if trials is not None:
        require_at_least("--trials", trials, 1)
    if timeout is not None and not timeout > 0:
        raise SpecError(f"--timeout: must be > 0 s (got {timeout})")
    if workers is not None:
        require_at_least("--workers", workers, 1)
    parse_timeseries(timeseries)
    tuning = prepare(spec, params=params, objectives=objectives, constraints=constraints,
                     plants=plants, how=how, sampler=sampler, seed=seed,
                     overrides=overrides, study=study)
    st = Store(store)
    rep = run_tuning(tuning, st, trials=trials, timeout=timeout, workers=workers or 1,
                     scheduler=scheduler, timeseries=timeseries)
    from fjrun.tune import load_study

    s = load_study(st, rep.study)
    figs = study_figures(s, figures, figure_format, rep.objectives) if figures else []
    if as_json or fmt == "json":
        out = rep.to_json()
        out["importances"] = importances(s)
        out["figures"] = [str(p) for p in figs]
        out["trials"] = trials_rows(s)
        print(json.dumps(out, indent=2, allow_nan=True, default=str))
        if not rep.best:
            print("no feasible complete trial", file=sys.stderr)
        return 0 if rep.best else 1
    c = rep.counts
    lines = [f"study {rep.study}: {c['finished']} trial(s) finished of budget "
             f"{rep.budget if rep.budget is not None else '-'} ({rep.new} this run"
             + (f", {rep.recovered} interrupted trial(s) queued again" if rep.recovered else "")
             + f"): {c['complete']} complete, {c['failed']} failed, {c['infeasible']} "
             f"infeasible; {tuning.sampler} seed {tuning.seed}; {rep.backend}, "
             f"{rep.wall_time:.1f} s",
             f"journal {rep.path}; runs in {st.root} (fjrun report --sweep {rep.study})"]
    cols = ["trial", *rep.objectives, "params", "run_ids"]
    rows = [{"trial": b["trial"], **dict(zip(rep.objectives, b["values"], strict=True)),
             "params": _fmt_params(b["params"]), "run_ids": ",".join(b["run_ids"][:3])
             + (",..." if len(b["run_ids"]) > 3 else "")} for b in rep.best]
    title = ("best trial" if len(rep.objectives) == 1 else "Pareto front (feasible)") + \
        (f", {tuning.how} over {tuning.plants.samples} plants" if tuning.plants else "")
    for line in lines:
        print(line, file=sys.stderr if fmt != "table" else sys.stdout)
    if not rows:
        print("no feasible complete trial", file=sys.stderr)
        return 1
    table = format_table(cols, rows, fmt, title=title)
    if fmt == "table":
        console.print(table)
        imp = importances(s)
        if imp:
            console.print("importances: " + ", ".join(f"{k} {v:.2f}" for k, v in imp.items()))
        for p in figs:
            console.print(f"figure {p}")
    else:
        print(table)
    return 0
