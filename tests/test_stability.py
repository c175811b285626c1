"""The surrogate adaptation loop: margin formula, linear model, and the full closed loop."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fjrun import stability

ROOT = Path(__file__).resolve().parents[1]


def test_margin_is_routh_hurwitz():
    """margin > 1 exactly when every root of the cubic has a negative real part."""
    rng = np.random.default_rng(3)
    for _ in range(2000):
        h, kappa = rng.uniform(1, 400), rng.uniform(1, 100)
        d = 10 ** rng.uniform(-2, 3)
        c = 10 ** rng.uniform(0, 7)
        sigma = 10 ** rng.uniform(-4, 0)
        a2, a1, a0 = stability.cubic_coefficients(h, kappa, d, c, sigma)
        roots = np.roots([1.0, a2, a1, a0])
        m = float(stability.margin(h, kappa, d, c, sigma))
        if abs(m - 1.0) < 1e-6:
            continue  # on the boundary, root signs are rounding
        assert (m > 1.0) == bool(np.all(roots.real < 0)), (h, kappa, d, c, sigma, m, roots)


def test_linear_system_is_the_cubic():
    """For a diagonal D^-1 the 3n x 3n matrix has exactly the per-joint cubic's roots."""
    d = np.array([0.5, 64.0])
    psi2 = 3.2
    A = stability.linear_system(np.diag(d), 200.0, 10.0, 1200.0, 1e-4, psi2)
    ev = np.sort_complex(np.linalg.eigvals(A))
    want = []
    for di in d:
        a2, a1, a0 = stability.cubic_coefficients(200.0, 10.0, di, 1200.0 * 200.0 * psi2, 0.12)
        want += list(np.roots([1.0, a2, a1, a0]))
    np.testing.assert_allclose(ev, np.sort_complex(np.array(want)), rtol=1e-9)


def test_margin_of_the_issue_examples():
    # single link, d = 0.5, |psi|^2 = 3.2, sigma = 0: (210)(2000.5) / (0.5 * 1200 * 200 * 3.2)
    assert float(stability.margin(200, 10, 0.5, 1200 * 200 * 3.2)) == pytest.approx(
        210 * 2000.5 / (0.5 * 1200 * 200 * 3.2), rel=1e-14)
    # the two-link arm's light joint (d about 64) fails about a hundredfold
    assert float(stability.margin(200, 10, 64.0, 1200 * 200 * 3.2)) < 0.02


def test_normalised_gain_hits_the_target():
    for eta in (0.0, 1e-4, 1e-2):
        for d in (0.5, 64.0, 1000.0):
            F = float(stability.normalised_gain(3.0, 200.0, 10.0, d, 3.2, eta))
            assert F > 0
            m = float(stability.margin(200.0, 10.0, d, F * 200.0 * 3.2, F * eta))
            assert m == pytest.approx(3.0, rel=1e-9)


def _closed_loop_jacobian(spec):
    """Finite-difference Jacobian of fjrun's whole right-hand side at t = 0, x0."""
    from fjrun.blocks.loop import rhs
    from fjrun.build import build

    p = build(spec)
    x = p.x0.copy()
    nx = x.size
    J = np.empty((nx, nx))
    for j in range(nx):
        h = 1e-7 * max(1.0, abs(x[j]))
        xp, xm = x.copy(), x.copy()
        xp[j] += h
        xm[j] -= h
        J[:, j] = (rhs(0.0, xp, *p.args) - rhs(0.0, xm, *p.args)) / (2 * h)
    return p, J


def test_full_closed_loop_has_the_predicted_ringing_pair():
    """The oscillatory pair of the linearised closed loop is the cubic's (measured: equal to
    8 digits; asserted to 1e-5 relative, finite differences of step 1e-7)."""
    import fjrun

    spec = fjrun.load_spec(ROOT / "experiments" / "paper-nominal-proposed.toml",
                           overrides=["sim.t_end=0.1"])
    p, J = _closed_loop_jacobian(spec)
    ev = np.linalg.eigvals(J)
    pair = ev[np.argmax(ev.imag)]
    ctrl = spec.controller
    x = p.x0
    z1, z2 = x[p.state_index("proposed.z1_1")], x[p.state_index("proposed.z2_1")]
    xin = np.array([x[0], z2 + ctrl.kappa_l * (x[0] - z1), x[2]])
    centres, width = stability._link_net(spec)
    psi2 = float(stability.psi_squared(centres, width, xin)[0])
    a2, a1, a0 = stability.cubic_coefficients(
        ctrl.h1, ctrl.kappa_l, 1.0 / spec.plant.D, ctrl.F_l * ctrl.h1 * psi2, ctrl.F_l * ctrl.eta_l)
    roots = np.roots([1.0, a2, a1, a0])
    want = roots[np.argmax(roots.imag)]
    assert abs(pair - want) / abs(want) < 1e-5, (pair, want)


def test_margin_along_the_run_is_stored_and_matches_the_initial_check():
    """The stored margin signal at t = 0 equals the spec check at the initial state, and
    the smallest margin is a metric (paper nominal run, 0.2 s)."""
    import fjrun

    spec = fjrun.load_spec(ROOT / "experiments" / "paper-nominal-proposed.toml",
                           overrides=["sim.t_end=0.2"])
    res = fjrun.simulate(spec)
    col = res.timeseries["proposed.adapt_margin_1"].to_numpy()
    rep = stability.initial_report(spec)
    assert rep is not None and rep.worst_joint == 1
    assert col[0] == pytest.approx(float(rep.margins[0]), rel=1e-12)
    # 210 * 2000.5 / (0.5 * 1200 * 200 * |psi|^2) with sigma-modification, |psi|^2 = 3.1719
    assert col[0] == pytest.approx(1.1176, abs=1e-4)
    assert res.metrics["adapt_margin_min"] == pytest.approx(col.min(), rel=0, abs=0)
    assert stability.warning_of(res.metrics) is None  # > 1 along this run


def test_warning_names_joint_and_margin():
    msg = stability.warning_of({"adapt_margin_min_1": 3.0, "adapt_margin_min_2": 0.0091})
    assert msg is not None and "joint 2" in msg and "0.0091" in msg
    assert stability.warning_of({"itae": 1.0}) is None


def test_no_margin_where_the_loop_does_not_exist():
    import fjrun

    for over in (["controller.adaptation_error='true'"], ["controller.rbf.enabled=false"],
                 ["controller.F_l=0"]):
        spec = fjrun.load_spec(ROOT / "experiments" / "paper-nominal-proposed.toml",
                               overrides=["sim.t_end=0.05", *over])
        assert stability.initial_report(spec) is None
        res = fjrun.simulate(spec)
        assert not [c for c in res.timeseries.columns if "adapt_margin" in c]
        assert "adapt_margin_min" not in res.metrics
