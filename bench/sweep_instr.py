"""Instructions per sweep point (robust proposed Monte Carlo), counted by callgrind.

    python bench/sweep_instr.py ROOT [ROOT ...] [--points N]

The load-independent companion of bench/sweep_ab.py: on a shared machine the
wall time of the same sweep moves by tens of percent between rounds, an
instruction count does not. For each fjrun checkout ROOT, a child process expands
paper-robust-proposed.toml with the random table of robust-montecarlo.toml (true
plant and disturbance amplitudes U(+-20 %)), runs one point to warm up, then
counts the instructions of ``fjrun.sweep.run_point`` (simulate and write the run
file, what a sweep worker does per point) over the next N points, and the part
spent in ``simulate`` alone. Prints per point: all, simulate, the rest (table,
metrics, store write). Every ROOT's compile cache must be warm (run a sweep or
bench/sweep_ab.py with it once), or the compile is counted too. Needs valgrind
(with its headers) and a C compiler; about 1 min per point and ROOT on this machine.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import sys
import tempfile
import time
import tomllib
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from rhs_instr import callgrind_dumps  # noqa: E402


def child(root: Path, points: int, lib: str) -> None:
    sys.path.insert(0, str(root))
    from fjrun import simulation, sweep

    exp = root / "experiments"
    mc = (exp / "robust-montecarlo.toml").read_text()
    table = mc[mc.index("[sweep.random]"):].replace("samples = 200", f"samples = {points + 1}")
    data = tomllib.loads((exp / "paper-robust-proposed.toml").read_text() + "\n" + table)
    _, pts = sweep.expand(data)
    specs = [p.spec.model_dump(mode="json") for p in pts]
    store = tempfile.mkdtemp(prefix="fjrun-cg-")
    sweep.run_point(specs[0], store)  # warm: imports, first-call costs
    cg = ctypes.CDLL(lib)
    cg.cg_start()
    for d in specs[1:]:
        sweep.run_point(d, store)
    cg.cg_stop(b"run_point")
    from fjrun.spec import Experiment

    exps = [Experiment.model_validate(d) for d in specs[1:]]
    cg.cg_start()
    for e in exps:
        simulation.simulate(e)
    cg.cg_stop(b"simulate")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("roots", nargs="+")
    ap.add_argument("--points", type=int, default=3)
    ap.add_argument("--child", metavar="LIB", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        child(Path(a.roots[0]).resolve(), a.points, a.child)
        return
    for r in a.roots:
        root = Path(r).resolve()
        t = time.perf_counter()
        env = dict(os.environ, PYTHONPATH=str(root))
        c = callgrind_dumps([__file__, str(root), "--points", str(a.points)], env)
        per = {k: v / a.points / 1e6 for k, v in c.items()}
        print(f"{root}: per point {per['run_point']:.1f} MIr (simulate {per['simulate']:.1f}, "
              f"rest {per['run_point'] - per['simulate']:.1f}); {time.perf_counter() - t:.0f} s",
              flush=True)


if __name__ == "__main__":
    main()
