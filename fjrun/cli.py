"""The ``fjrun`` command line: thin typed commands forwarding to library functions.

Exit codes: 0 ok, 1 a run failed numerically or diverged (its tracking error left
metrics.error_bound; the run is stored), 2 bad input (one line naming the
field and the problem, no traceback; ``--debug`` shows one).
"""

from __future__ import annotations

import json
import os
import sys
import traceback
from pathlib import Path
from typing import Annotated

import typer

from fjrun.errors import FjrunError, SimulationError, SpecError, require_at_least

app = typer.Typer(
    name="fjrun",
    help="Reproduce, check and extend flexible-joint manipulator tracking-control experiments.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)


def _no_flag_types() -> None:
    """typer >= 0.2x prints a type tag beside every option, '<bool>' for a flag that
    takes no value; show the tag only where the option takes one."""
    try:
        from typer.core import TyperOption
    except ImportError:  # pragma: no cover - other typer layouts print no tags
        return
    shown = getattr(TyperOption, "display_type_rich", None)
    if shown is None or getattr(shown, "_fjrun", False):
        return

    def display_type_rich(self, ctx):
        return None if getattr(self, "is_flag", False) else shown(self, ctx)

    display_type_rich._fjrun = True
    TyperOption.display_type_rich = display_type_rich


_no_flag_types()


def _version(value: bool) -> None:
    if value:
        from fjrun._version import __version__

        print(f"fjrun {__version__}")
        raise typer.Exit(0)


@app.callback()
def _root(
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                          help="print the fjrun version and exit")] = False,
) -> None:
    """Reproduce, check and extend flexible-joint manipulator tracking-control experiments."""


store_app = typer.Typer(help="Results store maintenance.", no_args_is_help=True)
app.add_typer(store_app, name="store")

# other names of a benchmark on the command line (the paper's arm before the multi-joint ones)
BENCHMARK_ALIASES = {"single-link": "paper"}

StoreOpt = Annotated[
    Path | None,
    typer.Option("--store", help="results store folder (default: $FJRUN_STORE or results/)"),
]
SetOpt = Annotated[
    list[str] | None,
    typer.Option("--set", help="override a spec value: dotted.path=value (TOML literal)"),
]
JsonOpt = Annotated[bool, typer.Option("--json", help="print JSON to stdout instead of a table")]


def _open_store(path: Path | None):
    from fjrun.store import Store

    return Store(path)


def _existing_store(path: Path | None):
    """A store that must already exist (maintenance commands never create one)."""
    from fjrun.errors import StoreError
    from fjrun.store import Store

    st = Store(path, create=False)
    if not st.root.is_dir():
        raise StoreError(f"--store {st.root}: no such store folder")
    return st


def _console():
    """Rich console; when stdout is not a terminal, wide enough that no number is cut."""
    from rich.console import Console

    return Console() if sys.stdout.isatty() else Console(width=200)


def _provenance(source: str, overrides: list[str]) -> dict[str, str]:
    """The spec file and --set strings of a run: its catalog row's provenance columns
    (not part of its run id)."""
    return {"source": source, "overrides": json.dumps(list(overrides))}


def _record_provenance(st, rid: str, source: str, overrides: list[str]) -> None:
    """:func:`_provenance` into a stored run's catalog row."""
    st.annotate(rid, **_provenance(source, overrides))


def run_json(r, status: str | None = None, reason: str | None = None) -> dict:
    """The public JSON shape of one run (shared by simulate, compare and sweep)."""
    out = {
        "run_id": r.run_id,
        "name": r.spec.name,
        "scenario": r.spec.scenario,
        "controller": r.spec.controller.kind,
        "status": status or r.status,
        "path": r.path,
        "metrics": r.metrics,
    }
    if reason:
        out["reason"] = reason
    return out


