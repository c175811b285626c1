"""Stability condition of the surrogate adaptation loop (the proposed controller).

In the default ``surrogate`` reading the link network adapts on the measurable
stand-in H1 x~1 for the unmeasurable x~2 (and the motor network on H3 x~3 for
x~4). That closes a loop the paper does not analyse. Linearised about a zero
observer error with the RBF regressor psi frozen at its current value, the link
side of the observer-error dynamics is, for n joints (derivation in
docs/reproduction.md, "The surrogate adaptation loop"),

    x~1' = x~2 - H1 x~1
    x~2' = -D^-1 x~1 - kappa_l x~2 + D^-1 u          u = W_l^T psi  (n)
    u'   = -F_l (h1 |psi|^2 x~1 + eta_l u)

whose characteristic polynomial, per eigenvalue d of D^-1 (uniform gains), is

    p(s) = (s + h1)(s + kappa_l)(s + sigma) + d (s + sigma) + d c,
    c = F_l h1 |psi|^2,  sigma = F_l eta_l.

p is Hurwitz iff a2 a1 > a0 (Routh-Hurwitz for a cubic with positive
coefficients). fjrun's **margin** is the factor by which the adaptation gains F_l
(every joint's together, sigma = F_l eta_l with them) may be multiplied before the
coupled linearised loop loses stability: > 1 is stable, and with sigma = 0 it is
the Routh ratio a2 a1 / a0 = (h1 + kappa_l)(h1 kappa_l + d) / (d c).

Exact test (:func:`coupled_margin`): the eigenvalues of the 3n x 3n matrix of the
coupled loop (:func:`linear_system`). With the same F_l on every joint the loop
decouples along the eigenvectors of D^-1, one cubic per mode, and the margin of
each mode is closed form (:func:`mode_margins`; the mode's dominant joints are
the largest entries of its eigenvector). With per-joint gains the modes couple:
the coupled margin is found on the eigenvalues, and the per-mode numbers (with the
gain F_l averaged over the mode's eigenvector) are an approximation, as are the
per-joint margins from the diagonal of D^-1 (:func:`joint_margins`). The motor side
is the same with (h3, kappa_r, F_r, eta_r, J^-1, |psi_r|^2).

An exact nominal model with exact initial estimates keeps the observer error at
zero: the loop is then not excited and a run with an unstable loop looks fine. Any
mismatch (model error, disturbance, initial estimate) excites it.

Nothing here imports the kernels: it takes numbers and arrays, so the check
can run on a spec before a run (validate) and on a stored table (report).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "cubic_coefficients",
    "margin",
    "mode_margins",
    "coupled_margin",
    "joint_margins",
    "linear_system",
    "normalised_gain",
    "MarginReport",
]


def cubic_coefficients(h, kappa, d, c, sigma=0.0):
    """(a2, a1, a0) of p(s) = s^3 + a2 s^2 + a1 s + a0 (arrays broadcast)."""
    h, kappa, d, c, sigma = (np.asarray(v, dtype=np.float64) for v in (h, kappa, d, c, sigma))
    a2 = h + kappa + sigma
    a1 = h * kappa + sigma * (h + kappa) + d
    a0 = sigma * (h * kappa + d) + d * c
    return a2, a1, a0


def margin(h, kappa, d, c, sigma=0.0):
    """The margin of one mode (arrays broadcast): the factor s on the adaptation gain
    (c and sigma both scale with F) at which p(s) = s^3 + a2 s^2 + a1 s + a0 reaches
    a2 a1 = a0; a2 a1 / a0 when sigma = 0 (> 1: stable).

    ``inf`` where c = sigma = 0 (no adaptation: the loop is the observer alone, stable
    for positive gains). With a2 = A + sigma s, a1 = B + sigma (h + kappa) s,
    a0 = s (sigma B + d c), A = h + kappa, B = h kappa + d, the boundary is the
    quadratic sigma^2 (h + kappa) s^2 + [sigma (A (h + kappa) + B) - (sigma B + d c)] s
    + A B = 0, whose smaller positive root is the margin.
    """
    h, kappa, d, c, sigma = np.broadcast_arrays(
        *(np.asarray(v, dtype=np.float64) for v in (h, kappa, d, c, sigma)))
    A = h + kappa
    B = h * kappa + d
    qa = sigma * sigma * (h + kappa)
    qb = sigma * (A * (h + kappa) + B) - (sigma * B + d * c)
    qc = A * B
    with np.errstate(invalid="ignore", divide="ignore"):
        disc = np.sqrt(np.maximum(qb * qb - 4 * qa * qc, 0.0))
        root = 2 * qc / (-qb + disc)  # the smaller root, cancellation-free
    # qb >= 0 or a negative discriminant: no positive crossing, stable for every factor
    out = np.where((qb < 0) & (qb * qb - 4 * qa * qc >= 0), root, np.inf)
    return out[()] if out.ndim == 0 else out


def routh_ratio(h, kappa, d, c, sigma=0.0):
    """The Routh-Hurwitz ratio a2 a1 / a0 of one mode's cubic (> 1: stable); equal to
    :func:`margin` where sigma = 0."""
    a2, a1, a0 = cubic_coefficients(h, kappa, d, c, sigma)
    with np.errstate(divide="ignore"):
        return np.where(a0 > 0, a2 * a1 / np.where(a0 > 0, a0, 1.0), np.inf)


def linear_system(Dinv, h1, kappa_l, F_l, eta_l, psi2):
    """The 3n x 3n matrix A of (x~1, x~2, u)' = A (x~1, x~2, u) (per-joint gains allowed)."""
    Dinv = np.atleast_2d(np.asarray(Dinv, dtype=np.float64))
    n = Dinv.shape[0]
    h1, kappa_l, F_l, eta_l = (np.broadcast_to(np.asarray(v, dtype=np.float64), (n,))
                               for v in (h1, kappa_l, F_l, eta_l))
    eye = np.eye(n)
    A = np.zeros((3 * n, 3 * n))
    A[:n, :n] = -np.diag(h1)
    A[:n, n:2 * n] = eye
    A[n:2 * n, :n] = -Dinv
    A[n:2 * n, n:2 * n] = -np.diag(kappa_l)
    A[n:2 * n, 2 * n:] = Dinv
    A[2 * n:, :n] = -np.diag(F_l * h1 * psi2)
    A[2 * n:, 2 * n:] = -np.diag(F_l * eta_l)
    return A


