"""Independent NumPy references of the baseline controllers, for n joints.

Written from the papers' control laws with NumPy and scipy only; nothing here
imports fjrun's kernels or builder, so a test comparing a compiled controller
with these is a check by a second implementation. The backstepping reference
gets its time derivatives exactly, by truncated Taylor series arithmetic
(:class:`Jet`), where the compiled block uses central differences along the
flow: the two agree only if both are right.

Flexible-joint model (nominal, what each controller assumes), states
q (link), v = dq, th (motor), w = dth:

    D(q) v' + C(q, v) v + G(q) + K (q - th) = 0
    J w' - K (q - th) = u

A model is given by callables D(q) (n x n), Cv(q, v) (= C(q, v) v, n) and
G(q) (n) that accept float or :class:`Jet` entries (object arrays), and
vectors K, J. The reference r(t) is a callable ``r(t, order)`` returning
d^order r / dt^order (order 0..4).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

# ----------------------------------------------------------------- Taylor jets


class Jet:
    """A truncated Taylor series c0 + c1 s + ... + cp s^p in time (s = t - t0).

    Coefficient k is the k-th derivative over k!. Arithmetic and sin/cos (which
    numpy calls element-wise on object arrays) follow the usual recurrences.
    """

    __slots__ = ("c",)

    def __init__(self, c):
        self.c = np.asarray(c, dtype=np.float64)

    __array_ufunc__ = None  # ndarray op Jet: numpy defers to Jet's reflected operators

    @staticmethod
    def _lift(other, p):
        if isinstance(other, Jet):
            return other.c
        out = np.zeros(p + 1)
        out[0] = other
        return out

    def __add__(self, o):
        return Jet(self.c + Jet._lift(o, len(self.c) - 1))

    __radd__ = __add__

    def __sub__(self, o):
        return Jet(self.c - Jet._lift(o, len(self.c) - 1))

    def __rsub__(self, o):
        return Jet(Jet._lift(o, len(self.c) - 1) - self.c)

    def __neg__(self):
        return Jet(-self.c)

    def __mul__(self, o):
        b = Jet._lift(o, len(self.c) - 1)
        return Jet(np.convolve(self.c, b)[: len(self.c)])

    __rmul__ = __mul__

    def __truediv__(self, o):
        a, b = self.c, Jet._lift(o, len(self.c) - 1)
        return Jet(_series_div(a, b))

    def __rtruediv__(self, o):
        return Jet(_series_div(Jet._lift(o, len(self.c) - 1), self.c))

    def _sincos(self):
        u = self.c
        p = len(u) - 1
        s, c = np.zeros(p + 1), np.zeros(p + 1)
        s[0], c[0] = math.sin(u[0]), math.cos(u[0])
        for k in range(1, p + 1):
            s[k] = sum(j * u[j] * c[k - j] for j in range(1, k + 1)) / k
            c[k] = -sum(j * u[j] * s[k - j] for j in range(1, k + 1)) / k
        return s, c

    def sin(self):
        return Jet(self._sincos()[0])

    def cos(self):
        return Jet(self._sincos()[1])

    def deriv(self, k):
        """The k-th time derivative at s = 0."""
        return float(self.c[k] * math.factorial(k))


def _series_div(a, b):
    q = np.zeros(len(a))
    for k in range(len(a)):
        q[k] = (a[k] - sum(b[j] * q[k - j] for j in range(1, k + 1))) / b[0]
    return q


def sin(a):
    """Element-wise sine of floats or jets."""
    return np.array([x.sin() if isinstance(x, Jet) else math.sin(x) for x in np.ravel(a)],
                    dtype=object).reshape(np.shape(a))


def cos(a):
    """Element-wise cosine of floats or jets."""
    return np.array([x.cos() if isinstance(x, Jet) else math.cos(x) for x in np.ravel(a)],
                    dtype=object).reshape(np.shape(a))


def jets(values: np.ndarray, *derivs: np.ndarray) -> np.ndarray:
    """An object array of jets with these value and derivative vectors."""
    cols = [values, *derivs]
    return np.array([Jet([cols[k][i] / math.factorial(k) for k in range(len(cols))])
                     for i in range(len(values))], dtype=object)


def coef(a: np.ndarray, k: int) -> np.ndarray:
    """The k-th time derivative of every entry of a jet array (floats: 0 for k > 0)."""
    return np.array([x.deriv(k) if isinstance(x, Jet) else (float(x) if k == 0 else 0.0)
                     for x in np.ravel(a)]).reshape(np.shape(a))


def solve(A, b):
    """A^-1 b by Gaussian elimination without pivoting (A is SPD here); any entries."""
    A = np.array(A, dtype=object)
    b = np.array(b, dtype=object)
    n = b.shape[0]
    for c in range(n):
        for i in range(c + 1, n):
            f = A[i, c] / A[c, c]
            for j in range(c, n):
                A[i, j] = A[i, j] - f * A[c, j]
            b[i] = b[i] - f * b[c]
    x = np.empty(n, dtype=object)
    for i in range(n - 1, -1, -1):
        s = b[i]
        for j in range(i + 1, n):
            s = s - A[i, j] * x[j]
        x[i] = s / A[i, i]
    return x


# ------------------------------------------------------------------ models


@dataclass(frozen=True)
class Model:
    """A flexible-joint arm: D(q), C(q, v) v, G(q), diagonal K and J."""

    D: Callable
    Cv: Callable
    G: Callable
    K: np.ndarray
    J: np.ndarray

    @property
    def n(self) -> int:
        return len(self.K)

    def ddq(self, q, v, th):
        """Link acceleration of the unforced, undisturbed model."""
        return solve(self.D(q), self.K * (th - q) - self.Cv(q, v) - self.G(q))


def single_link(m=2.0, l=1.0, k=10.0, D=2.0, J=0.5, g=9.81) -> Model:
    """The paper's benchmark (58): D constant, C = 0, G = m g l sin(q)."""
    return Model(D=lambda q: np.array([[D]], dtype=object),
                 Cv=lambda q, v: np.zeros(1, dtype=object),
                 G=lambda q: m * g * l * sin(q),
                 K=np.array([k]), J=np.array([J]))


