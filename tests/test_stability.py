"""The surrogate adaptation loop: margin formula, linear model, and the full closed loop."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fjrun import checks, stability

ROOT = Path(__file__).resolve().parents[1]


def test_margin_is_routh_hurwitz():
    """The Routh ratio > 1 exactly when every root of the cubic has a negative real part;
    the margin is the factor on the adaptation gain (c and sigma together) where the
    first pair of roots crosses: stable just below it, unstable just above."""
    rng = np.random.default_rng(3)
    for _ in range(2000):
        h, kappa = rng.uniform(1, 400), rng.uniform(1, 100)
        d = 10 ** rng.uniform(-2, 3)
        c = 10 ** rng.uniform(0, 7)
        sigma = 10 ** rng.uniform(-4, 0)
        a2, a1, a0 = stability.cubic_coefficients(h, kappa, d, c, sigma)
        roots = np.roots([1.0, a2, a1, a0])
        r = float(stability.routh_ratio(h, kappa, d, c, sigma))
        if abs(r - 1.0) > 1e-6:  # on the boundary, root signs are rounding
            assert (r > 1.0) == bool(np.all(roots.real < 0)), (h, kappa, d, c, sigma, r, roots)
        m = float(stability.margin(h, kappa, d, c, sigma))
        if not np.isfinite(m):
            continue
        for f, want in ((1 - 1e-6, True), (1 + 1e-6, False)):
            a2, a1, a0 = stability.cubic_coefficients(h, kappa, d, m * f * c, m * f * sigma)
            assert bool(np.all(np.roots([1.0, a2, a1, a0]).real < 0)) == want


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
            if np.isinf(m):  # no gain destabilises it: the eta = 0 gain, margin >= target
                assert F == pytest.approx(210 * (2000 + d) / (3.0 * d * 200 * 3.2), rel=1e-12)
                continue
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
    centres, width = stability._link_net(p)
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
    col = res.timeseries["proposed.adapt_margin"].to_numpy()
    rep = checks.initial_report(spec)
    assert rep is not None and rep.worst_joint == 1
    assert col[0] == pytest.approx(rep.exact, rel=1e-12)
    assert col[0] == pytest.approx(float(rep.margins[0]), rel=1e-12)
    # sigma = 0 it would be 210 * 2000.5 / (0.5 * 1200 * 200 * 3.1719) = 1.1037; with the
    # sigma-modification scaled with F_l (sigma = 0.12 F / 1200) the crossing factor 1.1193
    assert col[0] == pytest.approx(1.1193, abs=1e-4)
    assert res.metrics["adapt_margin_min"] == pytest.approx(col.min(), rel=0, abs=0)
    assert stability.warning_of(res.metrics) is None  # > 1 along this run


def test_warning_names_joint_and_margin():
    msg = stability.warning_of({"adapt_margin_min": 0.0091, "adapt_margin_min_1": 0.0091,
                                "adapt_margin_min_2": 3.0})
    assert msg is not None and "0.0091" in msg and "1 of 2 modes" in msg
    assert stability.warning_of({"adapt_margin_min": 1.5}) is None
    assert stability.warning_of({"itae": 1.0}) is None


def test_no_margin_where_the_loop_does_not_exist():
    import fjrun

    for over in (["controller.adaptation_error='true'"], ["controller.rbf.enabled=false"],
                 ["controller.F_l=0"]):
        spec = fjrun.load_spec(ROOT / "experiments" / "paper-nominal-proposed.toml",
                               overrides=["sim.t_end=0.05", *over])
        assert checks.initial_report(spec) is None
        res = fjrun.simulate(spec)
        assert not [c for c in res.timeseries.columns if "adapt_margin" in c]
        assert "adapt_margin_min" not in res.metrics


def test_new_fields_at_defaults_keep_run_ids(monkeypatch):
    """adaptation_gains / target_margin at their defaults are not hashed: the paper
    experiments keep the payload of fjrun 0.1 (its id 6dee197709465fde under the
    version then)."""
    import fjrun
    import fjrun.spec

    monkeypatch.setattr(fjrun.spec, "__version__", "0.1.0")
    from fjrun.spec import run_id

    spec = fjrun.load_spec(ROOT / "experiments" / "paper-nominal-proposed.toml")
    same = fjrun.load_spec(ROOT / "experiments" / "paper-nominal-proposed.toml",
                           overrides=["controller.adaptation_gains='paper'",
                                      "controller.target_margin=4.0"])
    other = fjrun.load_spec(ROOT / "experiments" / "paper-nominal-proposed.toml",
                            overrides=["controller.adaptation_gains='normalised'"])
    assert run_id(spec) == run_id(same) == "6dee197709465fde"
    assert run_id(other) != run_id(spec)


def test_normalised_gains_put_the_margin_at_the_target():
    """On the two-link benchmark, whose paper gains fail the condition on both joints, the
    normalised option gives margin >= target at t = 0 under the bound |psi|^2 <= nodes,
    so the actual margin (|psi|^2 below the bound) is above the target."""
    import fjrun

    path = ROOT / "experiments" / "two-link-nominal-proposed.toml"
    paper = checks.initial_report(fjrun.load_spec(path))
    assert paper is not None and not paper.stable
    spec = fjrun.load_spec(path, overrides=["controller.adaptation_gains='normalised'",
                                            "controller.target_margin=3.0"])
    rep = checks.initial_report(spec)
    assert rep is not None and rep.stable and rep.exact >= 3.0
    # with |psi|^2 = nodes exactly the margin is the target (the gain's definition)
    from fjrun.blocks.controllers.proposed import normalised_link_gains
    from fjrun.build import build

    p = build(spec)
    F = normalised_link_gains(spec, p.n, p.x0[: 4 * p.n])
    ctrl = spec.controller
    M = np.empty(p.n * p.n)
    plant = p.blocks["plant"]
    plant.module.mass_matrix(p.fp, plant.po, np.ascontiguousarray(p.x0[: p.n]), 0, p.n, M, 0,
                             np.empty(max(1, plant.module.work_size(p.n))), 0)
    Dinv = np.linalg.inv(M.reshape(p.n, p.n))
    m = stability.coupled_margin(Dinv, ctrl.h1, ctrl.kappa_l, F, ctrl.eta_l, 5.0)
    assert m == pytest.approx(3.0, rel=1e-9)
    # independently: the coupled linearisation's eigenvalues cross at that factor
    for f, sign in ((1 - 1e-6, -1), (1 + 1e-6, 1)):
        A = stability.linear_system(Dinv, ctrl.h1, ctrl.kappa_l, 3.0 * f * F, ctrl.eta_l, 5.0)
        assert np.sign(np.max(np.linalg.eigvals(A).real)) == sign
