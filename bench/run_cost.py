"""Whole-run time of the four paper experiments (``simulate(spec)``, no store), for A/B
comparisons against another checkout.

    python bench/run_cost.py [ROOT] [--repeats N]

Build, integration, signals, table and metrics included; compile caches warm (one
untimed run first). Prints the minimum over repeats in ms per experiment. ROOT
(default: this checkout) may be another fjrun checkout, e.g. an export of an older
commit: run both back to back and alternate, the machine is shared.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("root", nargs="?", default=str(Path(__file__).resolve().parents[1]))
ap.add_argument("--repeats", type=int, default=5)
args = ap.parse_args()
ROOT = Path(args.root).resolve()
sys.path.insert(0, str(ROOT))

from fjrun.simulation import simulate  # noqa: E402
from fjrun.spec import load_spec  # noqa: E402

NAMES = ("nominal-dsc", "nominal-proposed", "robust-dsc", "robust-proposed")


def main() -> None:
    out = {}
    for name in NAMES:
        spec = load_spec(ROOT / "experiments" / f"paper-{name}.toml")
        simulate(spec, use_cache=False)
        best = float("inf")
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            simulate(spec, use_cache=False)
            best = min(best, time.perf_counter() - t0)
        out[name] = best * 1e3
    print(ROOT, " ".join(f"{k}: {v:.0f} ms" for k, v in out.items()))


if __name__ == "__main__":
    main()