def planar_two_link(m=(1.0, 1.0), l=(1.0, 1.0), lc=(0.5, 0.5), I=(1 / 12, 1 / 12),
                    k=(100.0, 100.0), J=(0.5, 0.5), g=9.81) -> Model:
    """A planar two-link arm in a vertical plane (Spong, Hutchinson & Vidyasagar, 7.4)."""
    m1, m2 = m
    l1, _ = l
    c1, c2 = lc
    I1, I2 = I

    def Dm(q):
        q = np.asarray(q, dtype=object)
        cq2 = cos(q[1:2])[0]
        d11 = m1 * c1**2 + m2 * (l1**2 + c2**2 + 2 * l1 * c2 * cq2) + I1 + I2
        d12 = m2 * (c2**2 + l1 * c2 * cq2) + I2
        d22 = m2 * c2**2 + I2
        return np.array([[d11, d12], [d12, d22]], dtype=object)

    def Cv(q, v):
        q = np.asarray(q, dtype=object)
        h = -m2 * l1 * c2 * sin(q[1:2])[0]
        return np.array([h * v[1] * v[1] + 2 * h * v[0] * v[1], -h * v[0] * v[0]], dtype=object)

    def G(q):
        q = np.asarray(q, dtype=object)
        a = cos(q[0:1])[0]
        b = cos(np.array([q[0] + q[1]], dtype=object))[0]
        return np.array([(m1 * c1 + m2 * l1) * g * a + m2 * c2 * g * b, m2 * c2 * g * b],
                        dtype=object)

    return Model(D=Dm, Cv=Cv, G=G, K=np.array(k, dtype=float), J=np.array(J, dtype=float))


def sine_reference(amplitude=1.0, omega=1.0, phase=0.0, n=1):
    """r(t, order) for amplitude sin(omega t + phase) on every joint."""
    def r(t, order=0):
        return np.full(n, amplitude * omega**order * math.sin(omega * t + phase + 0.5 * math.pi
                                                                * order))
    return r


# -------------------------------------------------------------- controllers
# Each returns (torque u, controller state derivative); x = [q, v, th, w, xc].


def pd(model: Model, r, kp, kd):
    """Tomei (1991): u = -Kp (th - th_d) - Kd w + G(q_d), th_d = q_d + K^-1 G(q_d)."""
    n = model.n

    def law(t, x):
        th, w = x[2 * n:3 * n], x[3 * n:4 * n]
        qd = r(t, 0)
        gd = coef(model.G(qd), 0)
        th_d = qd + gd / model.K
        return -kp * (th - th_d) - kd * w + gd, np.zeros(0)

    return law, 0


def singular_perturbation(model: Model, r, kp, kd, kv):
    """Spong (1987) composite control: rigid computed torque u_s + fast damping Kv (v - w).

    u_s = (D(q) + J) (r'' - Kd (v - r') - Kp (q - r)) + C(q, v) v + G(q)  (reduced model
    (D + J) q'' + C v + G = u of the rigid arm, K -> infinity).
    """
    n = model.n

    def law(t, x):
        q, v, w = x[:n], x[n:2 * n], x[3 * n:4 * n]
        a = r(t, 2) - kd * (v - r(t, 1)) - kp * (q - r(t, 0))
        Dm = np.array(model.D(q), dtype=float) + np.diag(model.J)
        us = Dm @ a + coef(model.Cv(q, v), 0) + coef(model.G(q), 0)
        return us + kv * (v - w), np.zeros(0)

    return law, 0