@app.command()
def simulate(
    specs: Annotated[list[Path], typer.Argument(help="experiment spec files (TOML or JSON)")],
    store: StoreOpt = None,
    set_: SetOpt = None,
    as_json: JsonOpt = False,
    force: Annotated[bool, typer.Option("--force", help="rerun even if stored")] = False,
) -> None:
    """Run each experiment, store it and print its metrics."""
    from fjrun.simulation import simulate as run
    from fjrun.spec import load_spec, run_id

    loaded = [load_spec(p, set_ or []) for p in specs]  # all input checked before any run
    st = _open_store(store)
    rows = []
    failed = False
    for path, spec in zip(specs, loaded, strict=True):
        try:
            r = run(spec, st, use_cache=not force, provenance=_provenance(
                str(Path(path).resolve()), set_ or []))
            rows.append((run_json(r), r.wall_time))
            _warn_margin(spec.name, r.metrics)
            if r.status == "diverged":
                failed = True
                if not as_json:
                    print(f"error: run {spec.name} diverged: max |e| = "
                          f"{r.metrics['max_abs_error']:.4g} rad > metrics.error_bound = "
                          f"{spec.metrics.error_bound:.4g} rad (stored as {r.run_id})",
                          file=sys.stderr)
        except SimulationError as exc:
            failed = True
            rid = run_id(spec)
            rows.append(({"run_id": rid, "name": spec.name, "scenario": spec.scenario,
                          "controller": spec.controller.kind, "status": "failed",
                          "reason": str(exc), "path": None, "metrics": {}}, float("nan")))
            if not as_json:
                print(f"error: run {spec.name} failed: {exc}", file=sys.stderr)
    if as_json:
        print(json.dumps({"runs": [r for r, _ in rows]}, indent=2, allow_nan=True))
    else:
        from fjrun.tables import runs_table

        _console().print(runs_table([r for r, _ in rows], [w for _, w in rows]))
    if failed:
        raise typer.Exit(1)


@app.command("compare")
def compare(
    controllers: Annotated[list[str], typer.Argument(
        help="controller kinds to compare, each optionally with settings (pd:kp=80,kd=12); "
        "or 'proposed-vs-dsc', the paper's comparison with the paper's values beside")],
    scenario: Annotated[str, typer.Option(help="nominal, robust or all")] = "all",
    benchmark: Annotated[str, typer.Option(
        help="paper (Jia 2023's single link; alias single-link), two-link or panda "
        "(multi-joint arms)")] = "paper",
    store: StoreOpt = None,
    set_: SetOpt = None,
    as_json: JsonOpt = False,
    fmt: Annotated[
        str, typer.Option("--format", help="table, markdown, csv, latex or json")
    ] = "table",
    tune_: Annotated[int | None, typer.Option(
        "--tune", help="tune every controller with this many trials (same space rule, "
        "objective, constraints, seed; fjrun.tuned), then compare tuned beside untuned")]
    = None,
    objective: Annotated[list[str] | None, typer.Option(
        "--objective", help="with --tune: the objective (default itae)")] = None,
    constraint: Annotated[list[str] | None, typer.Option(
        "--constraint", help="with --tune: 'metric <= number' (repeatable)")] = None,
    plants: Annotated[str | None, typer.Option(
        "--plants", help="with --tune: FILE:N plant set of the robust objective")] = None,
    aggregate: Annotated[str, typer.Option(
        "--aggregate", help="with --tune --plants: mean, p90 or worst")] = "mean",
    seed: Annotated[int, typer.Option("--seed", help="with --tune: sampler seed")] = 0,
    workers: Annotated[int | None, typer.Option(
        "--workers", help="with --tune: local processes (default 1)")] = None,
) -> None:
    """Run (reusing stored runs) and compare controllers on one benchmark's scenarios;
    'proposed-vs-dsc' is the paper's preset (paper values beside, for the paper benchmark)."""
    benchmark = BENCHMARK_ALIASES.get(benchmark, benchmark)
    if tune_ is not None:
        return _compare_tuned(controllers, benchmark, scenario, store, set_ or [],
                              "json" if as_json else fmt, tune_, objective, constraint,
                              plants, aggregate, seed, workers)
    if controllers == ["proposed-vs-dsc"]:
        return _compare_paper(benchmark, scenario, store, set_, "json" if as_json else fmt)
    from fjrun.benchmark import BENCHMARKS, benchmark_specs, render_set, run_set, set_rows

    scen = (BENCHMARKS[benchmark]["scenarios"] if scenario == "all" and benchmark in BENCHMARKS
            else (scenario,))
    specs = benchmark_specs(controllers, benchmark, tuple(scen), set_ or [])  # refuse first
    rows = set_rows(run_set(specs, _open_store(store)))
    render_set(rows, benchmark, "json" if as_json else fmt, _console())
    if any(r["status"] != "ok" for r in rows):
        raise typer.Exit(1)


