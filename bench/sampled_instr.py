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
import re
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from rhs_instr import HELPER  # noqa: E402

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
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "cgctl.c"
        src.write_text(HELPER)
        lib = Path(tmp) / "libcgctl.so"
        subprocess.run(["cc", "-O2", "-shared", "-fPIC", "-o", str(lib), str(src)], check=True)
        subprocess.run(
            ["valgrind", "--tool=callgrind", "--instr-atstart=no",
             f"--callgrind-out-file={tmp}/cg.out", sys.executable, __file__,
             "--repeat", str(a.repeat), "--child", str(lib)],
            check=True, env=dict(os.environ), stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL)
        counts: dict[str, int] = {}
        for f in Path(tmp).glob("cg.out*"):
            text = f.read_text(errors="replace")
            desc = re.search(r"^desc: Trigger: Client Request: (\S+)$", text, re.M)
            total = re.search(r"^(?:summary|totals): (\d+)", text, re.M)
            if desc and total:
                counts[desc.group(1)] = int(total.group(1)) // a.repeat
    print("| controller | continuous ros34pw2 [MIr] | 1 kHz rk4 [MIr] | ratio |")
    print("|---|---|---|---|")
    for ctrl in ("dsc", "proposed"):
        c, s = counts[f"{ctrl}/continuous"], counts[f"{ctrl}/1kHz-rk4"]
        print(f"| {ctrl} | {c / 1e6:.1f} | {s / 1e6:.1f} | {s / c:.2f} |")


if __name__ == "__main__":
    main()
