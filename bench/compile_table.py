"""What compiles, and for how long, from an empty cache: one row per compiled unit.

    python bench/compile_table.py             # a fresh temporary cache, then the same warm

For the paper's four experiments, a sampled-data run, a two-link and a Panda run,
in that order, it times in one process with an empty numba cache (a temporary
``NUMBA_CACHE_DIR`` and ``FJRUN_CACHE_DIR``):

- each block's C entry points (``fjrun.blocks.abi.addresses``: the block's
  kernels compiled into its own cached entry points);
- each outermost numba compile of the loop, the solvers and the signal table,
  as numba's event API (``numba.core.event``, ``numba:compile``) reports it;

then the same sequence in a second process on the now warm cache (what is loaded,
not compiled). Prints markdown tables for docs/performance.md.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RUNS = [
    ("paper-nominal-dsc", []),
    ("paper-nominal-proposed", []),
    ("paper-robust-dsc", []),
    ("paper-robust-proposed", []),
    ("paper-robust-dsc", ["implementation.rate_hz=1000"]),
    ("two-link-nominal-dsc", ["sim.t_end=1.0"]),
    ("panda-dsc", ["sim.t_end=1.0"]),
]

CHILD = r"""
import json, sys, time
from numba.core import event
from fjrun.blocks import abi

rows = []
depth = [0]
starts = []


class Outermost(event.Listener):
    def on_start(self, ev):
        depth[0] += 1
        starts.append((time.perf_counter(), ev.data["dispatcher"]))

    def on_end(self, ev):
        depth[0] -= 1
        t0, disp = starts.pop()
        if depth[0] == 0:
            f = disp.py_func
            rows.append((f"{f.__module__}.{f.__qualname__}", time.perf_counter() - t0))


event.register("numba:compile", Outermost())
_addresses = abi.addresses


def timed(stage, module):
    key = (stage, module.__name__, False)
    fresh = key not in abi._addresses
    t0 = time.perf_counter()
    got = _addresses(stage, module)
    if fresh:
        rows.append((f"{stage} block {module.__name__}", time.perf_counter() - t0))
    return got


abi.addresses = timed
from fjrun.spec import load_spec
from fjrun.simulation import simulate

out = []
for name, sets in json.loads(sys.argv[1]):
    t0 = time.perf_counter()
    simulate(load_spec(f"experiments/{name}.toml", sets))
    out.append({"run": " ".join([name, *sets]), "s": time.perf_counter() - t0,
                "units": list(rows)})
    rows.clear()
print(json.dumps(out))
"""


def child(env) -> list[dict]:
    out = subprocess.run([sys.executable, "-c", CHILD, json.dumps(RUNS)], cwd=ROOT, env=env,
                         capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(out.stderr[-3000:])
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, NUMBA_CACHE_DIR=f"{tmp}/numba", FJRUN_CACHE_DIR=f"{tmp}/abi",
                   PYTHONPATH=str(ROOT))
        env.pop("FJRUN_NO_JIT", None)
        t0 = time.perf_counter()
        cold = child(env)
        t_cold = time.perf_counter() - t0
        t0 = time.perf_counter()
        warm = child(env)
        t_warm = time.perf_counter() - t0
    print("| run | first (empty cache) [s] | compiled: unit (s) | warm process [s] |")
    print("|---|---|---|---|")
    for c, w in zip(cold, warm, strict=True):
        units = "; ".join(f"{u} ({s:.1f})" for u, s in c["units"] if s >= 0.05) or "nothing"
        print(f"| {c['run']} | {c['s']:.1f} | {units} | {w['s']:.2f} |")
    print(f"\nwhole cold process {t_cold:.1f} s, warm process {t_warm:.1f} s "
          f"(imports and cache loads included)")


if __name__ == "__main__":
    main()