def _phi(model: Model, r_jets, q, v, c1, c2):
    """alpha_2(t, q, v): the motor position that makes the link step stable."""
    r0, r1, r2 = r_jets
    z1 = q - r0
    a1 = r1 - c1 * z1
    z2 = v - a1
    da1 = r2 - c1 * (v - r1)
    inner = model.Cv(q, v) + model.G(q) + model.D(q) @ (da1 - c2 * z2 - z1)
    return q + inner / model.K, z2


def backstepping(model: Model, r, c1, c2, c3, c4):
    """Full-state integrator backstepping, derivatives by Taylor jets (exact).

    z1 = q - r, a1 = r' - c1 z1, z2 = v - a1
    a2 = q + K^-1 [C(q, v) v + G(q) + D(q) (a1' - c2 z2 - z1)], z3 = th - a2
    a3 = a2' - c3 z3 - K D^-1 z2, z4 = w - a3
    u = J (a3' - c4 z4 - z3) - K (q - th)
    so that V = sum |z_i|^2 / 2 has V' = -sum c_i |z_i|^2 on the nominal model.
    Derivatives along the nominal flow (q'' from the model, no disturbance).
    """
    n = model.n

    def law(t, x):
        q, v, th, w = x[:n], x[n:2 * n], x[2 * n:3 * n], x[3 * n:4 * n]
        a = coef(model.ddq(q, v, th), 0)  # q''
        j1 = model.ddq(jets(q, v), jets(v, a), jets(th, w))
        jerk = coef(j1, 1)  # q'''
        rq = [jets(r(t, k), r(t, k + 1), r(t, k + 2)) for k in range(3)]
        qj, vj = jets(q, v, a), jets(v, a, jerk)
        phi, z2 = _phi(model, rq, qj, vj, c1, c2)
        a2, da2, dda2 = coef(phi, 0), coef(phi, 1), coef(phi, 2)
        s = solve(model.D(qj), z2)  # D^-1 z2 as a jet
        a3 = da2 - c3 * (th - a2) - model.K * coef(s, 0)
        da3 = dda2 - c3 * (w - da2) - model.K * coef(s, 1)
        u = model.J * (da3 - c4 * (w - a3) - (th - a2)) - model.K * (q - th)
        return u, np.zeros(0)

    return law, 0


def backstepping_single_link(m, l, k, D, J, g, c1, c2, c3, c4):
    """The same law for the single link written out by hand (r = sin t): a check of
    the jet arithmetic. G = mgl sin q, G' = mgl cos q, G'' = -mgl sin q."""
    mgl = m * g * l

    def law(t, x):
        q, v, th, w = x[:4]
        r = [math.sin(t), math.cos(t), -math.sin(t), -math.cos(t), math.sin(t)]
        a = (k * (th - q) - mgl * math.sin(q)) / D  # q''
        jerk = (k * (w - v) - mgl * math.cos(q) * v) / D  # q'''
        e, de, dde, ddde = q - r[0], v - r[1], a - r[2], jerk - r[3]
        z2, dz2 = de + c1 * e, dde + c1 * de
        a2 = q + (mgl * math.sin(q) + D * (r[2] - c1 * de - c2 * z2 - e)) / k
        da2 = v + (mgl * math.cos(q) * v + D * (r[3] - c1 * dde - c2 * dz2 - de)) / k
        dda2 = a + (-mgl * math.sin(q) * v * v + mgl * math.cos(q) * a
                    + D * (r[4] - c1 * ddde - c2 * (ddde + c1 * dde) - dde)) / k
        a3 = da2 - c3 * (th - a2) - k / D * z2
        da3 = dda2 - c3 * (w - da2) - k / D * dz2
        return np.array([J * (da3 - c4 * (w - a3) - (th - a2)) - k * (q - th)]), np.zeros(0)

    return law, 0