def _need_optuna(command: str) -> None:
    """optuna (and cmaes) are the ``tune`` extra: say so in one line when absent."""
    import importlib.util

    if importlib.util.find_spec("optuna") is None:
        raise SpecError(f"fjrun {command} needs optuna: pip install 'fjrun[tune]'")


def _compare_tuned(controllers, benchmark, scenario, store, set_, fmt, trials, objective,
                   constraint, plants, aggregate, seed, workers) -> None:
    """compare --tune: each controller tuned at one budget, tuned beside untuned."""
    from fjrun.benchmark import BENCHMARKS, benchmark_specs
    from fjrun.tuned import render_tuned, tuned_rows

    _need_optuna("compare --tune")
    if trials < 1:
        raise SpecError(f"--tune: must be >= 1 trial (got {trials})")
    if workers is not None:
        require_at_least("--workers", workers, 1)
    if controllers == ["proposed-vs-dsc"]:
        from fjrun.compare import CONTROLLERS as PAPER_CONTROLLERS

        controllers = list(PAPER_CONTROLLERS)
    scen = (BENCHMARKS[benchmark]["scenarios"] if scenario == "all" and benchmark in BENCHMARKS
            else (scenario,))
    specs = benchmark_specs(controllers, benchmark, tuple(scen), set_)
    rows = tuned_rows(specs, lambda: _open_store(store), trials=trials, objectives=objective,
                      constraints=constraint, plants=plants, how=aggregate, seed=seed,
                      workers=workers or 1)
    render_tuned(rows, benchmark, fmt, _console(), constraint, trials)
    if any(r["status"] == "failed" for r in rows):
        raise typer.Exit(1)


def _compare_paper(benchmark: str, scenario: str, store, set_, fmt: str) -> None:
    """A packaged benchmark's proposed and DSC experiments; for the paper, its values beside."""
    from fjrun.compare import (
        BENCHMARKS,
        SCENARIOS,
        comparison_rows,
        paper_spec_paths,
        run_comparison,
    )
    from fjrun.spec import load_spec

    if benchmark not in BENCHMARKS:
        raise SpecError(f"--benchmark: {benchmark!r} is not one of {', '.join(BENCHMARKS)}")
    if scenario not in ("nominal", "robust", "all"):
        raise SpecError(f"--scenario: {scenario!r} is not one of nominal, robust, all")
    scen = SCENARIOS if scenario == "all" else (scenario,)
    if not set(scen) & set(BENCHMARKS[benchmark][0]):
        raise SpecError(f"--scenario: the {benchmark} benchmark has only "
                        f"{', '.join(BENCHMARKS[benchmark][0])}")
    for _, _, path in paper_spec_paths(scen, benchmark):  # bad --set: refuse before the store
        load_spec(path, set_ or [])
    st = _open_store(store)
    results = run_comparison(st, scen, set_ or [], benchmark)
    pattern = BENCHMARKS[benchmark][1]
    for s, c, r in results:
        name = pattern.format(scenario=s, controller=c)
        _record_provenance(st, r.run_id, f"fjrun.paper:{name}", set_ or [])
    rows = comparison_rows(results, overrides=set_ or [], benchmark=benchmark)
    from fjrun.tables import render_compare

    render_compare(rows, fmt, _console(), benchmark=benchmark)
    diverged = [r for _, _, r in results if r.status == "diverged"]  # (reused: 'cached')
    for r in diverged:  # as simulate does: the run is stored, the command fails
        print(f"error: run {r.spec.name} {r.status}: max |e| = "
              f"{r.metrics['max_abs_error']:.4g} rad > metrics.error_bound = "
              f"{r.spec.metrics.error_bound:.4g} rad (stored as {r.run_id})", file=sys.stderr)
    if diverged:
        raise typer.Exit(1)


