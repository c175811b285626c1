"""The surrogate adaptation loop on a planar two-link arm, measured with the
independent NumPy + Pinocchio reference (tests/reference/closed_loop.py), not fjrun.

Planar two-link arm, Pelican rigid parameters (Kelly, Santibanez and Loria 2005),
k = [10, 1] N m/rad, J = [0.1, 0.005] kg m^2, q_ld = (sin t, 0.5 sin t), nominal
plant, the paper's gains, 5 diagonal RBF nodes of width 10, 3 s, scipy Radau at
rtol 1e-6, atol 1e-8. Prints a markdown table, one row per setting: ITAE per joint,
max |e_2| over t in [2, 3] s, Radau's wall time and right-hand-side evaluations.

    python bench/two_link_surrogate_reference.py [row ...]     rows: surrogate true off surrogate-300-10

Measured with this script (2026-12-16; an earlier independent implementation's
numbers in brackets):

| setting | ITAE joint 1 | ITAE joint 2 | max error joint 2, second 3 |
|---|---|---|---|
| surrogate reading, F_l = 1200 (paper) | 0.1014 [0.100] | 1.194 [1.185] | 0.40 [0.40] rad |
| true-velocity reading, F_l = 1200 | 0.003927 [0.0039] | 0.002119 [0.0021] | 0.00039 [0.0004] rad |
| networks off | 0.003927 [0.0039] | 0.002119 [0.0021] | 0.00039 [0.0004] rad |
| surrogate, F_l = [300, 10] | 0.003927 [0.0039] | 0.002119 [0.0021] | 0.00039 [0.0004] rad |

The ringing surrogate row is the expensive one (94 729 right-hand sides against
about 2 300 for the others); its ITAE differs from the bracketed numbers by 1.4 %
(joint 1) and 0.8 % (joint 2); at rtol 1e-5 the same row gives 0.1012, 1.191,
0.41 rad (55 675 right-hand sides), so the tolerance moves it by about 0.2 %: the
remaining 1 % is not explained by the integration tolerance.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.reference.closed_loop import pelican_loop  # noqa: E402

ROWS = {
    "surrogate": ("surrogate reading, F_l = 1200 (paper)", dict()),
    "true": ("true-velocity reading, F_l = 1200", dict(reading="true")),
    "off": ("networks off", dict(rbf_enabled=False)),
    "surrogate-300-10": ("surrogate, F_l = [300, 10]", dict(gains=dict(F_l=[300.0, 10.0]))),
}


def run(row: str, t_end: float = 3.0, rtol: float = 1e-6):
    label, kw = ROWS[row]
    loop = pelican_loop("proposed", **kw)
    t0 = time.perf_counter()
    sol = loop.solve(t_end, rtol=rtol, atol=1e-8)
    wall = time.perf_counter() - t0
    itae = loop.itae(sol)
    e = loop.errors(sol)
    win = sol.t >= t_end - 1.0 - 1e-12
    emax = np.abs(e[1, win]).max()
    return label, itae, emax, wall, sol.nfev


if __name__ == "__main__":
    rows = sys.argv[1:] or list(ROWS)
    print("| setting | ITAE joint 1 | ITAE joint 2 | max error joint 2, second 3 | Radau wall, nfev |")
    print("|---|---|---|---|---|")
    for row in rows:
        label, itae, emax, wall, nfev = run(row)
        print(f"| {label} | {itae[0]:.4g} | {itae[1]:.4g} | {emax:.2g} rad | {wall:.1f} s, {nfev} |",
              flush=True)
