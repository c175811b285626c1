"""The tuned comparison on the paper's robust benchmark under a 200 N m limit, and
stress against the Monte Carlo p95 on the paper's robust DSC box.

    python bench/tuned_comparison.py [--trials 100] [--workers 2] [--store DIR]

1. fjrun compare pd dsc backstepping proposed --scenario robust --tune N
   --set plant.tau_max=200 --constraint "torque_limit_fraction <= 0.05"
   (markdown table: every controller untuned and tuned at the same budget);
2. fjrun stress paper-robust-dsc.toml --box-from robust-montecarlo.toml
   --budget 200 --mc 200 (the worst plant found beside the p95 of the file's
   200 draws).
Prints both outputs and their wall times; a store folder keeps the runs (a
rerun is cache hits).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(args: list[str]) -> None:
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-m", "fjrun", *args], capture_output=True, text=True)
    print("$ fjrun " + " ".join(args))
    print(res.stdout.rstrip())
    if res.stderr.strip():
        print(res.stderr.rstrip())
    print(f"(exit {res.returncode}, {time.perf_counter() - t0:.1f} s wall)\n")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--store", default=None)
    ap.add_argument("--only", choices=("compare", "stress"), default=None)
    a = ap.parse_args()
    store = a.store or tempfile.mkdtemp(prefix="fjrun-bench-")
    if a.only in (None, "compare"):
        run(["compare", "pd", "dsc", "backstepping", "proposed", "--scenario", "robust",
             "--tune", str(a.trials), "--set", "plant.tau_max=200", "--constraint",
             "torque_limit_fraction <= 0.05", "--workers", str(a.workers), "--store", store,
             "--format", "markdown"])
    if a.only in (None, "stress"):
        run(["stress", str(ROOT / "experiments" / "paper-robust-dsc.toml"), "--box-from",
             str(ROOT / "experiments" / "robust-montecarlo.toml"), "--budget", "200",
             "--mc", "200", "--workers", str(a.workers), "--store", store])


if __name__ == "__main__":
    main()