@app.command()
def sweep(
    spec: Annotated[Path, typer.Argument(help=r"spec file with \[sweep] tables")],
    store: StoreOpt = None,
    workers: Annotated[int | None, typer.Option("--workers", help="local processes "
                                                "(default: cores)")] = None,
    scheduler: Annotated[str | None, typer.Option("--scheduler", help="dask scheduler "
                                                  "tcp://host:port, or 'local'")] = None,
    set_: SetOpt = None,
    force: Annotated[bool, typer.Option("--force", help="rerun points already stored")] = False,
    as_json: JsonOpt = False,
    timeseries: Annotated[str, typer.Option("--timeseries", help="what each run file keeps: "
                                            "full (default), none (metrics only) or every:N "
                                            "(every N-th sample); metrics always use the "
                                            "full solution")] = "full",
) -> None:
    """Run every point of a sweep not already in the store (see fjrun.sweep)."""
    from fjrun.sweep import sweep_command

    code = sweep_command(spec, store, workers, scheduler, set_ or [], force, as_json,
                         timeseries)
    if code:
        raise typer.Exit(code)


@app.command()
def tune(
    spec: Annotated[Path, typer.Argument(help="experiment spec file (TOML or JSON)")],
    param: Annotated[list[str], typer.Option(
        "--param", help="searched field: path=a..b, log:a..b, int:a..b, -20%..+20% or "
        "choice:x,y (repeatable)")],
    objective: Annotated[list[str] | None, typer.Option(
        "--objective", help="metric or weighted sum (itae + 1e-4*control_effort), minimised; "
        "repeat for a Pareto front (default itae)")] = None,
    constraint: Annotated[list[str] | None, typer.Option(
        "--constraint", help="'metric <= number' or '>=', on every plant (repeatable)")] = None,
    plants: Annotated[str | None, typer.Option(
        "--plants", help="FILE:N: score each trial over N draws of FILE's [sweep.random]")]
    = None,
    aggregate: Annotated[str, typer.Option(
        "--aggregate", help="over the plants: mean, p90 or worst")] = "mean",
    trials: Annotated[int | None, typer.Option(
        "--trials", help="the study's budget of finished trials (default 100 without "
        "--timeout)")] = None,
    timeout: Annotated[float | None, typer.Option(
        "--timeout", help="stop asking for trials after this many seconds")] = None,
    sampler: Annotated[str | None, typer.Option(
        "--sampler", help="tpe (default), cmaes, random or nsga2 (default with several "
        "objectives)")] = None,
    seed: Annotated[int, typer.Option("--seed", help="sampler seed")] = 0,
    workers: Annotated[int | None, typer.Option(
        "--workers", help="local processes (default 1: in process, reproducible)")] = None,
    scheduler: Annotated[str | None, typer.Option(
        "--scheduler", help="dask scheduler tcp://host:port, or 'local'")] = None,
    study: Annotated[str | None, typer.Option(
        "--study", help="study name (default derived from the problem: rerun resumes)")]
    = None,
    store: StoreOpt = None,
    set_: SetOpt = None,
    as_json: JsonOpt = False,
    fmt: Annotated[str, typer.Option("--format", help="table, markdown, csv, latex or json")]
    = "table",
    figures: Annotated[Path | None, typer.Option(
        "--figures", help="write the history, importances and Pareto figures here")] = None,
    figure_format: Annotated[str, typer.Option("--figure-format", help="png, svg or pdf")]
    = "png",
    timeseries: Annotated[str, typer.Option(
        "--timeseries", help="what each trial's run files keep: none (default, metrics "
        "only), full or every:N; the best trial's runs are kept in full")] = "none",
) -> None:
    """Tune fields of a spec with optuna; the study and every trial's runs live in the
    store (see fjrun.tune)."""
    _need_optuna("tune")
    from fjrun.tune_report import tune_command

    code = tune_command(spec, params=param, objectives=objective, constraints=constraint,
                        plants=plants, how=aggregate, trials=trials, timeout=timeout,
                        sampler=sampler, seed=seed, workers=workers, scheduler=scheduler,
                        study=study, store=store, overrides=set_ or [], as_json=as_json,
                        fmt=fmt, figures=figures, figure_format=figure_format,
                        timeseries=timeseries, console=_console())
    if code:
        raise typer.Exit(code)


