"""Instructions of a whole simulate() call, 1 kHz sampled-data loop against the
continuous one, counted by valgrind's callgrind (load-independent; the companion
of bench/sampled_speed.py, whose wall times move by tens of percent on a shared
machine).

    python bench/sampled_instr.py [--repeat 3]

For each of the paper's nominal runs (10 s): the continuous loop with the paper's
solver (ros34pw2, rtol 1e-4, atol 1e-6) and the 1 kHz euler-discretised loop under
rk4 at one step per sample (the recommended sampled setting, docs/implementation.md).
Instrumentation is switched on only around ``--repeat`` calls of ``simulate(spec)``
(build, integration, signals, metrics, table; no store), after a warm call, with
the helper of bench/rhs_instr.py. Prints Ir per call and the ratio. Everything the
call runs is counted, Python included. Takes a few minutes.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from rhs_instr import callgrind_dumps  # noqa: E402

CASES = {
    "continuous": ["sim.rtol=1e-4", "sim.atol=1e-6"],
    "1kHz-rk4": ["implementation.rate_hz=1000", "sim.method='rk4'", "sim.substeps=1"],
}


def child(repeat: int, lib: str) -> None:
    import fjrun
    from fjrun.simulation import simulate
    from fjrun.spec import load_spec

    paper = Path(fjrun.__file__).parent / "paper"
    cg = ctypes.CDLL(lib)
    for ctrl in ("dsc", "proposed"):
        for name, over in CASES.items():
            spec = load_spec(paper / f"paper-nominal-{ctrl}.toml", over)
            simulate(spec)  # compiled and warm before counting
            cg.cg_start()
            for _ in range(repeat):
                simulate(spec)
            cg.cg_stop(f"{ctrl}/{name}".encode())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--child", metavar="LIB", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        child(a.repeat, a.child)
        return
    counts = {label: total // a.repeat for label, total in callgrind_dumps(
        [__file__, "--repeat", str(a.repeat)], dict(os.environ)).items()}
    print("| controller | continuous ros34pw2 [MIr] | 1 kHz rk4 [MIr] | ratio |")
    print("|---|---|---|---|")
    for ctrl in ("dsc", "proposed"):
        c, s = counts[f"{ctrl}/continuous"], counts[f"{ctrl}/1kHz-rk4"]
        print(f"| {ctrl} | {c / 1e6:.1f} | {s / 1e6:.1f} | {s / c:.2f} |")


if __name__ == "__main__":
    main()