def joint_margins(Dinv, h1, kappa_l, F_l, eta_l, psi2):
    """Per-joint margins from the diagonal entries (D^-1)_ii: an approximation (exact
    only for a diagonal D^-1); :func:`coupled_margin` is the exact test."""
    Dinv = np.atleast_2d(np.asarray(Dinv, dtype=np.float64))
    d = np.diag(Dinv)
    F_l = np.asarray(F_l, dtype=np.float64)
    return margin(h1, kappa_l, d, F_l * np.asarray(h1) * psi2, F_l * np.asarray(eta_l))


def dominant_joints(weights, share: float = 0.8) -> tuple[int, ...]:
    """1-based joints, largest first, whose squared eigenvector entries reach ``share``."""
    order = np.argsort(-np.asarray(weights))
    out, acc = [], 0.0
    for j in order:
        out.append(int(j) + 1)
        acc += float(weights[j])
        if acc >= share * float(np.sum(weights)):
            break
    return tuple(out)


def mode_margins(Dinv, h1, kappa_l, F_l, eta_l, psi2):
    """(margins, dominant joints) per mode of the coupled loop, weakest first.

    A mode is an eigenvector v_k of (the symmetric) D^-1 with eigenvalue d_k; its
    margin is :func:`margin` with d = d_k and the gain F_l averaged over the mode,
    v_k^T diag(F_l) v_k: exact when F_l is the same on every joint (the 3n x 3n loop
    then decouples into these cubics), an approximation otherwise."""
    Dinv = np.atleast_2d(np.asarray(Dinv, dtype=np.float64))
    n = Dinv.shape[0]
    d, V = np.linalg.eigh(0.5 * (Dinv + Dinv.T))
    F = np.broadcast_to(np.asarray(F_l, dtype=np.float64), (n,))
    W = V * V  # W[j, k]: joint j's share of mode k
    f = F @ W
    m = np.atleast_1d(margin(h1, kappa_l, d, f * h1 * psi2, f * eta_l))
    order = np.argsort(m, kind="stable")
    return m[order], tuple(dominant_joints(W[:, k]) for k in order)


