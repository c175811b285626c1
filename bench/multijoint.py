"""Multi-joint performance, ratios measured in one process (process CPU time).

1. Two-link robust proposed: fjrun (compiled loop, ros34pw2) against the NumPy +
   Pinocchio right-hand side integrated by scipy Radau (tests/reference/closed_loop.py,
   what a user would write), at equal accuracy: both are compared with a tight
   fjrun solution (dopri5, rtol 1e-10) by the per-joint ITAE; fjrun's rtol is the
   loosest of (1e-4, 1e-5, 1e-6, 1e-7) whose ITAE error is at most the reference's.
2. Panda proposed, 10 s, the benchmark file's solver (ros34pw2 rtol 1e-4, atol 1e-6,
   the torque filter tau_f at 1e-4 N m), against the same file with every state at
   atol 1e-6, alternated (`--only panda`).
3. Cost of one closed-loop evaluation against n (planar n = 1, 2, 3; Panda n = 7),
   proposed and standard DSC, through the compiled loop_on_grid loop.

    PYTHONPATH=. python bench/multijoint.py [--t-end 2] [--reading true|surrogate] [--skip-panda]
    PYTHONPATH=. python bench/multijoint.py --only speed|panda|cost|margin

Prints, per section: the reference's and fjrun's CPU times and ITAE errors per rtol
and the ratio at equal accuracy; the Panda's CPU times per run (shipped and uniform
tolerances) and their median ratio; a table of microseconds per closed-loop
evaluation against n; the surrogate-loop margin per joint at the initial state.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

ROOT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "fjrun", "paper")


def cpu(fn):
    t = time.process_time()
    out = fn()
    return out, time.process_time() - t


def spec(name, over=()):
    from fjrun.spec import load_spec

    return load_spec(os.path.join(ROOT, f"{name}.toml"), list(over))


def itae(result):
    m = result.metrics
    n = result.problem.n
    return np.array([m[f"itae_{i}"] for i in range(1, n + 1)])


def two_link_speed(t_end: float, reading: str) -> None:
    from fjrun.simulation import simulate
    from tests.reference.closed_loop import pelican_loop

    base = [f"sim.t_end={t_end}", f'controller.adaptation_error="{reading}"']
    s = spec("two-link-robust-proposed", base)
    tight = itae(simulate(spec("two-link-robust-proposed", base + [
        'sim.method="dopri5"', "sim.rtol=1e-10", "sim.atol=1e-12"]), None))
    p = s.plant
    a = p.actual
    scale = 1.1
    assert np.allclose(a.k, scale * np.array(p.k)) and np.allclose(a.m, scale * np.array(p.m))
    dist_l = [(t.joint - 1, t.amplitude, t.omega, t.phase) for t in s.disturbance.link]
    dist_r = [(t.joint - 1, t.amplitude, t.omega, t.phase) for t in s.disturbance.motor]
    loop = pelican_loop("proposed", k=p.k, J=p.J, true_scale=scale, reading=reading,
                        spans=s.controller.rbf.span.model_dump(), dist_link=dist_l,
                        dist_motor=dist_r)
    sol, t_ref = cpu(lambda: loop.solve(t_end, method="Radau", rtol=1e-6, atol=1e-8))
    err_ref = np.abs(loop.itae(sol) / tight - 1).max()
    print(f"two-link robust proposed, reading {reading}, {t_end} s; tight ITAE {tight}")
    print(f"  reference (NumPy + Pinocchio, scipy Radau rtol 1e-6): {t_ref:8.3f} s CPU, "
          f"ITAE error {err_ref:.1e}, {sol.nfev} rhs calls")
    simulate(s, None)  # warm (compile / cache load)
    chosen = None
    for rtol in (1e-4, 1e-5, 1e-6, 1e-7):
        over = base + [f"sim.rtol={rtol}", f"sim.atol={rtol * 1e-2}"]
        r, t_f = cpu(lambda over=over: simulate(spec("two-link-robust-proposed", over), None))
        err = np.abs(itae(r) / tight - 1).max()
        print(f"  fjrun ros34pw2 rtol {rtol:.0e}: {t_f:8.3f} s CPU, ITAE error {err:.1e}, "
              f"ratio {t_ref / t_f:6.1f} x")
        if chosen is None and err <= err_ref:
            chosen = (rtol, t_f, err)
    if chosen is not None:
        print(f"  at equal accuracy (fjrun rtol {chosen[0]:.0e}, error {chosen[2]:.1e} <= "
              f"{err_ref:.1e}): {t_ref / chosen[1]:.1f} x faster")
    else:
        print("  no fjrun rtol tried reached the reference's accuracy")


def panda_time(rounds: int = 3) -> None:
    """The shipped panda-proposed.toml (sim.atol_states: tau_f at 1e-4 N m) against the
    same file with every state at sim.atol = 1e-6 (sim.atol_states = {}), `simulate`
    end to end, alternated in this process, for three readings of the adaptation
    (the paper-gain run, the unstable surrogate loop, once)."""
    from fjrun.simulation import simulate

    readings = {
        "surrogate, adaptation_gains normalised": ['controller.adaptation_gains="normalised"'],
        "true (literal)": ['controller.adaptation_error="true"'],
        "surrogate, paper gains (the file as shipped)": [],
    }
    variants = (("shipped", []), ("uniform atol", ["sim.atol_states={}"]))
    for label, over in readings.items():
        simulate(spec("panda-proposed", over + ["sim.t_end=0.05"]), None)  # warm
        times = {name: [] for name, _ in variants}
        last = {}
        for _ in range(rounds if over else 1):
            for name, extra in variants:
                r, t = cpu(lambda o=over + extra: simulate(spec("panda-proposed", o), None))
                times[name].append(t)
                last[name] = r
        print(f"Panda proposed 10 s, {label}:")
        for name, _ in variants:
            r, st = last[name], last[name].stats
            print(f"  {name:12s}: {', '.join(f'{t:.2f}' for t in times[name])} s CPU, status "
                  f"{r.status}, steps {st['naccept']} (+{st['nreject']} rejected), rhs calls "
                  f"{st['nfev']}, LU {st['nlu']}, peak torque "
                  f"{r.metrics['peak_torque']:.4g} N m, ITAE {r.metrics['itae']:.6g}")
        ratio = np.median(times["uniform atol"]) / np.median(times["shipped"])
        print(f"  uniform / shipped (medians): {ratio:.2f} x")


def cost_per_n() -> None:
    from fjrun.blocks.loop import loop_on_grid
    from fjrun.build import build
    from tests.reference.closed_loop import PELICAN

    arms = {1: dict(m=[2.0], l=[1.0], lc=[1.0], I=[0.0])}
    arms[2] = {k: list(v) for k, v in PELICAN.items()}
    arms[3] = dict(m=[6.5, 2.0, 1.0], l=[0.26, 0.26, 0.2], lc=[0.1, 0.05, 0.1],
                   I=[0.12, 0.016, 0.005])
    print("cost of one closed-loop evaluation [us] (compiled, loop_on_grid over 20000 states)")
    print("  n | proposed | dsc")
    for n in (1, 2, 3, 7):
        row = []
        for ctrl in ("proposed", "dsc"):
            if n == 7:
                s = spec(f"panda-{ctrl}")
            else:
                plant = ", ".join(f"{k}={v}" for k, v in arms[n].items())
                s = spec(f"two-link-nominal-{ctrl}", [
                    f'plant={{kind="planar", {plant}, k={[10.0] * n}, J={[0.1] * n}}}',
                    "reference.terms=[]", "disturbance.link=[]", "disturbance.motor=[]"])
            p = build(s)
            K = 20000
            T = np.linspace(0, 1, K)
            X = np.repeat(p.x0[None, :], K, axis=0) + 1e-3 * np.random.default_rng(0).standard_normal(
                (K, p.x0.size))
            loop_on_grid(T[:10], X[:10], *p.args)  # warm
            best = np.inf
            for _ in range(5):
                _, t = cpu(lambda p=p, T=T, X=X: loop_on_grid(T, X, *p.args))
                best = min(best, t)
            row.append(best / K * 1e6)
        print(f"  {n} | {row[0]:8.2f} | {row[1]:6.2f}")


def margins() -> None:
    """The linear surrogate-loop condition per joint at the initial state:
    (h1 + kappa_l)(h1 kappa_l + d) > d c, d = (D^-1)_ii, c = F_l h1 |psi_l|^2; printed as
    the ratio left / right (stable if > 1). A reading of the loop, not a proof."""
    from fjrun.blocks.controllers.proposed import centres
    from fjrun.build import build

    for name in ("paper-nominal-proposed", "two-link-nominal-proposed", "panda-proposed"):
        s = spec(name)
        p = build(s)
        c = s.controller
        n = p.n
        x0 = p.x0
        ctrl = p.blocks["controller"]
        cl, _ = centres(p.params("controller"), ctrl.packed.ints, n)
        xin = np.concatenate([x0[:n], np.full(n, c.dq_link_hat0), x0[2 * n:3 * n]])
        psi = np.exp(-np.sum((xin - cl) ** 2, axis=1) / (2 * c.rbf.width ** 2))
        if s.plant.kind == "single-link":
            d = np.array([1.0 / s.plant.D])
        else:
            from tests.reference.arms import panda_model, pin_terms, planar_model

            pl = s.plant
            model = (planar_model(pl.m, pl.l, pl.lc, pl.I, pl.g) if pl.kind == "planar"
                     else panda_model(pl.g))
            D = pin_terms(model, x0[:n], np.zeros(n))[0]
            d = np.diag(np.linalg.inv(D))
        cc = c.F_l * c.h1 * float(psi @ psi)
        margin = (c.h1 + c.kappa_l) * (c.h1 * c.kappa_l + d) / (d * cc)
        print(f"{name}: |psi_l|^2 = {psi @ psi:.2f}, (D^-1)_ii = {np.round(d, 2)}, "
              f"margin per joint {np.round(margin, 4)}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--t-end", type=float, default=2.0)
    ap.add_argument("--reading", default="true")
    ap.add_argument("--skip-panda", action="store_true")
    ap.add_argument("--only", choices=("speed", "panda", "cost", "margin"), default=None)
    a = ap.parse_args()
    if a.only in (None, "margin"):
        margins()
    if a.only in (None, "cost"):
        cost_per_n()
    if a.only in (None, "speed"):
        two_link_speed(a.t_end, a.reading)
    if a.only in (None, "panda") and not a.skip_panda:
        panda_time()


if __name__ == "__main__":
    main()