@app.command()
def stress(
    spec: Annotated[Path, typer.Argument(help="experiment spec file (TOML or JSON)")],
    box: Annotated[list[str] | None, typer.Option(
        "--box", help="uncertain field: path=a..b, log:a..b or -20%..+20% (repeatable)")]
    = None,
    box_from: Annotated[str | None, typer.Option(
        "--box-from", help="the box of a Monte Carlo file's uniform [sweep.random.params] "
        "(and its seed for the Monte Carlo reference)")] = None,
    metric: Annotated[str, typer.Option("--metric", help="metric to maximise")] = "itae",
    method: Annotated[str, typer.Option("--method", help="cmaes or de (differential "
                                        "evolution)")] = "cmaes",
    budget: Annotated[int, typer.Option("--budget", help="runs the search may make")] = 200,
    seed: Annotated[int, typer.Option("--seed", help="search seed")] = 0,
    mc: Annotated[int, typer.Option("--mc", help="Monte Carlo draws of the box for the "
                                    "p95 reference (0: none)")] = 200,
    mc_seed: Annotated[int | None, typer.Option("--mc-seed", help="seed of the Monte Carlo "
                                                "draws (default 0, or --box-from's)")] = None,
    workers: Annotated[int | None, typer.Option("--workers", help="local processes "
                                                "(default 1)")] = None,
    store: StoreOpt = None,
    set_: SetOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Search an uncertainty box for the plant that maximises a metric; the worst case
    is stored as a run and set beside the Monte Carlo p95 of the same box."""
    _need_optuna("stress")
    from fjrun.stress import stress_command

    code = stress_command(spec, boxes=box, box_from=box_from, metric=metric, method=method,
                          budget=budget, seed=seed, mc=mc, mc_seed=mc_seed, workers=workers,
                          store=store, overrides=set_ or [], as_json=as_json,
                          console=_console())
    if code:
        raise typer.Exit(code)


@app.command()
def leaderboard(
    trials: Annotated[int, typer.Option("--trials", help="tuning trials per controller, "
                                        "benchmark and loop (the same for every one)")] = 10,
    stress_budget: Annotated[int, typer.Option("--stress-budget", help="runs of the "
                                               "worst-case search per tuned controller")] = 10,
    benchmark: Annotated[list[str] | None, typer.Option(
        "--benchmark", help="paper, two-link or panda (repeatable; default all)")] = None,
    controller: Annotated[list[str] | None, typer.Option(
        "--controller", help="a tunable controller kind (repeatable; default all)")] = None,
    out: Annotated[Path, typer.Option("--out", help="the markdown page (figures go to "
                                      "figures/leaderboard/ beside it)")]
    = Path("docs/leaderboard.md"),
    seed: Annotated[int, typer.Option("--seed", help="tuning and stress seed")] = 0,
    workers: Annotated[int | None, typer.Option("--workers", help="local processes "
                                                "(default 1)")] = None,
    store: StoreOpt = None,
    set_: SetOpt = None,
) -> None:
    """Tune every controller with one budget on each benchmark, ideal and sampled loop,
    stress the tuned versions, and write the leaderboard page with its figures."""
    _need_optuna("leaderboard")
    from fjrun.leaderboard import command_text, leaderboard_command

    argv = [f"--trials={trials}", f"--stress-budget={stress_budget}", f"--seed={seed}"]
    argv += [f"--benchmark={b}" for b in benchmark or []]
    argv += [f"--controller={c}" for c in controller or []]
    argv += [f"--set={s}" for s in set_ or []] + [f"--out={out}"]
    argv += [f"--workers={workers}"] if workers else []
    code = leaderboard_command(trials=trials, stress_budget=stress_budget,
                               benchmarks=benchmark, controllers=controller, out=out,
                               store=store, workers=workers, overrides=set_ or [], seed=seed,
                               command=command_text(argv))
    if code:
        raise typer.Exit(code)


@app.command()
def report(
    store: StoreOpt = None,
    fmt: Annotated[str, typer.Option("--format", help="table, markdown, csv, latex or json")]
    = "table",
    table: Annotated[str, typer.Option("--table", help="all, runs, compare or sweep (csv "
                                       "holds one table: runs unless chosen)")] = "all",
    figures: Annotated[Path | None, typer.Option("--figures", help="write figures here")] = None,
    figure_format: Annotated[str, typer.Option("--figure-format", help="png, svg or pdf")]
    = "png",
    name: Annotated[list[str] | None, typer.Option("--name", help="run name or shell pattern "
                                                   "(repeatable)")] = None,
    scenario: Annotated[list[str] | None, typer.Option("--scenario", help="repeatable")] = None,
    controller: Annotated[list[str] | None, typer.Option("--controller", help="proposed, dsc "
                                                         "(repeatable)")] = None,
    sweep: Annotated[list[str] | None, typer.Option("--sweep", help="list this sweep's runs")]
    = None,
    metrics: Annotated[str | None, typer.Option("--metrics", help="e.g. itae,max_ss_error")]
    = None,
    figure_width: Annotated[str, typer.Option("--figure-width", help="single (3.5 in column), "
                                              "double (7.16 in) or a width in inches")]
    = "double",
    dpi: Annotated[int, typer.Option("--dpi", help="PNG resolution (dots per inch)")] = 300,
) -> None:
    """Tables and figures from the store alone (never simulates)."""
    from fjrun.report import report as run_report

    run_report(store, fmt=fmt, table=table, figures=figures, figure_format=figure_format,
               names=name, scenarios=scenario, controllers=controller, sweeps=sweep,
               metrics=metrics, console=_console(), figure_width=figure_width, dpi=dpi)


@app.command()
def schema() -> None:
    """Print the JSON Schema of an experiment spec."""
    from fjrun.spec import Experiment

    print(json.dumps(Experiment.model_json_schema(), indent=2))


@app.command()
def validate(
    specs: Annotated[list[Path], typer.Argument(help="experiment spec files")],
    set_: SetOpt = None,
) -> None:
    """Check spec files without running them."""
    from fjrun._jit import python_mode
    from fjrun.checks import initial_report
    from fjrun.spec import load_spec
    from fjrun.stability import solver_warnings

    for p in specs:
        spec = load_spec(p, set_ or [])
        print(f"{p}: ok ({spec.name}, {spec.controller.kind})")
        # the kind's own check at the initial state (the proposed controller's
        # surrogate-loop margins), where its module has one (fjrun.checks)
        with python_mode():  # a few evaluations: plain Python, numba never loaded
            rep = initial_report(spec)
        if rep is not None and not rep.stable:
            print(f"warning: {p}: {rep.message()} at the initial state", file=sys.stderr)
        for msg in solver_warnings(spec):
            print(f"warning: {p}: {msg}", file=sys.stderr)


@app.command("compile")
def compile_(
    specs: Annotated[list[Path] | None, typer.Argument(
        help="experiment spec files (default: the paper's four experiments)")] = None,
    set_: SetOpt = None,
) -> None:
    """Compile (or load from the cache) every kernel the specs need, ahead of time: for a
    cluster image or CI. Nothing is stored."""
    import time as _time

    from fjrun.simulation import compile_for
    from fjrun.spec import load_spec, packaged_spec

    if specs:
        loaded = [(str(p), load_spec(p, set_ or [])) for p in specs]
    else:
        loaded = [(n, load_spec(packaged_spec(f"{n}.toml"), set_ or [])) for n in (
            "paper-nominal-proposed", "paper-nominal-dsc", "paper-robust-proposed",
            "paper-robust-dsc")]
    for name, spec in loaded:
        t0 = _time.perf_counter()
        compile_for(spec)
        print(f"{name}: compiled ({spec.controller.kind}, {spec.plant.kind}, "
              f"{spec.sim.method}) in {_time.perf_counter() - t0:.1f} s")


def _warn_margin(name: str, metrics: dict) -> None:
    """One stderr line when a run's surrogate adaptation loop failed its condition."""
    from fjrun.stability import warning_of

    msg = warning_of(metrics)
    if msg is not None:
        print(f"warning: {name}: {msg}", file=sys.stderr)


@store_app.command("rebuild")
def store_rebuild(store: StoreOpt = None) -> None:
    """Rebuild the catalog from the run files."""
    n = _existing_store(store).rebuild()
    print(f"catalog rebuilt from {n} run file(s)")


@store_app.command("compact")
def store_compact(store: StoreOpt = None) -> None:
    """Merge the catalog segments (catalog.d/) into catalog.parquet."""
    n = _existing_store(store).compact()
    print(f"catalog compacted: {n} segment(s) merged")


@store_app.command("verify")
def store_verify(store: StoreOpt = None) -> None:
    """Check every run file against the catalog; exit 1 on any problem."""
    problems = _existing_store(store).verify()
    for p in problems:
        print(p)
    if problems:
        raise typer.Exit(1)
    print("store ok")


def main(argv: list[str] | None = None) -> None:
    """Entry point: maps fjrun's errors to exit codes and one-line messages."""
    try:  # recent typer vendors click; older releases use the click package
        from typer._click.exceptions import ClickException
    except ImportError:
        from click.exceptions import ClickException

    args = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in args
    args = [a for a in args if a != "--debug"]
    try:
        code = app(args=args, prog_name="fjrun", standalone_mode=False)
        if code == 130:  # typer turns Ctrl-C into a silent exit 130
            print("interrupted", file=sys.stderr)
    except typer.Exit as exc:
        code = exc.exit_code
    except ClickException as exc:  # a bad option or argument: one line too
        if debug:
            traceback.print_exc()
        ctx = getattr(exc, "ctx", None)
        hint = f" (try '{ctx.command_path} --help')" if ctx is not None else ""
        if exc.format_message().strip():  # (empty when the help was shown instead)
            print(f"error: {exc.format_message()}{hint}".replace("\n", " "), file=sys.stderr)
        code = exc.exit_code
    except typer.Abort:
        print("aborted", file=sys.stderr)
        code = 130
    except KeyboardInterrupt:  # Ctrl-C: finished runs are stored, partial files removed
        if debug:
            traceback.print_exc()
        print("interrupted", file=sys.stderr)
        code = 130
    except FjrunError as exc:  # SpecError, StoreError: 2; SimulationError: 1
        if debug:
            traceback.print_exc()
        # one line, whatever the message quotes (a --set path may hold a newline)
        print(f"error: {exc}".replace("\r", " ").replace("\n", " "), file=sys.stderr)
        code = exc.exit_code
    sys.exit(code if isinstance(code, int) else 0)


def command() -> None:
    """The ``fjrun`` command (and ``python -m fjrun``): :func:`main`, then a quick exit.

    The exit runs the ``atexit`` handlers (pools joined, logs and coverage written)
    and flushes the standard streams, then leaves with ``os._exit``: Python's
    teardown of the modules a run loads (numba, llvmlite, pyarrow, pydantic) costs
    about 0.3 s on 2 cores and does nothing a finished command needs. Every file
    fjrun writes is closed (and synced) before it returns.
    """
    import atexit

    try:
        main()
        code = 0
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        if not isinstance(exc.code, int | None):
            print(exc.code, file=sys.stderr)
    try:
        atexit._run_exitfuncs()
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):  # a closed pipe: nothing more to say
                code = code or 1
        os._exit(code)
