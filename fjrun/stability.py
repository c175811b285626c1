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
