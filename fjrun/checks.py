"""Checks of a spec before it runs (``fjrun validate``): the surrogate adaptation
loop's margins at the initial state (fjrun.stability), from the built problem.

Kept apart from fjrun.stability, which the proposed controller imports: this
module builds the problem, so it may not be imported by any block.
"""

from __future__ import annotations

import numpy as np

from fjrun.stability import MarginReport, _link_net, _packed_F_l, applies, psi_squared, report

__all__ = ["initial_report"]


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
    centres, width = _link_net(problem)
    psi2 = float(psi_squared(centres, width, xin)[0])
    plant = problem.blocks["plant"]
    M = np.empty(n * n)
    w = np.empty(max(1, plant.module.work_size(n)))
    plant.module.mass_matrix(problem.fp, plant.po, np.ascontiguousarray(q), 0, n, M, 0, w, 0)
    Dinv = np.linalg.inv(M.reshape(n, n))
    return report("link", Dinv, ctrl.h1, ctrl.kappa_l, _packed_F_l(problem), ctrl.eta_l, psi2)
