"""``fjrun leaderboard``: every shipped tunable controller, tuned with the same budget,
on each benchmark, under the ideal loop and under a sampled 1 kHz loop with 4096-count
encoders and a torque limit; ITAE, the worst case ``stress`` found, effort and peak
torque, written as one markdown page (docs/leaderboard.md) with its figures.

Tuning is :func:`fjrun.tuned.tuned_rows` (what ``compare --tune`` runs: each gain
log-uniform in [v/10, 10 v] around the benchmark spec's value, objective ITAE, TPE,
the same seed and trial budget for every controller). The worst case is
:func:`fjrun.stress.run_stress` (CMA-ES, no Monte Carlo reference) on the tuned spec
over the benchmark's box (:func:`stress_box`). Every run is an ordinary stored run,
so a rerun of the same command is a cache hit and a larger budget extends the studies.
"""

from __future__ import annotations

import math
import shlex
import time
from pathlib import Path
from typing import Any

from fjrun.errors import SimulationError, SpecError, require_at_least

__all__ = ["LOOPS", "SCENARIO", "TAU_MAX", "leaderboard_command", "stress_box", "kinds"]

# the scenario of each benchmark the leaderboard runs (the robust one where there is one)
SCENARIO = {"paper": "robust", "two-link": "robust", "panda": "nominal"}
# the torque limit of the sampled loop, per benchmark (a --set literal for plant.tau_max)
TAU_MAX = {
    "paper": ("200.0", "200 N m, the limit of the paper's comparison (docs/tuning.md)"),
    "two-link": ("[150.0, 15.0]", "150 N m and 15 N m, the Pelican arm's actuator limits "
                 "(Kelly, Santibanez and Loria 2005)"),
    "panda": ('"urdf"', "the Panda URDF's effort limits (87 N m joints 1-4, 12 N m joints "
              "5-7), plant.tau_max = \"urdf\""),
}
SAMPLED = ["implementation.rate_hz=1000", "implementation.link_counts=4096",
           "implementation.motor_counts=4096"]
# the two loops every controller is ranked under (names of loops, not of block kinds)
IDEAL_LOOP, SAMPLED_LOOP = LOOPS = ("ideal", "sampled")
LOOP_TEXT = dict(zip(LOOPS, (
    "ideal loop (continuous, exact measurements, no torque limit)",
    "1 kHz sampled loop, 4096-count link and motor encoders, torque limit"), strict=True))
SPREAD_BOX = 0.2  # the stress box: +-20 % of each uncertain value


def kinds() -> list[str]:
    """The shipped controller kinds the leaderboard runs: those with TUNED_GAINS."""
    from fjrun.tuned import tuned_gains

    return list(tuned_gains())


def loop_overrides(benchmark: str, loop: str) -> list[str]:
    if loop == IDEAL_LOOP:
        return []
    return [*SAMPLED, f"plant.tau_max={TAU_MAX[benchmark][0]}"]


def stress_box(raw: dict[str, Any]) -> tuple[dict[str, Any], list[str]]:
    """(raw with the true plant made explicit, --box texts): every parameter of the
    plant's ``actual`` table (absent: the joint stiffness k and motor inertia J of the
    nominal plant, copied into it) and every disturbance term's amplitude, +-20 %."""
    import copy

    raw = copy.deepcopy(raw)
    plant = raw["plant"]
    if not plant.get("actual"):
        plant["actual"] = {f: copy.deepcopy(plant[f]) for f in ("k", "J") if f in plant}
    r = f"-{100 * SPREAD_BOX:g}%..+{100 * SPREAD_BOX:g}%"
    def number(v) -> bool:
        vs = v if isinstance(v, list) else [v]
        return bool(vs) and all(isinstance(x, int | float) and not isinstance(x, bool)
                                and x != 0 for x in vs)

    box = [f"plant.actual.{f}={r}" for f, v in sorted(plant["actual"].items()) if number(v)]
    for side in ("link", "motor"):
        for i, term in enumerate((raw.get("disturbance") or {}).get(side) or []):
            if isinstance(term, dict) and number(term.get("amplitude")):
                box.append(f"disturbance.{side}.{i}.amplitude={r}")
    return raw, box


