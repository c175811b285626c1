"""fjrun against a plain scipy Radau + NumPy baseline, in one process.

    .venv/bin/python bench/speed.py            # full table (a few minutes)
    .venv/bin/python bench/speed.py --quick    # fewer repeats, 40-run batch

Prints markdown tables for docs/performance.md:

1. the four paper experiments: the baseline (bench/baseline.py: independent NumPy
   right-hand side, ``solve_ivp(method="Radau", rtol=1e-6, atol=1e-8)``) against
   ``fjrun.simulation.simulate(spec)`` with the experiment file's settings
   (build, integration, signals, DataFrame and metrics included; compile caches
   warm), their ITAE, and the deviation of both from a tight-tolerance solution
   (fjrun dopri5, rtol 1e-10, atol 1e-12);
2. a refinement study of the default solver (ros34pw2) on the nominal and robust
   proposed runs;
3. ``fjrun simulate experiments/paper-nominal-proposed.toml`` end to end
   (subprocess, warm compile cache, ``--force`` into a temporary store);
4. a Monte Carlo batch of robust proposed runs through ``simulate`` in a
   ``ProcessPoolExecutor(2)``, and ``fjrun sweep`` with 2 workers when it exists.

Timings are the median of several repeats; the machine is shared, so compare
ratios measured in the same process rather than absolute times across runs.
"""

from __future__ import annotations

import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

from baseline import Problem  # noqa: E402

import fjrun  # noqa: E402
from fjrun.simulation import simulate  # noqa: E402

EXPERIMENTS = ["nominal-proposed", "robust-proposed", "nominal-dsc", "robust-dsc"]
TIGHT = ["sim.method='dopri5'", "sim.rtol=1e-10", "sim.atol=1e-12"]
FJRUN = str(Path(sys.executable).with_name("fjrun"))


def path(name: str) -> Path:
    return ROOT / "experiments" / f"paper-{name}.toml"


def timed(fn, repeats: int):
    out = None
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def rel(a: float, b: float) -> str:
    return f"{a / b - 1:+.1e}"