def cf_backstepping(model: Model, r, k1, k2, k3, k4, omega_n, zeta, filter_init="input"):
    """Command-filtered backstepping, Farrell, Polycarpou, Sharma & Dong (2009).

    Strict-feedback form x1 = q, x2 = v, x3 = th, x4 = w with g1 = I,
    g2 = D^-1 K, g3 = I, g4 = J^-1. Tracking errors zt_i = x_i - x_ic (x_1c = r),
    compensated errors v_i = zt_i - xi_i.
        a1 = -k1 zt1 + r'
        a2 = q + K^-1 [C v + G + D (x2c' - k2 zt2 - v1)]
        a3 = -k3 zt3 + x3c' - K D^-1 v2
        u  = J (x4c' - k4 zt4 - v3) - K (q - th)
    Second-order command filters x_ic'' = -2 zeta wn x_ic' - wn^2 (x_ic - a_(i-1)),
    compensators xi1' = -k1 xi1 + (x2c - a1) + xi2,
    xi2' = -k2 xi2 + D^-1 K (x3c - a2 + xi3), xi3' = -k3 xi3 + (x4c - a3) (xi4 = 0).
    Controller states xc = [x2c, dx2c, x3c, dx3c, x4c, dx4c, xi1, xi2, xi3] (n each).
    """
    n = model.n

    def parts(t, x):
        q, v, th, w = x[:n], x[n:2 * n], x[2 * n:3 * n], x[3 * n:4 * n]
        c = x[4 * n:].reshape(9, n)
        x2c, dx2c, x3c, dx3c, x4c, dx4c, xi1, xi2, xi3 = c
        Dm = np.array(model.D(q), dtype=float)
        zt1, zt2, zt3, zt4 = q - r(t, 0), v - x2c, th - x3c, w - x4c
        v1, v2, v3 = zt1 - xi1, zt2 - xi2, zt3 - xi3
        a1 = -k1 * zt1 + r(t, 1)
        a2 = q + (coef(model.Cv(q, v), 0) + coef(model.G(q), 0)
                  + Dm @ (dx2c - k2 * zt2 - v1)) / model.K
        a3 = -k3 * zt3 + dx3c - model.K * np.linalg.solve(Dm, v2)
        u = model.J * (dx4c - k4 * zt4 - v3) - model.K * (q - th)
        return u, (a1, a2, a3), c, Dm

    def law(t, x):
        u, alphas, c, Dm = parts(t, x)
        x2c, dx2c, x3c, dx3c, x4c, dx4c, xi1, xi2, xi3 = c
        d = np.empty((9, n))
        for i, (xf, dxf) in enumerate(((x2c, dx2c), (x3c, dx3c), (x4c, dx4c))):
            d[2 * i] = dxf
            d[2 * i + 1] = -2 * zeta * omega_n * dxf - omega_n**2 * (xf - alphas[i])
        d[6] = -k1 * xi1 + (x2c - alphas[0]) + xi2
        d[7] = -k2 * xi2 + np.linalg.solve(Dm, model.K * (x3c - alphas[1] + xi3))
        d[8] = -k3 * xi3 + (x4c - alphas[2])
        return u, d.ravel()

    def init(x0):
        """Filters start at their inputs (chain order) with zero rate; xi = 0."""
        x = np.array(x0, dtype=float)
        if filter_init == "input":
            for i in range(3):
                alphas = parts(0.0, x)[1]
                x[4 * n + 2 * i * n: 4 * n + (2 * i + 1) * n] = alphas[i]
        return x

    law.init = init
    return law, 9 * n


# --------------------------------------------------------------- closed loop


def simulate(law, nc: int, true_model: Model, t_end: float, dt: float = 1e-3,
             x0=None, dist_link=None, dist_motor=None, rtol=1e-10, atol=1e-12):
    """Integrate the true plant under ``law`` with scipy's DOP853; returns (T, X, U)."""
    from scipy.integrate import solve_ivp

    n = true_model.n
    zero = np.zeros(n)
    dl = dist_link or (lambda t: zero)
    dm = dist_motor or (lambda t: zero)

    def f(t, x):
        u, dxc = law(t, x)
        q, v, th, w = x[:n], x[n:2 * n], x[2 * n:3 * n], x[3 * n:4 * n]
        Dm = np.array(true_model.D(q), dtype=float)
        rhs = dl(t) - coef(true_model.Cv(q, v), 0) - coef(true_model.G(q), 0) \
            - true_model.K * (q - th)
        return np.concatenate([v, np.linalg.solve(Dm, rhs), w,
                               (u + dm(t) + true_model.K * (q - th)) / true_model.J, dxc])

    x = np.zeros(4 * n + nc) if x0 is None else np.array(x0, dtype=float)
    if hasattr(law, "init"):
        x = law.init(x)
    m = int(round(t_end / dt))
    T = np.arange(m + 1) * dt
    sol = solve_ivp(f, (0.0, t_end), x, method="DOP853", t_eval=T, rtol=rtol, atol=atol)
    assert sol.success, sol.message
    X = sol.y.T
    U = np.array([law(t, xk)[0] for t, xk in zip(T, X, strict=True)])
    return T, X, U
