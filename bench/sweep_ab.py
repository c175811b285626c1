"""A/B of robust proposed sweeps between two fjrun checkouts, alternating.

    python bench/sweep_ab.py N ROOT_A ROOT_B [--rounds R]

Each round runs, for each checkout, ``python -m fjrun sweep`` over N points of
paper-robust-proposed.toml with the random table of robust-montecarlo.toml (true
plant and disturbance amplitudes U(+-20 %)), 2 local workers, a fresh temporary
store (Parquet written). Wall time per checkout and per 1000 runs. Alternating
the checkouts cancels most of a shared machine's drift.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def run(root: str, n: int) -> tuple[float, int, str]:
    exp = Path(root) / "experiments"
    mc = (exp / "robust-montecarlo.toml").read_text()
    random_part = mc[mc.index("[sweep.random]"):].replace("samples = 200", f"samples = {n}")
    work = tempfile.mkdtemp(prefix="fjrun-ab-")
    spec = Path(work) / "rp.toml"
    spec.write_text((exp / "paper-robust-proposed.toml").read_text() + "\n" + random_part)
    env = dict(os.environ, PYTHONPATH=root)
    t = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "fjrun", "sweep", str(spec), "--workers", "2",
                        "--store", str(Path(work) / "store")], env=env, capture_output=True,
                       text=True, cwd=work)
    t = time.perf_counter() - t
    shutil.rmtree(work, ignore_errors=True)
    return t, p.returncode, p.stderr[-300:]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("n", type=int)
    ap.add_argument("roots", nargs=2)
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    for _ in range(args.rounds):
        for root in args.roots:
            t, rc, err = run(root, args.n)
            tail = f" rc {rc}: {err}" if rc else ""
            print(f"{root}: {args.n} runs {t:.1f} s, {t / args.n * 1000:.0f} s per 1000{tail}",
                  flush=True)


if __name__ == "__main__":
    main()
