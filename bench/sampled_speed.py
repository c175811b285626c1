"""Cost of the sampled-data loop against the continuous one, same process.

Target: a 1 kHz sampled-data run costs at most
2 x the continuous run. For each of the paper's nominal runs (10 s) this times,
best of ``--repeat``: the continuous loop with the paper's solver (ros34pw2,
rtol 1e-4) and with dopri5 (the sampled loop's solver, same tolerances), and the
1 kHz sampled loop (euler and exact with dopri5; euler with rk4 at one and at ten
steps per sample, the fixed-step way a Simulink model with a 1 kHz Zero-Order Hold
runs it), and prints the ratios and each sampled run's ITAE against a tight one
(dopri5, rtol 1e-10, same discretisation). Wall time of simulate() (build,
integration, signals, metrics; no store).

    python bench/sampled_speed.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import fjrun
from fjrun.simulation import simulate
from fjrun.spec import load_spec

PAPER = Path(fjrun.__file__).parent / "paper"


def best(path, over, repeat):
    spec = load_spec(path, over)
    r = simulate(spec)  # compile / warm
    if repeat == 0:
        return None, r.stats.get("nfev"), r.metrics["itae"]
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        r = simulate(spec)
        times.append(time.perf_counter() - t0)
    return min(times), r.stats.get("nfev"), r.metrics["itae"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    tol = ["sim.rtol=1e-4", "sim.atol=1e-6"]
    print("| controller | loop | solver | wall [s] | nfev | ratio to continuous ros34pw2 | "
          "ratio to continuous dopri5 | ITAE | vs tight |")
    print("|---|---|---|---|---|---|---|---|---|")
    for ctrl in ("dsc", "proposed"):
        path = PAPER / f"paper-nominal-{ctrl}.toml"
        base_ros, nf_ros, _ = best(path, tol, args.repeat)
        base_dp, nf_dp, _ = best(path, tol + ["sim.method='dopri5'"], args.repeat)
        rows = [("continuous", "ros34pw2", base_ros, nf_ros, None, None),
                ("continuous", "dopri5", base_dp, nf_dp, None, None)]
        rate = ["implementation.rate_hz=1000"]
        for disc in ("euler", "exact"):
            d = [f"implementation.discretization='{disc}'"]
            _, _, tight = best(path, rate + d + ["sim.method='dopri5'", "sim.rtol=1e-10",
                                                 "sim.atol=1e-12"], 0)
            t, nf, itae = best(path, tol + ["sim.method='dopri5'"] + rate + d, args.repeat)
            rows.append((f"1 kHz {disc}", "dopri5", t, nf, itae, tight))
            if disc == "euler":
                for sub in (1, 10):
                    t, nf, itae = best(path, ["sim.method='rk4'", f"sim.substeps={sub}"] + rate
                                       + d, args.repeat)
                    rows.append((f"1 kHz {disc}", f"rk4, {sub} step(s)/sample", t, nf, itae,
                                 tight))
        for loop, solver, t, nf, itae, tight in rows:
            acc = "| |" if itae is None else f"| {itae:.6g} | {itae / tight - 1:+.1e} |"
            print(f"| {ctrl} | {loop} | {solver} | {t:.3f} | {nf} | {t / base_ros:.2f} | "
                  f"{t / base_dp:.2f} {acc}", flush=True)


if __name__ == "__main__":
    main()