def _specs(benchmarks, controllers, overrides):
    """Every (benchmark, loop) -> [(scenario, label, spec)], all checked before a run."""
    from fjrun.benchmark import BENCHMARKS, benchmark_specs

    out = {}
    for b in benchmarks:
        if b not in SCENARIO:
            raise SpecError(f"--benchmark: {b!r} is not one of {', '.join(SCENARIO)}")
        assert b in BENCHMARKS
        for loop in LOOPS:
            out[b, loop] = benchmark_specs(controllers, b, (SCENARIO[b],),
                                           [*overrides, *loop_overrides(b, loop)])
    return out


def _stress_of(run_id: str, store, budget: int, seed: int, workers: int) -> dict[str, Any]:
    from fjrun.search import parse_param
    from fjrun.spec import resolved_dict, spec_from_dict
    from fjrun.stress import Stress, run_stress

    spec = spec_from_dict(store.read_meta(run_id)["spec"])
    raw = resolved_dict(spec)
    raw.pop("sweep", None)
    raw, texts = stress_box(raw)
    spec = spec_from_dict(raw)
    box = sorted((parse_param(t, raw, spec, opt="--box") for t in texts), key=lambda p: p.path)
    st = Stress(spec.name, raw, spec, tuple(box), "itae", f"fjrun leaderboard {spec.name}", 0)
    rep = run_stress(st, store, method="cmaes", budget=budget, seed=seed, mc=0,
                     workers=workers)
    w = rep.worst or {}
    return {"name": rep.name, "value": w.get("value", math.nan), "run_id": w.get("run_id"),
            "status": w.get("status"), "values": w.get("values") or {},
            "searched": rep.searched, "box": texts, "wall_time": rep.wall_time}


def _fmt(x) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        if math.isinf(x):
            return "failed run (inf)"
        if math.isnan(x):
            return "-"
    return f"{x:.4g}"


