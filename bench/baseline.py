"""The baseline fjrun is measured against: what a user writes by hand.

A plain NumPy right-hand side of the closed loop (single-link plant (58) with the
proposed controller, or with standard DSC), written from docs/NOTES.md
(/work/shared/paper/NOTES.md) without any fjrun code, integrated by scipy's
``solve_ivp(method="Radau")`` on the output grid. It reads the same experiment
TOML files with ``tomllib`` and doubles as an independent check of fjrun's
numbers (ITAE).

Only what the four paper experiments use is supported: single link, sine
reference and disturbances, no saturation, diagonal RBF centres, surrogate
adaptation errors, filters started at their inputs.

    python bench/baseline.py experiments/paper-nominal-dsc.toml [SPEC ...]

Prints one line per spec: Radau's wall time, its right-hand-side evaluations
(nfev) and the ITAE. bench/speed.py imports it as the baseline of its tables.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp


def _sines(terms):
    return [(t.get("amplitude", 1.0), t.get("omega", 1.0), t.get("phase", 0.0)) for t in terms]


def _sig(terms, t, order=0):
    return sum(a * w**order * math.sin(w * t + p + 0.5 * math.pi * order) for a, w, p in terms)


class Problem:
    """Parameters of one experiment file, and its right-hand side."""

    def __init__(self, path: str | Path):
        d = tomllib.loads(Path(path).read_text())
        pl = d["plant"]
        act = {**pl, **pl.get("actual", {})}
        self.m, self.l, self.k, self.D, self.J = (pl[k] for k in ("m", "l", "k", "D", "J"))
        self.g = pl.get("g", 9.81)
        # the true plant: parameters 1.1 x nominal in the robust scenario
        self.ma, self.la, self.ka, self.Da, self.Ja = (act[k] for k in ("m", "l", "k", "D", "J"))
        self.ga = act.get("g", self.g)
        self.ref = _sines(d["reference"]["terms"])
        dist = d.get("disturbance", {})
        self.tdl = _sines(dist.get("link", []))
        self.tdr = _sines(dist.get("motor", []))
        sim = d["sim"]
        self.t_end, self.dt_out = sim["t_end"], sim["dt_out"]
        self.ss_from = d.get("metrics", {}).get("steady_state_from", self.t_end / 2)
        c = d["controller"]
        self.kind = c["kind"]
        self.c = c
        if self.kind == "proposed":
            rbf = c["rbf"]
            nodes, sp = rbf["nodes"], rbf["span"]
            axis = np.linspace(-1.0, 1.0, nodes)
            self.cl = axis[:, None] * np.array([sp["q_link"], sp["dq_link"], sp["q_motor"]])
            self.cr = axis[:, None] * np.array(
                [sp["q_link"], sp["q_motor"], sp["dq_motor"], sp["tau"]])
            self.inv2b2 = 1.0 / (2.0 * rbf["width"] ** 2)
            self.nl, self.nr = nodes, nodes
            self.fun = self.rhs_proposed
        elif self.kind == "dsc":
            self.fun = self.rhs_dsc
        else:
            raise ValueError(f"baseline: controller {self.kind!r} not supported")
        self.x0 = self.initial_state()

    # ------------------------------------------------------------ plant (1), (2)
    def plant(self, t, x1, x2, x3, x4, tau):
        dx2 = (_sig(self.tdl, t) - self.ma * self.ga * self.la * math.sin(x1)
               - self.ka * (x1 - x3)) / self.Da
        dx4 = (tau + _sig(self.tdr, t) + self.ka * (x1 - x3)) / self.Ja
        return x2, dx2, x4, dx4

    # ---------------------------------------------------- proposed (13)-(33)
    def proposed(self, t, x):
        c = self.c
        x1, x3 = x[0], x[2]
        z1, z2, z3, z4, x3f, x4f, tauf = x[4:11]
        Wl = x[11 : 11 + self.nl]
        Wr = x[11 + self.nl :]
        qd, dqd, ddqd = (_sig(self.ref, t, k) for k in (0, 1, 2))
        D, J, K = self.D, self.J, self.k
        G = self.m * self.g * self.l * math.sin(x1)
        xt1 = x1 - z1
        xh2 = z2 + c["kappa_l"] * xt1
        xt3 = x3 - z3
        xh4 = z4 + c["kappa_r"] * xt3
        psil = np.exp(-np.sum((np.array([x1, xh2, x3]) - self.cl) ** 2, axis=1) * self.inv2b2)
        psir = np.exp(-np.sum((np.array([x1, x3, xh4, tauf]) - self.cr) ** 2, axis=1)
                      * self.inv2b2)
        El = Wl @ psil
        Er = Wr @ psir
        tau_l = D * (ddqd - c["kp"] * (x1 - qd) - c["kd"] * (xh2 - dqd)) + G + El
        x3d = x1 + tau_l / K
        dx3f = (x3d - x3f) / c["alpha3"]
        S3 = x3 - x3f
        x4d = -c["eta3"] * S3 + dx3f
        dx4f = (x4d - x4f) / c["alpha4"]
        S4 = xh4 - x4f
        H4 = 1.0 + c["kappa_r"] * c["h3"] * J
        # (32) with the measurable stand-in x~4 ~ H3 x~3 (the x~4 - H3 x~3 term vanishes)
        tau = -K * (x1 - x3) - H4 * xt3 + Er + J * (dx4f - c["eta4"] * S4)
        dz1 = xh2 + c["h1"] * xt1
        dz2 = (K * (x3 - x1) + xt1 + c["kappa_l"] * c["h1"] * D * xt1 - G - El) / D
        dz3 = xh4 + c["h3"] * xt3
        dz4 = (tau + H4 * xt3 + K * (x1 - x3) - Er) / J
        dtauf = (tau - tauf) / c["tau_filter"]
        dWl = -c["F_l"] * (psil * c["h1"] * xt1 + c["eta_l"] * Wl)
        dWr = -c["F_r"] * (psir * c["h3"] * xt3 + c["eta_r"] * Wr)
        return tau, x3d, x4d, np.concatenate(([dz1, dz2, dz3, dz4, dx3f, dx4f, dtauf], dWl, dWr))

    def rhs_proposed(self, t, x):
        tau, _, _, dxc = self.proposed(t, x)
        return np.concatenate((self.plant(t, x[0], x[1], x[2], x[3], tau), dxc))

    # ------------------------------------------------------- standard DSC (§3)
    def dsc(self, t, x):
        c = self.c
        x1, x2, x3, x4, x2f, x3f, x4f = x
        qd, dqd = _sig(self.ref, t), _sig(self.ref, t, 1)
        S1 = x1 - qd
        x2d = -c["eta1"] * S1 + dqd
        dx2f = (x2d - x2f) / c["alpha2"]
        S2 = x2 - x2f
        x3d = x1 + (self.D * (dx2f - c["eta2"] * S2) + self.m * self.g * self.l * math.sin(x1)) / self.k
        dx3f = (x3d - x3f) / c["alpha3"]
        S3 = x3 - x3f
        x4d = -c["eta3"] * S3 + dx3f
        dx4f = (x4d - x4f) / c["alpha4"]
        S4 = x4 - x4f
        tau = self.J * (dx4f - c["eta4"] * S4) - self.k * (x1 - x3)
        return tau, x2d, x3d, x4d, np.array([dx2f, dx3f, dx4f])

    def rhs_dsc(self, t, x):
        tau, _, _, _, dxc = self.dsc(t, x)
        return np.concatenate((self.plant(t, x[0], x[1], x[2], x[3], tau), dxc))

    # ------------------------------------------------------------- start
    def initial_state(self):
        """Plant at rest at 0; observers at the measured positions; every filter at its input."""
        if self.kind == "dsc":
            x = np.zeros(7)
            x[4] = self.dsc(0.0, x)[1]  # x2f(0) = x2d(0)
            x[5] = self.dsc(0.0, x)[2]  # x3f(0) = x3d(0)
            x[6] = self.dsc(0.0, x)[3]  # x4f(0) = x4d(0)
            return x
        x = np.zeros(11 + self.nl + self.nr)
        x[8] = self.proposed(0.0, x)[1]  # x3f(0) = x3d(0)
        x[9] = self.proposed(0.0, x)[2]  # x4f(0) = x4d(0)
        for _ in range(50):  # tau_f(0): fixed point of the loop tau -> tau_f
            x[10] = self.proposed(0.0, x)[0]
        return x

    def grid(self):
        m = int(np.floor(self.t_end / self.dt_out + 1e-9))
        T = np.arange(m + 1) * self.dt_out
        T[-1] = self.t_end
        return T

    def solve(self, method="Radau", rtol=1e-6, atol=1e-8, **kw):
        T = self.grid()
        sol = solve_ivp(self.fun, (T[0], T[-1]), self.x0, method=method, t_eval=T, rtol=rtol,
                        atol=atol, **kw)
        if sol.status != 0:
            raise RuntimeError(sol.message)
        return sol

    def itae(self, sol):
        t = sol.t
        e = np.abs(sol.y[0] - np.array([_sig(self.ref, tk) for tk in t]))
        return float(np.trapezoid(t * e, t))


if __name__ == "__main__":
    import sys
    import time

    for path in sys.argv[1:]:
        p = Problem(path)
        t0 = time.perf_counter()
        sol = p.solve()
        print(f"{path}: Radau {time.perf_counter() - t0:.3f} s, nfev {sol.nfev}, "
              f"ITAE {p.itae(sol):.6g}")
