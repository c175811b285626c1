"""The proposed controller (Jia 2023, eqs. (13)-(33)) on the single-link arm (58),
written from the paper's equations with NumPy and integrated with scipy.

Shares no code with fjrun: only fjrun's documented choices are taken over
(docs/reproduction.md, the spec field descriptions):

- RBF psi_j(x) = exp(-|x - c_j|^2 / (2 b^2)), ``diagonal`` centres
  c_j = s_j * span, s_j = linspace(-1, 1, nodes);
  link input x^l = (x1, x^2, x3), motor input x^r = (x1, x3, x^4, tau_f);
- observers start at the measured positions, z2(0), z4(0) = the given estimates;
- DSC filters start at their inputs (x3f(0) = x3d(0), then x4f(0) = x4d(0));
- the torque filter alpha_tau dtau_f = tau - tau_f starts at the fixed point
  tau_f(0) = tau(0; tau_f(0));
- adaptation error ``surrogate``: x~2 -> h1 x~1, x~4 -> h3 x~3 (and the x~4 term
  of (32) drops); ``true``: the true velocities x2, x4.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

PAPER = dict(
    # nominal single link (58), what the controller knows
    m=2.0, l=1.0, k=10.0, D=2.0, J=0.5, g=9.81,
    # the paper's gains (section 4)
    h1=200.0, kappa_l=10.0, h3=200.0, kappa_r=50.0, alpha3=1e-3, alpha4=1e-3,
    eta3=100.0, eta4=200.0, F_l=1200.0, eta_l=1e-4, F_r=1e-5, eta_r=1e-4,
    # fjrun's documented defaults for what the paper leaves open
    kp=100.0, kd=20.0, tau_filter=1e-3, nodes=5, width=10.0, w0=0.0,
    span_link=(1.5, 3.0, 10.0), span_motor=(1.5, 10.0, 200.0, 500.0),
    dq_link_hat0=0.0, dq_motor_hat0=0.0, reading="surrogate", tau_max=np.inf,
)
ROBUST_PLANT = dict(m=2.2, l=1.1, k=11.0, D=2.2, J=0.55, g=9.81)
ROBUST_DIST = (50.0, 8.0, 100.0, 8.0)  # tau_dl = 50 sin 8t, tau_dr = 100 sin 8t


class ProposedReference:
    """State x = [x1, x2, x3, x4, z1, z2, z3, z4, x3f, x4f, tau_f, W_l (nodes), W_r (nodes)]."""

    def __init__(self, plant=None, dist=(0.0, 0.0, 0.0, 0.0), **over):
        p = dict(PAPER)
        p.update(over)
        self.p = p
        self.true = dict(m=p["m"], l=p["l"], k=p["k"], D=p["D"], J=p["J"], g=p["g"])
        if plant is not None:
            self.true.update(plant)
        self.dist = dist
        s = np.linspace(-1.0, 1.0, p["nodes"])
        self.cl = s[:, None] * np.asarray(p["span_link"])[None, :]
        self.cr = s[:, None] * np.asarray(p["span_motor"])[None, :]
        self.nn = p["nodes"]

    def psi(self, x, centres):
        d2 = np.sum((np.asarray(x)[None, :] - centres) ** 2, axis=1)
        return np.exp(-d2 / (2.0 * self.p["width"] ** 2))

    def controller(self, t, x):
        """Every signal of the controller at (t, x), as a dict."""
        p = self.p
        nn = self.nn
        x1, x2, x3, x4, z1, z2, z3, z4, x3f, x4f, tauf = x[:11]
        Wl = x[11 : 11 + nn]
        Wr = x[11 + nn : 11 + 2 * nn]
        qd, dqd, ddqd = np.sin(t), np.cos(t), -np.sin(t)
        m, l, k, D, J, g = p["m"], p["l"], p["k"], p["D"], p["J"], p["g"]
        xt1 = x1 - z1
        xh2 = z2 + p["kappa_l"] * xt1                       # (14)
        xt3 = x3 - z3
        xh4 = z4 + p["kappa_r"] * xt3                       # (19)
        psil = self.psi((x1, xh2, x3), self.cl)
        psir = self.psi((x1, x3, xh4, tauf), self.cr)
        El = float(Wl @ psil)
        Er = float(Wr @ psir)
        G = m * g * l * np.sin(x1)
        # (24) virtually applied torque (C = 0 for the single link)
        tau_l = D * (ddqd - p["kp"] * (x1 - qd) - p["kd"] * (xh2 - dqd)) + G + El
        x3d = x1 + tau_l / k                                # (26)
        dx3f = (x3d - x3f) / p["alpha3"]                    # (27)
        S3 = x3 - x3f                                       # (28)
        x4d = -p["eta3"] * S3 + dx3f                        # (29)
        dx4f = (x4d - x4f) / p["alpha4"]                    # (30)
        S4 = xh4 - x4f                                      # (31), on the estimate
        if p["reading"] == "true":
            e2, e4 = x2 - xh2, x4 - xh4
        else:
            e2, e4 = p["h1"] * xt1, p["h3"] * xt3
        H4 = 1.0 + p["kappa_r"] * p["h3"] * J
        tau_cmd = (-k * (x1 - x3) - H4 * xt3 - J * p["kappa_r"] * (e4 - p["h3"] * xt3)
                   + Er + J * (dx4f - p["eta4"] * S4))      # (32)
        tau = min(max(tau_cmd, -p["tau_max"]), p["tau_max"])  # optional actuator limit
        return dict(tau_cmd=tau_cmd, xt1=xt1, xh2=xh2, xt3=xt3, xh4=xh4, psil=psil, psir=psir, El=El, Er=Er,
                    G=G, tau_l=tau_l, x3d=x3d, dx3f=dx3f, S3=S3, x4d=x4d, dx4f=dx4f, S4=S4,
                    e2=e2, e4=e4, H4=H4, tau=tau)

    def rhs(self, t, x):
        p, tp = self.p, self.true
        c = self.controller(t, x)
        x1, x2, x3, x4 = x[:4]
        tauf = x[10]
        Wl = x[11 : 11 + self.nn]
        Wr = x[11 + self.nn : 11 + 2 * self.nn]
        a1, w1, a2, w2 = self.dist
        tdl, tdr = a1 * np.sin(w1 * t), a2 * np.sin(w2 * t)
        # true plant (1)-(2)
        ddq_l = (tdl - tp["m"] * tp["g"] * tp["l"] * np.sin(x1) - tp["k"] * (x1 - x3)) / tp["D"]
        ddq_r = (c["tau"] + tdr + tp["k"] * (x1 - x3)) / tp["J"]
        k, D, J = p["k"], p["D"], p["J"]
        H2 = 1.0 + p["kappa_l"] * p["h1"] * D
        dz1 = c["xh2"] + p["h1"] * c["xt1"]                 # (13)
        dz2 = (k * (x3 - x1) + H2 * c["xt1"] - c["G"] - c["El"]) / D
        dz3 = c["xh4"] + p["h3"] * c["xt3"]                 # (18)
        dz4 = (c["tau"] + c["H4"] * c["xt3"] + k * (x1 - x3) - c["Er"]) / J
        dtauf = (c["tau"] - tauf) / p["tau_filter"]
        dWl = -p["F_l"] * (c["psil"] * c["e2"] + p["eta_l"] * Wl)   # (25)
        dWr = -p["F_r"] * (c["psir"] * c["e4"] + p["eta_r"] * Wr)   # (33)
        return np.concatenate(([x2, ddq_l, x4, ddq_r, dz1, dz2, dz3, dz4, c["dx3f"], c["dx4f"],
                                dtauf], dWl, dWr))

    def x0(self, plant0=(0.0, 0.0, 0.0, 0.0)):
        p = self.p
        x = np.zeros(11 + 2 * self.nn)
        x[:4] = plant0
        x[4:8] = (plant0[0], p["dq_link_hat0"], plant0[2], p["dq_motor_hat0"])
        x[11:] = p["w0"]
        x[8] = self.controller(0.0, x)["x3d"]
        x[9] = self.controller(0.0, x)["x4d"]

        def gap(tf):
            x[10] = tf
            return self.controller(0.0, x)["tau"] - tf

        # tau(tau_f) changes with tau_f only through W_r^T psi_r: a contraction; bracket it
        t0 = self.controller(0.0, x)["tau"]
        half = 1.0 + 2.0 * np.sum(np.abs(x[11 + self.nn:]))
        x[10] = brentq(gap, t0 - half, t0 + half, xtol=1e-14, rtol=1e-15)
        return x

    def solve(self, T, method="Radau", rtol=1e-10, atol=1e-10):
        sol = solve_ivp(self.rhs, (T[0], T[-1]), self.x0(), method=method, t_eval=T,
                        rtol=rtol, atol=atol)
        assert sol.success, sol.message
        X = sol.y.T
        e = X[:, 0] - np.sin(T)
        sig = [self.controller(t, x) for t, x in zip(T, X, strict=True)]
        xh2 = np.array([s["xh2"] for s in sig])
        xh4 = np.array([s["xh4"] for s in sig])
        tau = np.array([s["tau"] for s in sig])
        nn = self.nn
        return dict(
            t=T, X=X, e=e, dq_link_err=X[:, 1] - xh2, dq_motor_err=X[:, 3] - xh4, tau=tau,
            W_link_norm=np.linalg.norm(X[:, 11 : 11 + nn], axis=1),
            W_motor_norm=np.linalg.norm(X[:, 11 + nn :], axis=1),
        )
