"""Per-call cost of the compiled rigid-body dynamics (fjrun.dynamics.tree) against Pinocchio.

For n = 1, 2, 3 (planar arms) and 7 (Panda): time of one D(q) + C(q, v) v + G(q)
evaluation, compiled (a numba loop over many states, so that Python's call
overhead is not counted: this is the cost inside a compiled right-hand side),
the same three calls from Python (dispatch included), and Pinocchio's Python
calls pin.crba + pin.nonLinearEffects + pin.computeGeneralizedGravity. Prints
ratios against Pinocchio measured in the same process. Times are process CPU
time (best of 5), so that other work on a shared machine does not count.

    python bench/dynamics.py

Measured 2026-12-16 on the shared 2-core machine under heavy load (load average
9-12; a plain numba sin() loop ran at 30 ns a call, 2-3 x its usual cost, so read
these as upper bounds; rerun on a quiet machine for docs/performance.md):

| arm | compiled, in a loop [us] | compiled, from Python [us] | Pinocchio Python [us] | ratio |
|---|---|---|---|---|
| planar n=1 | 0.36 | 3.8 | 2.2 | 6.2 |
| planar n=2 | 0.83 | 6.0 | 3.1 | 3.7 |
| planar n=3 | 1.41 | 6.1 | 4.7 | 3.4 |
| panda n=7 | 3.96 | 10.4 | 6.9 | 1.7 |

Per kernel for n = 1 (same conditions): D 0.12 us, C v 0.17 us, G 0.17 us, of
which the joint rotation (sin, cos) 0.07 us. Before the RNEA and rotation helpers
were inlined (numba inline="always") the three took 1.14 us: a call between
compiled functions passing arrays cost ~150 ns. Inside a compiled right-hand side
the cost is the first column; it grows roughly linearly in n here (D is O(n^2)
for a serial arm, with a small constant).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fjrun._jit import jit  # noqa: E402
from fjrun.dynamics import coriolis, gravity, mass_matrix, pack_planar, work_size  # noqa: E402


@jit
def _loop(fp, Q, V, n, reps, M, out, w):
    s = 0.0
    for r in range(reps):
        o = (r % (Q.shape[0] // n)) * n  # state r mod the number of states
        mass_matrix(fp, 0, Q, o, n, M, 0, w, 0)
        coriolis(fp, 0, Q, o, V, o, n, out, 0, w, 0)
        gravity(fp, 0, Q, o, n, out, n, w, 0)
        s += M[0] + out[0] + out[n]
    return s


def arms():
    rng = np.random.default_rng(0)
    out = []
    for n in (1, 2, 3):
        m, l = rng.uniform(0.5, 3, n), rng.uniform(0.2, 1, n)
        lc, I = 0.5 * l, rng.uniform(0.01, 0.2, n)
        from tests.reference.arms import planar_model

        out.append((f"planar n={n}", n, pack_planar(m, l, lc, I), planar_model(m, l, lc, I)))
    from fjrun.dynamics.urdf import pack_urdf
    from tests.reference.arms import panda_model

    out.append(("panda n=7", 7, pack_urdf("panda")[0], panda_model()))
    return out


def best(fn, reps, repeat=5):
    t = []
    for _ in range(repeat):
        t0 = time.process_time()  # CPU time of this process: the machine is shared
        fn()
        t.append(time.process_time() - t0)
    return min(t) / reps


def main():
    import pinocchio as pin

    print("| arm | compiled, in a loop [us] | compiled, from Python [us] | Pinocchio Python [us] "
          "| Pinocchio / compiled loop |")
    print("|---|---|---|---|---|")
    for label, n, fp, model in arms():
        data = model.createData()
        rng = np.random.default_rng(1)
        nq = 256
        Q = rng.uniform(-2, 2, nq * n)
        V = rng.uniform(-2, 2, nq * n)
        M = np.zeros(n * n)
        out = np.zeros(2 * n)
        w = np.zeros(work_size(n))
        reps = 50_000
        _loop(fp, Q, V, n, 10, M, out, w)  # compile
        t_loop = best(
            lambda fp=fp, Q=Q, V=V, n=n, M=M, out=out, w=w, reps=reps: _loop(fp, Q, V, n, reps, M, out, w),
            reps)
        q, v = Q[:n].copy(), V[:n].copy()
        pyreps = 5_000

        def from_python(fp=fp, q=q, v=v, n=n, M=M, out=out, w=w, pyreps=pyreps):
            for _ in range(pyreps):
                mass_matrix(fp, 0, q, 0, n, M, 0, w, 0)
                coriolis(fp, 0, q, 0, v, 0, n, out, 0, w, 0)
                gravity(fp, 0, q, 0, n, out, n, w, 0)

        def pinocchio(model=model, data=data, q=q, v=v, pyreps=pyreps):
            for _ in range(pyreps):
                pin.crba(model, data, q)
                pin.nonLinearEffects(model, data, q, v)
                pin.computeGeneralizedGravity(model, data, q)

        t_py = best(from_python, pyreps)
        t_pin = best(pinocchio, pyreps)
        print(f"| {label} | {t_loop * 1e6:.3f} | {t_py * 1e6:.2f} | {t_pin * 1e6:.2f} "
              f"| {t_pin / t_loop:.1f} |", flush=True)


if __name__ == "__main__":
    main()