def _max_real(Dinv, h1, kappa_l, F, eta_l, psi2) -> float:
    return float(np.max(np.linalg.eigvals(linear_system(Dinv, h1, kappa_l, F, eta_l,
                                                        psi2)).real))


def coupled_margin(Dinv, h1, kappa_l, F_l, eta_l, psi2, rtol: float = 1e-10,
                   guess: float | None = None) -> float:
    """The exact margin of the coupled loop: the factor s on every joint's F_l at which
    the largest real part of the eigenvalues of linear_system(..., s F_l, ...) reaches
    0 (> 1: stable; inf if no factor up to 1e12 destabilises it).

    Same F_l on every joint: the smallest mode margin (closed form). Per-joint gains:
    bracketed on the eigenvalues (from ``guess``, a nearby margin, where given), then
    the crossing found in log s to ``rtol`` by regula falsi (Illinois), which keeps
    the bracket and converges in a few eigenvalue solves where bisection takes ~40."""
    Dinv = np.atleast_2d(np.asarray(Dinv, dtype=np.float64))
    n = Dinv.shape[0]
    F = np.broadcast_to(np.asarray(F_l, dtype=np.float64), (n,)).copy()
    if not np.any(F > 0):
        return float("inf")
    if np.all(F == F[0]):
        return float(np.min(mode_margins(Dinv, h1, kappa_l, F, eta_l, psi2)[0]))

    def g(s):  # < 0: stable
        return _max_real(Dinv, h1, kappa_l, s * F, eta_l, psi2)

    start = guess if guess is not None and math.isfinite(guess) and guess > 0 else 1.0
    step = 1.05 if guess is not None else 4.0
    lo = hi = start
    g0 = g(start)
    if g0 < 0.0:
        glo = g0
        hi = lo * step
        ghi = g(hi)
        while ghi < 0.0:
            lo, glo, hi = hi, ghi, hi * 4.0
            if hi > 1e12:
                return float("inf")
            ghi = g(hi)
    else:
        ghi = g0
        lo = hi / step
        glo = g(lo)
        while glo >= 0.0:
            hi, ghi, lo = lo, glo, lo / 4.0
            if lo < 1e-12:
                return 0.0
            glo = g(lo)
    # regula falsi in u = log s on [lo, hi] (g(lo) < 0 <= g(hi)), Illinois-modified
    ulo, uhi = math.log(lo), math.log(hi)
    side = 0
    for _ in range(200):  # a few in practice; bisection alone needs ~40 at 1e-10
        if uhi - ulo <= rtol:
            break
        u = (ulo * ghi - uhi * glo) / (ghi - glo)
        if not ulo < u < uhi:
            u = 0.5 * (ulo + uhi)
        gu = g(math.exp(u))
        if gu < 0.0:
            ulo, glo = u, gu
            if side == -1:
                ghi *= 0.5
            side = -1
        else:
            uhi, ghi = u, gu
            if side == 1:
                glo *= 0.5
            side = 1
        if gu == 0.0:
            break
    return float(math.exp(0.5 * (ulo + uhi)))


