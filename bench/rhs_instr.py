"""Instructions per closed-loop evaluation (compiled), counted by valgrind's callgrind.

    python bench/rhs_instr.py [ROOT] [--points N]

The load-independent companion of bench/rhs_cost.py (same cases, same perturbed
states): wall time on a shared machine varies by tens of percent, an instruction
count does not. Runs this script under ``valgrind --tool=callgrind`` with
instrumentation off, switches it on only around ``loop_on_grid`` (``signals_on_grid``
in older checkouts) over 1 and over 1 + N states (a small C helper with callgrind's client requests, compiled
with ``cc`` into a temporary folder), and prints (Ir(1 + N) - Ir(1)) / N per case:
the call's fixed overhead cancels. ROOT (default: this checkout) may be another
fjrun checkout, e.g. an export of an older commit (its compile cache must be warm,
or the compile is counted too: run bench/rhs_cost.py ROOT once first).
Needs valgrind (with its headers) and a C compiler; takes minutes (20 on a loaded machine).

Measured (--points 1000, Ir per evaluation; open-loop, dsc, robust-dsc, robust-proposed):
00231b3 (before the blocks redesign) 1660, 2368, 2670, 5875; 878089b (redesign) 2024,
2994, 3369, 7369; block kernels without reference counting 1537, 2305, 2679, 6750.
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

HELPER = r"""
#include <valgrind/callgrind.h>
void cg_start(void) { CALLGRIND_ZERO_STATS; CALLGRIND_START_INSTRUMENTATION; }
void cg_stop(const char *name) { CALLGRIND_DUMP_STATS_AT(name); CALLGRIND_STOP_INSTRUMENTATION; }
"""


def callgrind_dumps(script_args: list[str], env: dict[str, str]) -> dict[str, int]:
    """Run ``python *script_args --child LIB`` under callgrind with instrumentation
    off (LIB: the HELPER above, compiled with ``cc``); each ``cg_stop(label)`` of the
    child dumps the instructions counted since its ``cg_start()``. Returns
    {label: instructions}."""
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "cgctl.c"
        src.write_text(HELPER)
        lib = Path(tmp) / "libcgctl.so"
        subprocess.run(["cc", "-O2", "-shared", "-fPIC", "-o", str(lib), str(src)], check=True)
        subprocess.run(
            ["valgrind", "--tool=callgrind", "--instr-atstart=no",
             f"--callgrind-out-file={tmp}/cg.out", sys.executable, *script_args,
             "--child", str(lib)],
            check=True, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        counts: dict[str, int] = {}
        for f in Path(tmp).glob("cg.out*"):
            text = f.read_text(errors="replace")
            desc = re.search(r"^desc: Trigger: Client Request: (\S+)$", text, re.M)
            total = re.search(r"^(?:summary|totals): (\d+)", text, re.M)
            if desc and total:
                counts[desc.group(1)] = int(total.group(1))
        return counts


def child(root: Path, points: int, lib: str) -> None:
    sys.path.insert(0, str(root))
    import numpy as np

    from fjrun.build import build
    from fjrun.simulation import output_grid
    from fjrun.spec import load_spec, spec_from_dict

    if (root / "fjrun" / "blocks").is_dir():
        from fjrun.blocks import loop as _loop

        # a full evaluation (signals_on_grid skips the plant since it became the table's)
        signals_on_grid = getattr(_loop, "loop_on_grid", _loop.signals_on_grid)
    else:  # fjrun before the blocks redesign (an editable install may supply fjrun.blocks)
        from fjrun.blocks.loop import signals_on_grid
    cg = ctypes.CDLL(lib)
    cases = {
        "open-loop": spec_from_dict({"name": "x", "controller": {"kind": "open-loop"}}),
        "dsc": spec_from_dict({"name": "x", "controller": {"kind": "dsc"}}),
        "robust-dsc": load_spec(root / "experiments" / "paper-robust-dsc.toml"),
        "robust-proposed": load_spec(root / "experiments" / "paper-robust-proposed.toml"),
    }
    T = output_grid(10.0, 0.001)[: points + 1]
    for name, spec in cases.items():
        p = build(spec)
        rng = np.random.default_rng(0)
        X = np.ascontiguousarray(p.x0[None, :] + 0.01 * rng.normal(size=(T.size, p.x0.size)))
        signals_on_grid(T, X, *p.args)  # warm (and compiled) before counting
        for m in (1, T.size):
            Tm, Xm = T[:m].copy(), X[:m].copy()
            cg.cg_start()
            signals_on_grid(Tm, Xm, *p.args)
            cg.cg_stop(f"{name}:{m}".encode())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root", nargs="?", default=str(Path(__file__).resolve().parents[1]))
    ap.add_argument("--points", type=int, default=2000)
    ap.add_argument("--child", metavar="LIB", help=argparse.SUPPRESS)
    a = ap.parse_args()
    root = Path(a.root).resolve()
    if a.child:
        child(root, a.points, a.child)
        return
    env = dict(os.environ, PYTHONPATH=str(root))
    counts: dict[str, dict[int, int]] = {}
    for label, total in callgrind_dumps(
            [__file__, str(root), "--points", str(a.points)], env).items():
        name, m = label.rsplit(":", 1)
        counts.setdefault(name, {})[int(m)] = total
    out = []
    for name, c in counts.items():
        (m1, i1), (m2, i2) = sorted(c.items())
        out.append(f"{name}: {(i2 - i1) / (m2 - m1):.0f} Ir")
    print(root, " ".join(out))


if __name__ == "__main__":
    main()
