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
coefficients). The *margin* a2 a1 / a0 is > 1 for a stable loop; with
sigma = 0 it is (h1 + kappa_l)(h1 kappa_l + d) / (d c). The motor side is the
same with (h3, kappa_r, F_r, eta_r, J^-1, |psi_r|^2).

Nothing here imports the kernels: it takes numbers and arrays, so the check
can run on a spec before a run (validate) and on a stored table (report).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "cubic_coefficients",
    "margin",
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
    """Routh-Hurwitz margin a2 a1 / a0 of the surrogate loop (> 1: stable).

    ``inf`` where a0 = 0 (no adaptation and no sigma-modification: the loop is
    the observer alone, stable for positive gains).
    """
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
    """Per-joint margins from the diagonal of D^-1 (exact for a diagonal D^-1)."""
    Dinv = np.atleast_2d(np.asarray(Dinv, dtype=np.float64))
    d = np.diag(Dinv)
    F_l = np.asarray(F_l, dtype=np.float64)
    return margin(h1, kappa_l, d, F_l * np.asarray(h1) * psi2, F_l * np.asarray(eta_l))


def normalised_gain(target, h, kappa, d, psi2, eta=0.0):
    """The adaptation gain F that puts the margin at ``target`` for inverse inertia d and
    regressor |psi|^2 = psi2 (solves a2(F) a1(F) = target a0(F), a quadratic in F;
    with eta = 0 it is F = (h + kappa)(h kappa + d) / (target d h psi2))."""
    h, kappa, d, psi2, eta = (np.asarray(v, dtype=np.float64) for v in (h, kappa, d, psi2, eta))
    # a2 = A + eta F, a1 = B + eta (h + kappa) F, a0 = eta B F + d h psi2 F,
    # with A = h + kappa, B = h kappa + d:  A B + F [eta (A (h + kappa) + B) - target (eta B
    # + d h psi2)] + eta^2 (h + kappa) F^2 = 0; the root of interest is the smaller positive.
    A = h + kappa
    B = h * kappa + d
    qa = eta * eta * (h + kappa)
    qb = eta * (A * (h + kappa) + B) - target * (eta * B + d * h * psi2)
    qc = A * B
    with np.errstate(invalid="ignore", divide="ignore"):
        disc = np.sqrt(np.maximum(qb * qb - 4 * qa * qc, 0.0))
        # the smaller root in the cancellation-free form 2 c / (-b + sqrt(b^2 - 4 a c))
        # (qb < 0 wherever a positive gain reaches the target); qa = 0 gives -qc / qb
        root = 2 * qc / (-qb + disc)
    return np.where(qb < 0, root, np.nan)


@dataclass(frozen=True)
class MarginReport:
    """Margins of one network at one operating point, per joint."""

    network: str  # "link" or "motor"
    margins: np.ndarray
    max_real_eigenvalue: float

    @property
    def worst_joint(self) -> int:
        """1-based joint with the smallest margin."""
        return int(np.argmin(self.margins)) + 1

    @property
    def stable(self) -> bool:
        return bool(np.all(self.margins > 1.0))

    def message(self) -> str:
        j = self.worst_joint
        m = float(self.margins[j - 1])
        state = "fails" if m <= 1.0 else "meets"
        return (f"surrogate adaptation loop ({self.network} network) {state} its stability "
                f"condition at joint {j}: margin {m:.3g} (stable if > 1)")


def report(network, Dinv, h, kappa, F, eta, psi2) -> MarginReport:
    """Margins and the largest real part of the eigenvalues of the linear system."""
    A = linear_system(Dinv, h, kappa, F, eta, psi2)
    lam = float(np.max(np.linalg.eigvals(A).real))
    return MarginReport(network, np.atleast_1d(joint_margins(Dinv, h, kappa, F, eta, psi2)), lam)


# ------------------------------------------------------- fjrun's runs and specs


def _link_net(spec):
    """(centres, width) of the link network of a proposed controller spec."""
    from fjrun.blocks.controllers.proposed import _net

    n = spec.plant.n_joints
    centres, width, _ = _net(spec.controller.rbf, "link", 3 * n)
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


