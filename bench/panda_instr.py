"""Instructions of one Panda proposed run, counted by callgrind, per checkout.

    python bench/panda_instr.py ROOT [ROOT ...] [--t-end 2] [--set KEY=VALUE ...]

The load-independent companion of ``bench/multijoint.py --only panda``: on a
shared machine the CPU time of the same run moves by tens of percent between
processes, an instruction count does not. For each fjrun checkout ROOT, a child
process under callgrind (instrumentation off, switched on around the run only;
bench/rhs_instr.py's helper) runs ``experiments/panda-proposed.toml`` with
``adaptation_gains = "normalised"`` (the stable surrogate loop; ``--set`` adds
overrides) once to warm up over 0.05 s, then counts ``simulate`` over
``--t-end`` seconds and, separately, the integrator call alone (``ros34pw2`` as
``simulate`` calls it). Prints both in millions of instructions (MIr), with the
solver statistics, so that two checkouts compare at equal work. Every ROOT's
compile cache must be warm (run the file once with it), or the compile is
counted too. Needs valgrind (with its headers) and a C compiler; about 15 min of
CPU per ROOT at --t-end 1 on a 2 GHz Xeon, most of it valgrind's start-up.

Measured (--t-end 1, simulate / ros34pw2 MIr): 6dcdf2d 907.1 / 799.1; with the
mass_and_bias memo (bac64d8) 869.5 / 764.4.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from rhs_instr import callgrind_dumps  # noqa: E402

BASE = ['controller.adaptation_gains="normalised"']


def child(root: Path, t_end: float, sets: list[str], lib: str, out: str) -> None:
    sys.path.insert(0, str(root))
    import numpy as np

    from fjrun.build import build
    from fjrun.simulation import HOLD, JAC_AGE, output_grid, simulate
    from fjrun.solvers.rosenbrock import JAC_MODES, ros34pw2
    from fjrun.spec import load_spec

    path = root / "experiments" / "panda-proposed.toml"
    over = BASE + sets
    simulate(load_spec(path, over + ["sim.t_end=0.05"]))  # warm: imports, first calls
    spec = load_spec(path, over + [f"sim.t_end={t_end}"])
    cg = ctypes.CDLL(lib)
    cg.cg_start()
    r = simulate(spec)
    cg.cg_stop(b"simulate")
    p = build(spec)
    sim = spec.sim
    T = output_grid(sim.t_end, sim.dt_out)
    args = (p.x0, T, np.zeros(0), sim.rtol, p.atol, float(T[-1] - T[0]), sim.max_abs_state,
            50_000_000, JAC_AGE, HOLD, JAC_MODES[sim.jacobian])
    if hasattr(p, "jac_groups"):  # the rank-one column groups (later checkouts)
        args += (p.jac_groups,)
    args += p.args
    cg.cg_start()
    ros34pw2(*args)
    cg.cg_stop(b"ros34pw2")
    stats = {k: v for k, v in r.stats.items() if isinstance(v, int)}
    Path(out).write_text(json.dumps({"stats": stats, "itae": r.metrics["itae"]}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("roots", nargs="*", default=[str(Path(__file__).resolve().parents[1])])
    ap.add_argument("--t-end", type=float, default=2.0)
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--child", metavar="LIB", help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        child(Path(a.roots[0]).resolve(), a.t_end, a.sets, a.child, a.out)
        return
    for root in (Path(r).resolve() for r in a.roots):
        env = dict(os.environ, PYTHONPATH=str(root))
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "result.json"
            args = [__file__, str(root), "--t-end", str(a.t_end), "--out", str(out)]
            for s in a.sets:
                args += ["--set", s]
            counts = callgrind_dumps(args, env)
            res = json.loads(out.read_text())
        st = res["stats"]
        print(f"{root}: simulate {counts['simulate'] / 1e6:.1f} MIr, ros34pw2 "
              f"{counts['ros34pw2'] / 1e6:.1f} MIr (t_end {a.t_end} s; nfev {st.get('nfev')}, "
              f"steps {st.get('naccept')} + {st.get('nreject')} rejected, LU {st.get('nlu')}, "
              f"ITAE {res['itae']:.9g})", flush=True)


if __name__ == "__main__":
    main()
