"""Whether two fjrun checkouts give the same runs, bit for bit.

    python bench/bit_identity.py OTHER_ROOT [--root ROOT] [--runs NAME ...]

Runs each experiment file (``experiments/NAME.toml``, default: the four paper
experiments, two-link nominal proposed, two-link robust DSC and Panda DSC) with
its own settings in a child process per checkout (ROOT defaults to this one;
OTHER_ROOT is, e.g., a ``git worktree`` of an older commit; each checkout gets
its own numba cache under the temporary folder) and prints one line per run:
whether the time series are equal (``DataFrame.equals``), the largest difference
over the shared columns relative to each column's scale, the ITAE of both and
their right-hand side calls, and the metrics that differ.
"""

from __future__ import annotations

import argparse
import os
import pickle
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RUNS = ["paper-nominal-proposed", "paper-robust-proposed", "paper-nominal-dsc",
        "paper-robust-dsc", "two-link-nominal-proposed", "two-link-robust-dsc", "panda-dsc"]
CHILD = r"""
import pickle, sys
root, out, names = sys.argv[1], sys.argv[2], sys.argv[3:]
sys.path.insert(0, root)
from fjrun.spec import load_spec
from fjrun.simulation import simulate
runs = {}
for name in names:
    r = simulate(load_spec(f"{root}/experiments/{name}.toml"))
    runs[name] = (r.timeseries, r.metrics, r.stats)
pickle.dump(runs, open(out, "wb"))
"""


def runs_of(root: Path, names: list[str], tmp: Path) -> dict:
    out = tmp / f"{abs(hash(str(root)))}.pkl"
    env = dict(os.environ, PYTHONPATH=str(root), FJRUN_NO_PLUGINS="1",
               NUMBA_CACHE_DIR=str(tmp / f"numba-{abs(hash(str(root)))}"))
    subprocess.run([sys.executable, "-c", CHILD, str(root), str(out), *names], env=env,
                   check=True, cwd=tmp)
    with open(out, "rb") as f:
        return pickle.load(f)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("other", type=Path)
    ap.add_argument("--root", type=Path, default=ROOT)
    ap.add_argument("--runs", nargs="+", default=RUNS)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        mine = runs_of(a.root.resolve(), a.runs, Path(tmp))
        theirs = runs_of(a.other.resolve(), a.runs, Path(tmp))
    for name in a.runs:
        (ta, ma, sa), (tb, mb, sb) = theirs[name], mine[name]
        cols = [c for c in ta.columns if c in tb.columns]
        rel = max(float(np.nanmax(np.abs(ta[c].to_numpy() - tb[c].to_numpy()))
                        / (np.nanmax(np.abs(ta[c].to_numpy())) or 1.0)) for c in cols)
        moved = sorted(k for k in ma if k in mb and ma[k] != mb[k]
                       and not (ma[k] != ma[k] and mb[k] != mb[k]))
        print(f"{name}: equal {ta.equals(tb)}, shared columns max rel diff {rel:.3g}, "
              f"ITAE {ma['itae']!r} / {mb['itae']!r}, rhs calls {sa.get('nfev')} / "
              f"{sb.get('nfev')}, metrics that differ: {moved or 'none'}")


if __name__ == "__main__":
    main()