def paper_table(repeats: int) -> None:
    print("## The paper experiments: fjrun against scipy Radau + NumPy\n")
    print("| experiment | baseline Radau [s] | fjrun simulate [ms] | ratio | fjrun method, "
          "steps (rejected), RHS calls | ITAE baseline | ITAE fjrun | ITAE tight | "
          "fjrun vs tight | baseline vs tight |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name in EXPERIMENTS:
        spec = fjrun.load_spec(path(name))
        simulate(spec)  # warm: compile cache loaded, first-call costs paid
        t_fj, r = timed(lambda spec=spec: simulate(spec), repeats)
        prob = Problem(path(name))
        t_base, sol = timed(prob.solve, 1 if "robust-proposed" in name else max(1, repeats // 2))
        itae_base = prob.itae(sol)
        tight = simulate(fjrun.load_spec(path(name), TIGHT)).metrics["itae"]
        st = r.stats
        steps = f"{st['method']}, {st['naccept']} ({st['nreject']}), {st['nfev']}"
        print(f"| {name} | {t_base:.3f} | {t_fj * 1e3:.1f} | **{t_base / t_fj:.0f}x** | {steps} | "
              f"{itae_base:.6g} | {r.metrics['itae']:.6g} | {tight:.6g} | "
              f"{rel(r.metrics['itae'], tight)} | {rel(itae_base, tight)} |", flush=True)
    print()


def refinement(repeats: int) -> None:
    print("## Refinement of the default solver (ros34pw2, atol = rtol / 100)\n")
    print("| experiment | rtol | ITAE | vs tight | steps (rejected) | RHS calls | "
          "simulate [ms] |")
    print("|---|---|---|---|---|---|---|")
    for name in ("nominal-proposed", "robust-proposed"):
        tight = simulate(fjrun.load_spec(path(name), TIGHT)).metrics["itae"]
        for rtol in (1e-3, 1e-4, 1e-5, 1e-6):
            spec = fjrun.load_spec(path(name), ["sim.method='ros34pw2'", f"sim.rtol={rtol}",
                                                f"sim.atol={rtol * 1e-2}"])
            t, r = timed(lambda spec=spec: simulate(spec), max(1, repeats // 2))
            st = r.stats
            print(f"| {name} | {rtol:g} | {r.metrics['itae']:.7g} | "
                  f"{rel(r.metrics['itae'], tight)} | {st['naccept']} ({st['nreject']}) | "
                  f"{st['nfev']} | {t * 1e3:.1f} |", flush=True)
        print(f"| {name} | tight (dopri5 1e-10) | {tight:.7g} | | | | |")
    print()


def other_methods(repeats: int) -> None:
    print("## Other fjrun methods on nominal proposed (same process)\n")
    print("| method | settings | simulate [ms] | steps | RHS calls | ITAE vs tight |")
    print("|---|---|---|---|---|---|")
    name = "nominal-proposed"
    tight = simulate(fjrun.load_spec(path(name), TIGHT)).metrics["itae"]
    for label, ov in [
        ("ros34pw2", []),
        ("dopri5", ["sim.method='dopri5'", "sim.rtol=1e-6", "sim.atol=1e-8"]),
        ("Radau (scipy, fjrun RHS)", ["sim.method='Radau'", "sim.rtol=1e-6", "sim.atol=1e-8",
                                      "sim.max_step=10.0"]),
    ]:
        spec = fjrun.load_spec(path(name), ov)
        simulate(spec)
        t, r = timed(lambda spec=spec: simulate(spec), max(1, repeats // 2))
        st = r.stats
        s = spec.sim
        print(f"| {label} | rtol {s.rtol:g}, atol {s.atol:g} | {t * 1e3:.1f} | "
              f"{st.get('naccept', '-')} | {st['nfev']} | {rel(r.metrics['itae'], tight)} |",
              flush=True)
    print()


def cli_end_to_end(repeats: int) -> None:
    print("## `fjrun simulate experiments/paper-nominal-proposed.toml` end to end\n")
    store = tempfile.mkdtemp(prefix="fjrun-bench-")
    cmd = [FJRUN, "simulate", str(path("nominal-proposed")), "--store", store, "--force"]
    env = {**os.environ, "FJRUN_STORE": store}
    try:
        subprocess.run(cmd, check=True, capture_output=True, env=env)  # warm the caches
        t, _ = timed(lambda: subprocess.run(cmd, check=True, capture_output=True, env=env),
                     repeats)
        t_help, _ = timed(lambda: subprocess.run([FJRUN, "--help"], check=True,
                                                 capture_output=True), repeats)
    finally:
        shutil.rmtree(store, ignore_errors=True)
    print("| command | wall [s] (median) |")
    print("|---|---|")
    print(f"| `fjrun simulate experiments/paper-nominal-proposed.toml --force` | {t:.2f} |")
    print(f"| `fjrun --help` | {t_help:.2f} |\n", flush=True)


def _mc_run(job: tuple[int, float | None]) -> float:
    i, rtol = job
    rng = np.random.default_rng(i)
    f = rng.uniform(0.8, 1.2, size=7)
    ov = [f"plant.actual.m={2.2 * f[0]}", f"plant.actual.l={1.1 * f[1]}",
          f"plant.actual.k={11.0 * f[2]}", f"plant.actual.D={2.2 * f[3]}",
          f"plant.actual.J={0.55 * f[4]}",
          f"disturbance.link=[{{kind='sine', amplitude={50 * f[5]}, omega=8.0}}]",
          f"disturbance.motor=[{{kind='sine', amplitude={100 * f[6]}, omega=8.0}}]"]
    if rtol is not None:
        ov += [f"sim.rtol={rtol}", f"sim.atol={rtol * 1e-2}"]
    spec = fjrun.load_spec(path("robust-proposed"), ov)
    return simulate(spec).metrics["itae"]


def mc_accuracy(n: int) -> None:
    """ITAE of n Monte Carlo samples at rtol 1e-3 and 1e-4 against rtol 1e-7 (ros34pw2)."""
    print(f"## Accuracy over {n} Monte Carlo samples (robust proposed, ros34pw2)\n")
    devs: dict[float, list[float]] = {1e-3: [], 1e-4: []}
    for i in range(n):
        ref = _mc_run((i, 1e-7))
        for r in devs:
            devs[r].append(abs(_mc_run((i, r)) / ref - 1))
    print("| rtol | max abs ITAE deviation from rtol 1e-7 | median |")
    print("|---|---|---|")
    for r, d in devs.items():
        print(f"| {r:g} | {max(d):.1e} | {statistics.median(d):.1e} |")
    print(flush=True)


def monte_carlo(n: int, n_sweep: int) -> None:
    print(f"## Monte Carlo: {n} robust proposed runs (true plant and disturbances U(+-20 %))\n")
    print("| batch | wall [s] | per run [ms] | 1000 runs, extrapolated [s] | ITAE median |")
    print("|---|---|---|---|---|")
    with ProcessPoolExecutor(2) as ex:
        list(ex.map(_mc_run, [(i, None) for i in range(4)]))  # start workers, load caches
        for rtol in (None, 1e-3):
            t0 = time.perf_counter()
            itaes = list(ex.map(_mc_run, [(i, rtol) for i in range(n)]))
            t = time.perf_counter() - t0
            label = "file settings (ros34pw2, rtol 1e-4)" if rtol is None else f"rtol {rtol:g}"
            print(f"| `simulate` in ProcessPoolExecutor(2), {n} runs, {label} | {t:.1f} | "
                  f"{t / n * 2e3:.0f} per worker | {t / n * 1000:.0f} | "
                  f"{statistics.median(itaes):.6g} |", flush=True)
    sweep = ROOT / "fjrun" / "sweep.py"
    mc = ROOT / "experiments" / "robust-montecarlo.toml"
    if sweep.exists() and mc.exists():
        store = tempfile.mkdtemp(prefix="fjrun-sweep-")
        samples = max(2, n // 2)
        cmd = [FJRUN, "sweep", str(mc), "--workers", "2", "--store", store,
               "--set", f"sweep.random.samples={samples}",
               "--set", "sim.method='ros34pw2'", "--set", "sim.rtol=1e-4",
               "--set", "sim.atol=1e-6"]
        try:
            t0 = time.perf_counter()
            p = subprocess.run(cmd, capture_output=True, text=True)
            t = time.perf_counter() - t0
        finally:
            shutil.rmtree(store, ignore_errors=True)
        runs = 2 * samples
        if p.returncode == 0:
            print(f"| `fjrun sweep experiments/robust-montecarlo.toml --workers 2` "
                  f"(ros34pw2 1e-4), {runs} runs (both controllers, Parquet written) | {t:.1f} | "
                  f"{t / runs * 2e3:.0f} per worker | {t / runs * 1000:.0f} | |")
        else:
            print(f"| fjrun sweep failed (rc {p.returncode}): {p.stderr.strip()[-200:]} | | | | |")
        sweep_proposed(n_sweep)
        sweep_proposed(n_sweep, 1e-3)
    print()


def sweep_proposed(n: int, rtol: float | None = None) -> None:
    """``fjrun sweep`` over n robust proposed runs: paper-robust-proposed.toml plus the
    random table of experiments/robust-montecarlo.toml (true plant and disturbance
    amplitudes U(+-20 %)), 2 workers, every run written to a temporary store."""
    mc = (ROOT / "experiments" / "robust-montecarlo.toml").read_text()
    random_part = mc[mc.index("[sweep.random]"):]
    random_part = random_part.replace("samples = 200", f"samples = {n}")
    work = tempfile.mkdtemp(prefix="fjrun-sweep-p-")
    spec = Path(work) / "robust-proposed-mc.toml"
    spec.write_text(path("robust-proposed").read_text() + "\n" + random_part)
    cmd = [FJRUN, "sweep", str(spec), "--workers", "2", "--store", str(Path(work) / "store")]
    label = "paper-robust-proposed.toml settings"
    if rtol is not None:
        cmd += ["--set", f"sim.rtol={rtol}", "--set", f"sim.atol={rtol * 1e-2}"]
        label = f"ros34pw2 rtol {rtol:g}"
    try:
        t0 = time.perf_counter()
        p = subprocess.run(cmd, capture_output=True, text=True)
        t = time.perf_counter() - t0
    finally:
        shutil.rmtree(work, ignore_errors=True)
    if p.returncode == 0:
        print(f"| `fjrun sweep --workers 2`, {n} robust proposed runs ({label}, "
              f"Parquet written) | {t:.1f} | {t / n * 2e3:.0f} per worker | "
              f"{t / n * 1000:.0f} | |", flush=True)
    else:
        print(f"| fjrun sweep (proposed) failed (rc {p.returncode}): "
              f"{p.stderr.strip()[-200:]} | | | | |")


def machine() -> None:
    print("## Machine\n")
    print(f"- {platform.platform()}, Python {platform.python_version()}, "
          f"os.cpu_count() = {os.cpu_count()}")
    try:
        import numba
        import scipy
        print(f"- numpy {np.__version__}, scipy {scipy.__version__}, numba {numba.__version__}")
    except ImportError:
        pass
    try:
        load = os.getloadavg()
        print(f"- load average at start: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    except OSError:
        pass
    print()


def main() -> None:
    quick = "--quick" in sys.argv
    repeats = 3 if quick else 7
    machine()
    paper_table(repeats)
    refinement(repeats)
    other_methods(repeats)
    cli_end_to_end(3 if quick else 5)
    mc_accuracy(8 if quick else 30)
    monte_carlo(40 if quick else 200, 100 if quick else 1000)


if __name__ == "__main__":
    main()
