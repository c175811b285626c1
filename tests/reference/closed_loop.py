"""Independent n-joint closed loops in NumPy + Pinocchio, integrated by scipy (Radau).

What a robotics user would write by hand: D(q) from ``pin.crba``, C(q, v) v + G(q)
from ``pin.nonLinearEffects``, the plant's forward dynamics from ``pin.aba``, the
controllers written from the paper (Jia 2023) with no fjrun code. It is the
baseline of the speed comparison (issue 11: two-link robust proposed, fjrun at
least 20 x faster at equal accuracy) and the reference for the ITAE checks.

Plant (1), (2) with diagonal K, J and motor damping B:

    D(x1) dx2 + C(x1, x2) x2 + G(x1) + K (x1 - x3) = tau_dl
    J dx4 + B x4 - K (x1 - x3)                     = tau + tau_dr

Controllers (equations as in the paper; choices it leaves open as in fjrun):

- ``dsc``: standard dynamic surface control, full state feedback,
  x3d = x1 + K^-1 (D(x1) (dx2f - eta2 S2) + C(x1, x2) x2 + G(x1)), the rest per joint;
  every filter starts at its input.
- ``proposed``: observers (13)-(19), virtual torque (24)-(26), DSC motor loop
  (27)-(32), adaptive laws (25), (33). RBF inputs x^l = (x1, x^2, x3) (3n) and
  x^r = (x1, x3, x^4, tau_f) (4n), weights N x n; diagonal centres c_j = s_j * span
  with s_j = linspace(-1, 1, N) and the span of each input from its kind (q_link,
  dq_link, q_motor, dq_motor, tau), repeated per joint; one width b. Adaptation
  errors: ``surrogate`` (default) H1 x~1 and H3 x~3 stand in for x~2, x~4 (the
  x~4 term of (32) then vanishes), ``true`` uses the plant's velocities. tau_f is
  tau through a first-order low-pass (time constant tau_filter). Observers start
  at the measured positions, velocity estimates at 0; DSC filters at their inputs;
  tau_f at the initial torque.

State vectors: plant [x1, x2, x3, x4] (n each), then dsc [x2f, x3f, x4f] or
proposed [z1, z2, z3, z4, x3f, x4f, tau_f, W_l (N_l x n row-major), W_r (N_r x n)].
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

SPANS = {"q_link": 1.5, "dq_link": 3.0, "q_motor": 10.0, "dq_motor": 200.0, "tau": 500.0}
PAPER_PROPOSED = dict(h1=200.0, kappa_l=10.0, h3=200.0, kappa_r=50.0, alpha3=0.001, alpha4=0.001,
                      eta3=100.0, eta4=200.0, F_l=1200.0, eta_l=1e-4, F_r=1e-5, eta_r=1e-4,
                      kp=100.0, kd=20.0, tau_filter=0.001)
PAPER_DSC = dict(alpha2=0.01, alpha3=0.01, alpha4=0.01, eta1=5.0, eta2=45.0, eta3=25.0, eta4=5.0)


def sines(terms, n):
    """Per-joint sums of a sin(w t + p): terms = [(joint or None, a, w, p), ...] -> f(t, order)."""

    def f(t, order=0):
        out = np.zeros(n)
        for joint, a, w, p in terms:
            val = a * w**order * np.sin(w * t + p + 0.5 * np.pi * order)
            if joint is None:
                out += val
            else:
                out[joint] += val
        return out

    return f


class PinArm:
    """D, C v + G and forward dynamics of one rigid arm, by Pinocchio."""

    def __init__(self, model):
        import pinocchio as pin

        self.pin = pin
        self.model = model
        self.data = model.createData()
        self.n = model.nv

    def D(self, q):
        D = self.pin.crba(self.model, self.data, q)
        return np.triu(D) + np.triu(D, 1).T

    def nle(self, q, v):
        return self.pin.nonLinearEffects(self.model, self.data, q, v).copy()

    def aba(self, q, v, tau):
        return self.pin.aba(self.model, self.data, q, v, tau).copy()


def diagonal_centres(nodes, spans):
    axis = np.linspace(-1.0, 1.0, nodes) if nodes > 1 else np.zeros(1)
    return axis[:, None] * np.asarray(spans, dtype=np.float64)[None, :]


@dataclass
class Loop:
    """One closed loop: nominal arm (controller), true arm (plant), K, J, B, signals, controller."""

    nominal: PinArm
    true: PinArm
    k: np.ndarray
    J: np.ndarray
    kind: str  # "proposed" or "dsc"
    gains: dict
    k_true: np.ndarray | None = None
    J_true: np.ndarray | None = None
    B_true: np.ndarray | None = None
    reference: list = field(default_factory=list)  # sines terms, see sines()
    dist_link: list = field(default_factory=list)
    dist_motor: list = field(default_factory=list)
    reading: str = "surrogate"
    rbf_enabled: bool = True
    nodes: int = 5
    width: float = 10.0
    spans: dict = field(default_factory=lambda: dict(SPANS))
    x0_plant: np.ndarray | None = None

    def __post_init__(self):
        n = self.n = self.nominal.n
        def per_joint(val):
            return np.broadcast_to(np.asarray(val, float), (n,)).copy()

        self.k, self.J = per_joint(self.k), per_joint(self.J)
        self.kt = self.k if self.k_true is None else per_joint(self.k_true)
        self.Jt = self.J if self.J_true is None else per_joint(self.J_true)
        self.Bt = np.zeros(n) if self.B_true is None else per_joint(self.B_true)
        self.g = {key: per_joint(val) for key, val in self.gains.items()}
        self.ref = sines(self.reference, n)
        self.tdl = sines(self.dist_link, n)
        self.tdr = sines(self.dist_motor, n)
        s = self.spans
        link_kinds, motor_kinds = ("q_link", "dq_link", "q_motor"), ("q_link", "q_motor", "dq_motor", "tau")
        self.cl = diagonal_centres(self.nodes, [s[k] for k in link_kinds for _ in range(n)])
        self.cr = diagonal_centres(self.nodes, [s[k] for k in motor_kinds for _ in range(n)])
        self.nl, self.nr = self.cl.shape[0], self.cr.shape[0]
        self.inv2b2 = 1.0 / (2.0 * self.width**2)
        self.x0 = self.initial_state()

    # ------------------------------------------------------------ plant (1), (2)
    def plant(self, t, x, tau):
        n = self.n
        x1, x2, x3, x4 = x[:n], x[n : 2 * n], x[2 * n : 3 * n], x[3 * n : 4 * n]
        spring = self.kt * (x1 - x3)
        dx2 = self.true.aba(x1, x2, self.tdl(t) - spring)
        dx4 = (tau + self.tdr(t) + spring - self.Bt * x4) / self.Jt
        return np.concatenate([x2, dx2, x4, dx4])

    # ---------------------------------------------------- proposed (13)-(33)
    def proposed(self, t, x):
        n, g, K, J = self.n, self.g, self.k, self.J
        x1, x3 = x[:n], x[2 * n : 3 * n]
        c = 4 * n
        z1, z2, z3, z4, x3f, x4f, tauf = (x[c + i * n : c + (i + 1) * n] for i in range(7))
        Wl = x[c + 7 * n : c + 7 * n + self.nl * n].reshape(self.nl, n)
        Wr = x[c + 7 * n + self.nl * n :].reshape(self.nr, n)
        qd, dqd, ddqd = self.ref(t), self.ref(t, 1), self.ref(t, 2)
        xt1 = x1 - z1
        xh2 = z2 + g["kappa_l"] * xt1  # (14)
        xt3 = x3 - z3
        xh4 = z4 + g["kappa_r"] * xt3  # (19)
        if self.rbf_enabled:
            psil = np.exp(-np.sum((np.concatenate([x1, xh2, x3]) - self.cl) ** 2, axis=1) * self.inv2b2)
            psir = np.exp(-np.sum((np.concatenate([x1, x3, xh4, tauf]) - self.cr) ** 2, axis=1) * self.inv2b2)
        else:
            psil, psir = np.zeros(self.nl), np.zeros(self.nr)
        El, Er = Wl.T @ psil, Wr.T @ psir
        D = self.nominal.D(x1)
        h = self.nominal.nle(x1, xh2)  # C(x1, x^2) x^2 + G(x1)
        tau_l = D @ (ddqd - g["kp"] * (x1 - qd) - g["kd"] * (xh2 - dqd)) + h + El  # (24)
        x3d = x1 + tau_l / K  # (26)
        dx3f = (x3d - x3f) / g["alpha3"]  # (27)
        S3 = x3 - x3f
        x4d = -g["eta3"] * S3 + dx3f  # (29)
        dx4f = (x4d - x4f) / g["alpha4"]  # (30)
        S4 = xh4 - x4f
        if self.reading == "true":
            e2, e4 = x[n : 2 * n] - xh2, x[3 * n : 4 * n] - xh4
        else:
            e2, e4 = g["h1"] * xt1, g["h3"] * xt3
        H4 = 1.0 + g["kappa_r"] * g["h3"] * J
        tau = (-K * (x1 - x3) - H4 * xt3 - J * g["kappa_r"] * (e4 - g["h3"] * xt3) + Er
               + J * (dx4f - g["eta4"] * S4))  # (32)
        dz1 = xh2 + g["h1"] * xt1  # (13)
        # (13): D dz2 = K (x3 - x1) + H2 x~1 - C x^2 - G - E_l, H2 = I + kappa_l h1 D
        dz2 = g["kappa_l"] * g["h1"] * xt1 + np.linalg.solve(D, K * (x3 - x1) + xt1 - h - El)
        dz3 = xh4 + g["h3"] * xt3  # (18)
        dz4 = (tau + H4 * xt3 + K * (x1 - x3) - Er) / J
        dtauf = (tau - tauf) / g["tau_filter"]
        dWl = -g["F_l"] * (np.outer(psil, e2) + g["eta_l"] * Wl)  # (25)
        dWr = -g["F_r"] * (np.outer(psir, e4) + g["eta_r"] * Wr)  # (33)
        if not self.rbf_enabled:
            dWl, dWr = 0.0 * dWl, 0.0 * dWr
        dxc = np.concatenate([dz1, dz2, dz3, dz4, dx3f, dx4f, dtauf, dWl.ravel(), dWr.ravel()])
        return tau, x3d, x4d, dxc

    # ------------------------------------------------------- standard DSC
    def dsc(self, t, x):
        n, g, K, J = self.n, self.g, self.k, self.J
        x1, x2, x3, x4 = x[:n], x[n : 2 * n], x[2 * n : 3 * n], x[3 * n : 4 * n]
        x2f, x3f, x4f = x[4 * n : 5 * n], x[5 * n : 6 * n], x[6 * n : 7 * n]
        S1 = x1 - self.ref(t)
        x2d = -g["eta1"] * S1 + self.ref(t, 1)
        dx2f = (x2d - x2f) / g["alpha2"]
        S2 = x2 - x2f
        x3d = x1 + (self.nominal.D(x1) @ (dx2f - g["eta2"] * S2) + self.nominal.nle(x1, x2)) / K
        dx3f = (x3d - x3f) / g["alpha3"]
        S3 = x3 - x3f
        x4d = -g["eta3"] * S3 + dx3f
        dx4f = (x4d - x4f) / g["alpha4"]
        S4 = x4 - x4f
        tau = J * (dx4f - g["eta4"] * S4) - K * (x1 - x3)
        return tau, (x2d, x3d, x4d), np.concatenate([dx2f, dx3f, dx4f])

    def rhs(self, t, x):
        if self.kind == "dsc":
            tau, _, dxc = self.dsc(t, x)
        else:
            tau, _, _, dxc = self.proposed(t, x)
        return np.concatenate([self.plant(t, x, tau), dxc])

    def initial_state(self):
        n = self.n
        xp = np.zeros(4 * n) if self.x0_plant is None else np.asarray(self.x0_plant, float)
        if self.kind == "dsc":
            x = np.concatenate([xp, np.zeros(3 * n)])
            for i in range(3):  # x2f(0) = x2d(0), then x3f, then x4f
                x[(4 + i) * n : (5 + i) * n] = self.dsc(0.0, x)[1][i]
            return x
        x = np.concatenate([xp, np.zeros(7 * n + (self.nl + self.nr) * n)])
        c = 4 * n
        x[c : c + n] = xp[:n]  # z1(0) = x1(0)
        x[c + 2 * n : c + 3 * n] = xp[2 * n : 3 * n]  # z3(0) = x3(0)
        x[c + 4 * n : c + 5 * n] = self.proposed(0.0, x)[1]  # x3f(0) = x3d(0)
        x[c + 5 * n : c + 6 * n] = self.proposed(0.0, x)[2]  # x4f(0) = x4d(0)
        for _ in range(50):  # tau_f(0): fixed point of tau -> tau_f
            x[c + 6 * n : c + 7 * n] = self.proposed(0.0, x)[0]
        return x

    def solve(self, t_end, dt_out=0.001, method="Radau", rtol=1e-6, atol=1e-8, **kw):
        from scipy.integrate import solve_ivp

        T = np.arange(int(np.floor(t_end / dt_out + 1e-9)) + 1) * dt_out
        T[-1] = t_end
        sol = solve_ivp(self.rhs, (0.0, t_end), self.x0, method=method, t_eval=T, rtol=rtol,
                        atol=atol, **kw)
        if sol.status != 0:
            raise RuntimeError(sol.message)
        return sol

    def errors(self, sol):
        """e = q_link - q_ref, shape (n, len(t))."""
        return sol.y[: self.n] - np.array([self.ref(tk) for tk in sol.t]).T

    def itae(self, sol):
        """Per joint integral of t |e| dt, trapezoid rule on the output grid."""
        e = np.abs(self.errors(sol))
        return np.trapezoid(sol.t[None, :] * e, sol.t, axis=1)


PELICAN = dict(m=[6.5225, 2.0458], l=[0.26, 0.26], lc=[0.0983, 0.0229], I=[0.1213, 0.01616])


def pelican_loop(kind="proposed", k=(10.0, 1.0), J=(0.1, 0.005), true_scale=1.0, **kw):
    """The issue-16 setting: Pelican rigid links, q_ld = (sin t, 0.5 sin t), nominal plant.

    true_scale multiplies every true-plant parameter (m, l, lc, I, k, J) against the
    nominal model the controller knows (the paper's robust case: 1.1); disturbances
    go in dist_link / dist_motor (see sines()).
    """
    from tests.reference.arms import planar_model

    model = planar_model(**PELICAN, g=9.81)
    true = planar_model(**{key: true_scale * np.asarray(val) for key, val in PELICAN.items()}, g=9.81)
    gains = dict(PAPER_PROPOSED if kind == "proposed" else PAPER_DSC)
    gains.update(kw.pop("gains", {}))
    return Loop(nominal=PinArm(model), true=PinArm(true), k=np.array(k), J=np.array(J), kind=kind,
                gains=gains, k_true=true_scale * np.array(k), J_true=true_scale * np.array(J),
                reference=[(0, 1.0, 1.0, 0.0), (1, 0.5, 1.0, 0.0)], **kw)
