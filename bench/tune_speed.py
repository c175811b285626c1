"""Wall time of 100 tuning trials of DSC on the paper's robust benchmark (10 s runs).

    python bench/tune_speed.py [--trials 100] [--workers 2]

A fresh store in a temporary folder each time (no cache hits), the four DSC
gains eta1..eta4 log-uniform over [v/10, 10 v] of the paper's gains, objective
ITAE, TPE seed 0; prints the wall time of the whole command (pool start-up and
the best trial's full rerun included) for the given workers and in process.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PARAMS = ["controller.eta1=log:0.5..50", "controller.eta2=log:4.5..450",
          "controller.eta3=log:2.5..250", "controller.eta4=log:0.5..50"]


def once(trials: int, workers: int) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        args = [sys.executable, "-m", "fjrun", "tune",
                str(ROOT / "experiments" / "paper-robust-dsc.toml"), "--trials", str(trials),
                "--workers", str(workers), "--store", tmp, "--json"]
        for p in PARAMS:
            args += ["--param", p]
        t0 = time.perf_counter()
        subprocess.run(args, check=True, capture_output=True)
        return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    once(2, 1)  # compiled kernels loaded into the cache, not timed
    for w in (a.workers, 1):
        print(f"{a.trials} trials, {w} worker(s): {once(a.trials, w):.1f} s wall")


if __name__ == "__main__":
    main()
