"""Cost of the sampled-data loop against the continuous one, same process.

Target (issue: implementation effects): a 1 kHz sampled-data run costs at most
2 x the continuous run. For each of the paper's nominal runs (10 s) this times,
best of ``--repeat``: the continuous loop with the paper's solver (ros34pw2,
rtol 1e-4) and with dopri5 (the sampled loop's solver, same tolerances), and the
1 kHz sampled loop (euler and exact, dopri5), and prints the ratios. Wall time of
simulate() (build, integration, signals, metrics; no store).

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
    simulate(spec)  # compile / warm
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        r = simulate(spec)
        times.append(time.perf_counter() - t0)
    return min(times), r.stats.get("nfev")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    tol = ["sim.rtol=1e-4", "sim.atol=1e-6"]
    print("| controller | loop | solver | wall [s] | nfev | ratio to continuous ros34pw2 | "
          "ratio to continuous dopri5 |")
    print("|---|---|---|---|---|---|---|")
    for ctrl in ("dsc", "proposed"):
        path = PAPER / f"paper-nominal-{ctrl}.toml"
        base_ros, nf_ros = best(path, tol, args.repeat)
        base_dp, nf_dp = best(path, tol + ["sim.method='dopri5'"], args.repeat)
        rows = [("continuous", "ros34pw2", base_ros, nf_ros),
                ("continuous", "dopri5", base_dp, nf_dp)]
        for disc in ("euler", "exact"):
            t, nf = best(path, tol + ["sim.method='dopri5'", "implementation.rate_hz=1000",
                                      f"implementation.discretization='{disc}'"], args.repeat)
            rows.append((f"1 kHz {disc}", "dopri5", t, nf))
        for loop, solver, t, nf in rows:
            print(f"| {ctrl} | {loop} | {solver} | {t:.3f} | {nf} | {t / base_ros:.2f} | "
                  f"{t / base_dp:.2f} |", flush=True)


if __name__ == "__main__":
    main()