def _figure(store, rows, path: Path, title: str) -> Path | None:
    """|e| (Euclidean norm over the joints) against time, one line per tuned run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from fjrun.figures import _rc

    drawn = 0
    with matplotlib.rc_context(_rc()):
        fig, ax = plt.subplots(figsize=(7.16, 2.9))
        for r in rows:
            if not r.get("run_id"):
                continue
            try:
                tb = store.read_table(r["run_id"])
            except Exception:  # noqa: BLE001 - a metrics-only run file: no curve
                continue
            cols = [c for c in tb.columns if str(c).startswith("e_") and str(c)[2:].isdigit()]
            if not cols or "t" not in tb:
                continue
            e = np.sqrt(sum(tb[c].to_numpy(float) ** 2 for c in cols))
            ax.semilogy(tb["t"].to_numpy(float), np.maximum(e, 1e-6), lw=1.0,
                        label=r["controller"])
            drawn += 1
        if not drawn:
            plt.close(fig)
            return None
        ax.set_ylim(bottom=1e-6)  # (|e| clipped at 1e-6 rad)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(r"$\|e\|$ [rad]")
        ax.set_title(title, fontsize=9)
        ax.legend(fontsize=7, ncol=min(drawn, 6), loc="best")
        fig.tight_layout()
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=150)
        plt.close(fig)
    return path


def leaderboard_command(*, trials: int, stress_budget: int, benchmarks: list[str] | None,
                        controllers: list[str] | None, out: Path, store, workers: int | None,
                        overrides: list[str], seed: int = 0, figures: bool = True,
                        command: str = "") -> int:
    """Tune, stress, and write the page; 0, or 1 where a run failed (the page says so)."""
    from fjrun.store import Store
    from fjrun.tuned import tuned_rows

    require_at_least("--trials", trials, 1)
    require_at_least("--stress-budget", stress_budget, 2)
    if workers is not None:
        require_at_least("--workers", workers, 1)
    tunable = kinds()
    benchmarks = list(dict.fromkeys(benchmarks or list(SCENARIO)))
    benchmarks = [{"single-link": "paper"}.get(b, b) for b in benchmarks]
    controllers = list(dict.fromkeys(controllers or tunable))
    from fjrun.benchmark import parse_controller

    for c in controllers:
        kind, settings = parse_controller(c)  # unknown kind: one line
        if kind not in tunable or settings:
            raise SpecError(f"--controller: {c!r} is not a tunable controller kind (one of "
                            f"{', '.join(tunable)})")
    specs = _specs(benchmarks, controllers, overrides)
    st = Store(store)
    out = Path(out)
    figdir = out.parent / "figures" / "leaderboard"
    workers = workers or 1
    t_start = time.monotonic()
    sections = []
    failed = False
    for b in benchmarks:
        for loop in LOOPS:
            t0 = time.monotonic()
            rows = tuned_rows(specs[b, loop], st, trials=trials, seed=seed, workers=workers)
            tuned = [r for r in rows if r["version"] == "tuned"]
            untuned = {r["controller"]: r for r in rows if r["version"] == "untuned"}
            for r in tuned:
                r["untuned_itae"] = (untuned.get(r["controller"], {}).get("metrics") or {}).get(
                    "itae")
                if r.get("run_id"):
                    try:
                        r["stress"] = _stress_of(r["run_id"], st, stress_budget, seed, workers)
                    except (SimulationError, SpecError) as exc:
                        r["stress"] = {"skipped": str(exc)}
                else:
                    r["stress"] = {"skipped": "no tuned run"}
                if r["status"] != "ok":
                    failed = True
            fig = None
            if figures:
                fig = _figure(st, tuned, figdir / f"{b}-{loop}.png",
                              f"{b} ({SCENARIO[b]}), {loop} loop: tuned controllers")
            sections.append({"benchmark": b, "loop": loop, "rows": tuned, "figure": fig,
                             "wall_time": time.monotonic() - t0})
    text = render(sections, trials=trials, stress_budget=stress_budget, seed=seed,
                  command=command, overrides=overrides, out=out,
                  skipped=[b for b in SCENARIO if b not in benchmarks],
                  wall_time=time.monotonic() - t_start, workers=workers)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text, encoding="utf-8")
    print(f"wrote {out} ({len(sections)} tables, {time.monotonic() - t_start:.0f} s)")
    return 1 if failed else 0


HEADER = ["rank", "controller", "tuned gains", "ITAE", "untuned ITAE",
          "worst ITAE (stress)", "control effort", "peak torque", "status", "run", "worst run"]


def _section_lines(sec, out) -> list[str]:
    """One benchmark and loop: its heading, the ranked table, the notes, the figure."""
    from fjrun.benchmark import BENCHMARKS

    b, loop = sec["benchmark"], sec["loop"]
    lines = [f"## {b} ({SCENARIO[b]}), {loop} loop", "",
             f"{BENCHMARKS[b]['description']}; {LOOP_TEXT[loop]}. "
             f"({sec['wall_time']:.0f} s)", ""]
    rows = sorted(sec["rows"], key=lambda r: (r.get("rank") is None, r.get("rank") or 0,
                                              r["controller"]))
    lines.append("| " + " | ".join(HEADER) + " |")
    lines.append("|" + "---|" * len(HEADER))
    notes = []
    for r in rows:
        m = r.get("metrics") or {}
        s = r.get("stress") or {}
        worst = s.get("value") if "skipped" not in s else None
        if "skipped" in s:
            notes.append(f"{r['controller']}: stress skipped ({s['skipped']})")
        if r.get("reason"):
            notes.append(f"{r['controller']}: {r['status']}: {r['reason']}")
        cells = [str(r.get("rank", "-")), r["controller"], r.get("gains") or "-",
                 _fmt(m.get("itae")), _fmt(r.get("untuned_itae")),
                 "skipped" if worst is None else _fmt(worst),
                 _fmt(m.get("control_effort")), _fmt(m.get("peak_torque")),
                 r["status"], f"`{r['run_id']}`" if r.get("run_id") else "-",
                 f"`{s['run_id']}`" if s.get("run_id") else "-"]
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    lines.append("")
    lines += [f"- {n}" for n in notes]
    if notes:
        lines.append("")
    if sec["figure"] is not None:
        rel = Path(sec["figure"]).resolve().relative_to(Path(out).parent.resolve())
        lines += [f"![Tracking error, {b}, {loop} loop]({rel.as_posix()})", ""]
    else:
        lines += ["(no figure: no tuned run with a stored time series)", ""]
    return lines


def render(sections, *, trials, stress_budget, seed, command, overrides, out, skipped,
           wall_time, workers) -> str:
    """The leaderboard page (Markdown): what was run and how, then each section."""
    lines = ["# Leaderboard", "",
             "Every shipped controller that states its tunable gains (`TUNED_GAINS`; "
             "open-loop has none), tuned with the same budget on each benchmark, under the "
             "ideal loop and under a sampled loop. Generated by one command; do not edit "
             "by hand.", "",
             f"- **Command:** `{command or 'fjrun leaderboard'}`",
             f"- **Tuning budget:** {trials} trial(s) per (benchmark, loop, controller), "
             f"TPE, seed {seed}, objective ITAE, no constraint; each gain log-uniform in "
             "[v/10, 10 v] around the benchmark spec's value (the rule of "
             "`fjrun compare --tune`, `fjrun.tuned`).",
             f"- **Worst case:** `fjrun stress` (CMA-ES, seed {seed}) with a budget of "
             f"{stress_budget} run(s) on each tuned controller, maximising ITAE over a box of "
             "+-20 % on every true-plant parameter (`plant.actual`; the Panda has none, so "
             "its stiffness k and motor inertia J are copied there) and every disturbance "
             "amplitude; no Monte Carlo reference.",
             "- **Loops:** *ideal*: " + LOOP_TEXT[IDEAL_LOOP] + "; *sampled*: "
             "`implementation.rate_hz=1000`, `implementation.link_counts=4096`, "
             "`implementation.motor_counts=4096` and `plant.tau_max` per benchmark:",
             ]
    for b in SCENARIO:
        lines.append(f"  - {b}: {TAU_MAX[b][1]}")
    lines += [f"- **Overrides:** {', '.join(f'`{o}`' for o in overrides) or 'none'}",
              f"- **Wall time:** {wall_time:.0f} s on {workers} worker(s) (runs already in the "
              "store are reused, so a cold store takes longer).",
              ]
    if skipped:
        lines.append(f"- **Not run:** {', '.join(skipped)} (not in this command's "
                     "`--benchmark`; a larger run is one command away, e.g. "
                     "`fjrun leaderboard --trials 100 --stress-budget 50`).")
    else:
        lines.append("- A larger budget is one command away: "
                     "`fjrun leaderboard --trials 100 --stress-budget 50`.")
    lines += ["", "Columns: ITAE of the tuned controller on the benchmark's own plant; "
              "untuned ITAE with the benchmark spec's gains; worst ITAE is the largest the "
              "stress search found in the box (\"failed run\": a plant where the loop breaks "
              "numerically); control effort is the metric `control_effort` (the integral of "
              "the squared torque), peak torque `peak_torque` [N m]; status `diverged` means "
              "the tracking error left `metrics.error_bound`. Rank by ITAE among runs that "
              "stayed within the bound. A tuned row marked failed had no complete trial within the "
              "error bound in its budget (the untuned ITAE shows where the spec's own gains "
              "stand). With a small stress budget the worst found can lie below the nominal "
              "ITAE: the search has not reached the bad corner of the box. Run ids are in the "
              "store (`fjrun report`).", ""]
    for sec in sections:
        lines += _section_lines(sec, out)
    return "\n".join(lines).rstrip() + "\n"


def command_text(argv: list[str]) -> str:
    return "fjrun leaderboard " + " ".join(shlex.quote(a) for a in argv)