def _inverse_inertia_diag(problem, Q: np.ndarray) -> np.ndarray:
    """diag(D^-1(q)) of the controller's nominal model at each row of Q (rows x n).

    Evaluated at most at 201 evenly spaced rows and interpolated in between (the
    arm moves slowly against the output grid); exact rows for shorter tables."""
    plant = problem.blocks["plant"]
    n = problem.n
    rows = Q.shape[0]
    pick = np.unique(np.linspace(0, rows - 1, min(rows, 201)).round().astype(int))
    M = np.empty((pick.size, n * n))
    w = np.empty(max(1, plant.module.work_size(n)))
    for k, r in enumerate(pick):
        q = np.ascontiguousarray(Q[r], dtype=np.float64)
        plant.module.mass_matrix(problem.fp, plant.po, q, 0, n, M[k], 0, w, 0)
    # one batched inverse (one call per row cost ~20 us each, most of a run's margin columns)
    out = np.linalg.inv(M.reshape(pick.size, n, n)).diagonal(axis1=1, axis2=2)
    if pick.size == rows:
        return out
    return np.stack([np.interp(np.arange(rows), pick, out[:, i]) for i in range(n)], axis=1)


def _packed_F_l(problem) -> np.ndarray:
    """The link adaptation gain per joint as packed (the 'normalised' option's values)."""
    from fjrun.blocks.controllers.proposed import F_L

    n = problem.n
    return np.array(problem.params("controller")[F_L * n: (F_L + 1) * n], dtype=np.float64)


def margin_columns(problem, cols: dict) -> None:
    """Add ``proposed.adapt_margin_i``: the link loop's margin per joint along the run,
    from the stored link positions, motor positions and velocity estimates."""
    spec = problem.spec
    if not applies(spec):
        return
    n = problem.n
    ctrl = spec.controller
    centres, width = _link_net(spec)
    Q = np.stack([cols[f"q_link_{i}"] for i in range(1, n + 1)], axis=1)
    xin = np.concatenate([
        Q, np.stack([cols[f"proposed.dq_link_hat_{i}"] for i in range(1, n + 1)], axis=1),
        np.stack([cols[f"q_motor_{i}"] for i in range(1, n + 1)], axis=1)], axis=1)
    psi2 = psi_squared(centres, width, xin)
    d = _inverse_inertia_diag(problem, Q)
    F = _packed_F_l(problem)
    for i in range(n):
        cols[f"proposed.adapt_margin_{i + 1}"] = margin(
            ctrl.h1, ctrl.kappa_l, d[:, i], F[i] * ctrl.h1 * psi2, F[i] * ctrl.eta_l)


def initial_report(spec) -> MarginReport | None:
    """The link loop's margins at the initial state (None where the loop does not exist)."""
    if not applies(spec):
        return None
    from fjrun.build import build

    problem = build(spec)
    n = problem.n
    ctrl = spec.controller
    x0 = problem.x0
    q = x0[0:n]
    z1 = np.array([x0[problem.state_index(f"proposed.z1_{i}")] for i in range(1, n + 1)])
    z2 = np.array([x0[problem.state_index(f"proposed.z2_{i}")] for i in range(1, n + 1)])
    xin = np.concatenate([q, z2 + ctrl.kappa_l * (q - z1), x0[2 * n: 3 * n]])
    centres, width = _link_net(spec)
    psi2 = float(psi_squared(centres, width, xin)[0])
    plant = problem.blocks["plant"]
    M = np.empty(n * n)
    w = np.empty(max(1, plant.module.work_size(n)))
    plant.module.mass_matrix(problem.fp, plant.po, np.ascontiguousarray(q), 0, n, M, 0, w, 0)
    Dinv = np.linalg.inv(M.reshape(n, n))
    return report("link", Dinv, ctrl.h1, ctrl.kappa_l, _packed_F_l(problem), ctrl.eta_l, psi2)


def warning_of(metrics: dict) -> str | None:
    """The one-line warning for a stored run whose loop failed the condition somewhere."""
    joint_margins_ = {k: v for k, v in metrics.items() if k.startswith("adapt_margin_min_")}
    if not joint_margins_:
        return None
    key = min(joint_margins_, key=joint_margins_.get)
    m = joint_margins_[key]
    if not m <= 1.0:
        return None
    j = key.rsplit("_", 1)[1]
    return (f"surrogate adaptation loop (link network) fails its stability condition along "
            f"the run at joint {j}: smallest margin {m:.3g} (stable if > 1; "
            "see docs/reproduction.md)")
