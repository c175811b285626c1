"""Cost of one closed-loop evaluation (compiled), per experiment, for A/B comparisons.

    .venv/bin/python bench/rhs_cost.py [ROOT]

Times ``loop_on_grid`` (``signals_on_grid`` in older checkouts: one ``closed_loop`` per
stored state) over 10001 perturbed states of the open-loop, DSC and the robust paper
experiments; prints the minimum over repeats in ns per evaluation. ROOT (default: this
checkout) may be another fjrun checkout, e.g. an export of an older commit, so that two
versions can be compared run after run on the same machine (the machine is shared:
alternate and take minima).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(sys.argv[1]).resolve() if len(sys.argv) > 1 else Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fjrun.build import build  # noqa: E402
from fjrun.simulation import output_grid  # noqa: E402
from fjrun.spec import load_spec, spec_from_dict  # noqa: E402

# (not try/except ImportError: an editable install of a newer fjrun may supply fjrun.blocks)
if (ROOT / "fjrun" / "blocks").is_dir():
    from fjrun.blocks import loop as _loop

    # a full evaluation: loop_on_grid where it exists (signals_on_grid skips the plant
    # since it became the table's), signals_on_grid before (then the full loop)
    signals_on_grid = getattr(_loop, "loop_on_grid", _loop.signals_on_grid)
else:  # fjrun before the blocks redesign
    from fjrun.blocks.loop import signals_on_grid


def main() -> None:
    cases = {
        "open-loop": spec_from_dict({"name": "x", "controller": {"kind": "open-loop"}}),
        "dsc": spec_from_dict({"name": "x", "controller": {"kind": "dsc"}}),
        "robust-dsc": load_spec(ROOT / "experiments" / "paper-robust-dsc.toml"),
        "robust-proposed": load_spec(ROOT / "experiments" / "paper-robust-proposed.toml"),
    }
    T = output_grid(10.0, 0.001)
    out = {}
    for name, spec in cases.items():
        p = build(spec)
        rng = np.random.default_rng(0)
        X = np.ascontiguousarray(p.x0[None, :] + 0.01 * rng.normal(size=(T.size, p.x0.size)))
        signals_on_grid(T, X, *p.args)
        best = min(_time(signals_on_grid, T, X, p.args) for _ in range(20))
        out[name] = best / T.size * 1e9
    print(ROOT, " ".join(f"{k}: {v:.0f} ns" for k, v in out.items()))


def _time(fn, T, X, args) -> float:
    t0 = time.perf_counter()
    fn(T, X, *args)
    return time.perf_counter() - t0


if __name__ == "__main__":
    main()