def normalised_gain(target, h, kappa, d, psi2, eta=0.0):
    """The adaptation gain F that puts one mode's margin (inverse inertia d, regressor
    |psi|^2 = psi2) at ``target``: the gain at which that mode loses stability, divided
    by the target (with eta = 0, F = (h + kappa)(h kappa + d) / (target d h psi2))."""
    h, kappa, d, psi2, eta = (np.asarray(v, dtype=np.float64) for v in (h, kappa, d, psi2, eta))
    target = np.asarray(target, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = margin(h, kappa, d, h * psi2, eta) / target
        # no crossing at any gain (the sigma-modification dominates): the eta = 0 gain,
        # whose margin is the target without it and larger with it
        plain = (h + kappa) * (h * kappa + d) / (target * d * h * psi2)
    return np.where(np.isfinite(out), out, plain)


@dataclass(frozen=True)
class MarginReport:
    """The surrogate loop of one network at one operating point.

    ``exact``: the coupled loop's margin (:func:`coupled_margin`); ``margins`` and
    ``dominant``: per mode, weakest first (exact for equal gains, ``equal_gains``);
    ``diagonal``: the per-joint approximation from diag(D^-1)."""

    network: str  # "link" or "motor"
    margins: np.ndarray
    max_real_eigenvalue: float
    exact: float = float("nan")
    dominant: tuple[tuple[int, ...], ...] = ()
    diagonal: np.ndarray | None = None
    equal_gains: bool = True

    @property
    def worst_joint(self) -> int:
        """1-based joint that dominates the weakest mode."""
        return self.dominant[0][0] if self.dominant else int(np.argmin(self.margins)) + 1

    @property
    def stable(self) -> bool:
        """Exact: every eigenvalue of the coupled linearisation in the left half-plane."""
        return bool(self.max_real_eigenvalue < 0.0)

    def message(self) -> str:
        m = self.exact
        state = "meets" if self.stable else "fails"
        joints = ", ".join(str(j) for j in self.dominant[0]) if self.dominant else "?"
        passing = int(np.sum(self.margins > 1.0))
        kind = "" if self.equal_gains else " (per-joint gains: mode margins approximate)"
        return (f"surrogate adaptation loop ({self.network} network) {state} its stability "
                f"condition: margin {m:.3g} of the coupled linearisation (the factor on F_l "
                f"at which it loses stability; stable if > 1), weakest mode on joint"
                f"{'s' if len(self.dominant[0]) > 1 else ''} {joints}; {passing} of "
                f"{len(self.margins)} modes above 1{kind}. An exact model with exact initial "
                "estimates does not excite the loop; any mismatch does")


def report(network, Dinv, h, kappa, F, eta, psi2) -> MarginReport:
    """Exact (eigenvalues of the coupled loop), per-mode and diagonal margins."""
    Dinv = np.atleast_2d(np.asarray(Dinv, dtype=np.float64))
    n = Dinv.shape[0]
    Fv = np.broadcast_to(np.asarray(F, dtype=np.float64), (n,))
    lam = _max_real(Dinv, h, kappa, Fv, eta, psi2)
    modes, dominant = mode_margins(Dinv, h, kappa, Fv, eta, psi2)
    return MarginReport(network, modes, lam, coupled_margin(Dinv, h, kappa, Fv, eta, psi2),
                        dominant, np.atleast_1d(joint_margins(Dinv, h, kappa, Fv, eta, psi2)),
                        bool(np.all(Fv == Fv[0])))


# ------------------------------------------------------- fjrun's runs and specs


def _link_net(problem):
    """(centres, width) of the link network of a proposed controller's problem (read
    from the controller's module, which imports this one: no import back)."""
    spec = problem.spec
    n = spec.plant.n_joints
    centres, width, _ = problem.blocks["controller"].module._net(spec.controller.rbf, "link",
                                                                 3 * n)
    return centres, float(width)


def applies(spec) -> bool:
    """The surrogate loop exists: proposed controller, surrogate reading, link network on
    and adapting (F_l > 0)."""
    ctrl = spec.controller
    return (ctrl.kind == "proposed" and ctrl.adaptation_error == "surrogate"
            and ctrl.rbf.enabled and float(np.max(np.atleast_1d(ctrl.F_l))) > 0)


def psi_squared(centres: np.ndarray, width: float, xin: np.ndarray) -> np.ndarray:
    """|psi(x)|^2 of the Gaussian RBF layer for each row of xin (rows x inputs)."""
    d2 = ((np.atleast_2d(xin)[:, None, :] - centres[None, :, :]) ** 2).sum(axis=2)
    psi = np.exp(-d2 / (2.0 * width * width))
    return (psi * psi).sum(axis=1)


def _inverse_inertia(problem, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(picked rows, D^-1(q) of the controller's nominal model at those rows of Q).

    At most 201 evenly spaced rows (the arm moves slowly against the output grid);
    every row of shorter tables."""
    plant = problem.blocks["plant"]
    n = problem.n
    rows = Q.shape[0]
    pick = np.unique(np.linspace(0, rows - 1, min(rows, 201)).round().astype(int))
    M = np.empty((pick.size, n * n))
    w = np.empty(max(1, plant.module.work_size(n)))
    for k, r in enumerate(pick):
        q = np.ascontiguousarray(Q[r], dtype=np.float64)
        plant.module.mass_matrix(problem.fp, plant.po, q, 0, n, M[k], 0, w, 0)
    # one batched inverse (one call per row cost ~20 us each)
    return pick, np.linalg.inv(M.reshape(pick.size, n, n))


def _interp_rows(rows: int, pick: np.ndarray, vals: np.ndarray) -> np.ndarray:
    """vals (picks x k) interpolated to every row (rows x k)."""
    if pick.size == rows:
        return vals
    return np.stack([np.interp(np.arange(rows), pick, vals[:, i])
                     for i in range(vals.shape[1])], axis=1)


def _packed_F_l(problem) -> np.ndarray:
    """The link adaptation gain per joint as packed (the 'normalised' option's values)."""
    block = problem.blocks["controller"]
    n = problem.n
    o = block.module.LAYOUT.offsets("params", n=n, **block.packed.dims)["F_l"]
    return np.array(problem.params("controller")[o: o + n], dtype=np.float64)


def margin_columns(problem, cols: dict) -> None:
    """Add ``proposed.adapt_margin`` (the coupled loop's exact margin, :func:`coupled_margin`)
    and ``proposed.adapt_margin_mode_k`` (per mode, k = 1 the weakest) along the run, from
    the stored link positions, motor positions and velocity estimates."""
    spec = problem.spec
    if not applies(spec):
        return
    n = problem.n
    ctrl = spec.controller
    centres, width = _link_net(problem)
    Q = np.stack([cols[f"q_link_{i}"] for i in range(1, n + 1)], axis=1)
    xin = np.concatenate([
        Q, np.stack([cols[f"proposed.dq_link_hat_{i}"] for i in range(1, n + 1)], axis=1),
        np.stack([cols[f"q_motor_{i}"] for i in range(1, n + 1)], axis=1)], axis=1)
    psi2 = psi_squared(centres, width, xin)
    rows = Q.shape[0]
    pick, Dinv = _inverse_inertia(problem, Q)
    F = _packed_F_l(problem)
    h, kappa, eta = ctrl.h1, ctrl.kappa_l, ctrl.eta_l
    if np.all(F == F[0]):
        # one cubic per eigenvalue of D^-1 (entries of D^-1 interpolated between picks)
        Di = _interp_rows(rows, pick, Dinv.reshape(pick.size, n * n)).reshape(rows, n, n)
        d = np.linalg.eigvalsh(0.5 * (Di + np.swapaxes(Di, 1, 2)))
        f = float(F[0])
        modes = np.sort(np.asarray(margin(h, kappa, d, f * h * psi2[:, None], f * eta)), axis=1)
        exact = modes[:, 0]
    else:  # per-joint gains: the eigenvalues at the picked rows, interpolated
        ex = np.empty(pick.size)
        prev = None
        for k, r in enumerate(pick):  # each row from its neighbour's margin
            ex[k] = prev = coupled_margin(Dinv[k], h, kappa, F, eta, psi2[r], guess=prev)
        md = np.array([mode_margins(Dinv[k], h, kappa, F, eta, psi2[r])[0]
                       for k, r in enumerate(pick)])
        exact = _interp_rows(rows, pick, ex[:, None])[:, 0]
        modes = _interp_rows(rows, pick, md)
    cols["proposed.adapt_margin"] = exact
    for k in range(n):
        cols[f"proposed.adapt_margin_mode_{k + 1}"] = modes[:, k]


def warning_of(metrics: dict) -> str | None:
    """The one-line warning for a stored run whose loop failed the exact condition
    (``adapt_margin_min`` <= 1) somewhere along the run."""
    m = metrics.get("adapt_margin_min")
    if m is None or not m <= 1.0:
        return None
    modes = {k: v for k, v in metrics.items() if k.startswith("adapt_margin_min_")}
    passing = sum(1 for v in modes.values() if v > 1.0)
    tail = f"; {passing} of {len(modes)} modes stay above 1" if modes else ""
    return (f"surrogate adaptation loop (link network) fails its stability condition along "
            f"the run: smallest margin {m:.3g} of the coupled linearisation (stable if > 1"
            f"{tail}; an exact model does not excite the loop, any mismatch does; see "
            "docs/reproduction.md)")


# ------------------------------------------------- the explicit solver's step


RK4_REAL_LIMIT = 2.785293563405282  # |h lambda| where rk4's stability region meets the real axis


def solver_warnings(spec) -> list[str]:
    """One line per joint whose motor friction makes the fixed-step rk4 unstable.

    The motor equation's friction B w + fc tanh(w / v_eps) has, about w = 0, the
    stiffness lambda = (B + fc / v_eps) / J [1/s]; rk4 with step h = dt_out / substeps
    is stable on it only if h lambda < 2.785 (its stability region on the negative
    real axis), i.e. fc < (2.785 J / h - B) v_eps. The true plant's values are used
    (it is what is integrated). Adaptive and stiff methods adjust their step."""
    from fjrun.blocks.types import per_joint

    sim = spec.sim
    if sim.method != "rk4":
        return []
    plant = spec.plant
    n = plant.n_joints
    act = getattr(plant, "actual", None)

    def value(name, default):
        v = getattr(act, name, None) if act is not None else None
        if v is None:
            v = getattr(plant, name, default)
        return np.asarray(per_joint(v if v is not None else default, n, f"plant.{name}"),
                          dtype=np.float64)

    fc, J, B, veps = value("fc", 0.0), value("J", 1.0), value("B", 0.0), value("v_eps", 0.01)
    h = sim.dt_out / sim.substeps
    out = []
    for i in range(n):
        if fc[i] <= 0.0:
            continue
        lam = (B[i] + fc[i] / veps[i]) / J[i]
        if h * lam >= RK4_REAL_LIMIT:
            bound = max(0.0, (RK4_REAL_LIMIT * J[i] / h - B[i]) * veps[i])
            out.append(f"joint {i + 1}: the smoothed Coulomb friction (fc = {fc[i]:g} N m, "
                       f"v_eps = {veps[i]:g} rad/s, J = {J[i]:g} kg m^2) has stiffness "
                       f"{lam:.4g} 1/s, beyond rk4's stability limit 2.785 / h = "
                       f"{RK4_REAL_LIMIT / h:.4g} 1/s at h = {h:g} s: rk4 needs fc < "
                       f"{bound:.3g} N m here (or more substeps, a larger v_eps, or "
                       "sim.method = 'ros34pw2')")
    return out
