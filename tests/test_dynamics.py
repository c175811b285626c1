"""Compiled multi-joint rigid-body dynamics (fjrun.dynamics) against known answers.

- D(q), C(q, v) v, G(q) against Pinocchio (crba, nonLinearEffects, computeGeneralizedGravity,
  rnea) at random states: planar arm n = 2, 3 (Pinocchio model built from the convention in
  tests/reference/arms.py, not from fjrun's packing), the Panda's seven arm joints, and a
  branching tree with unaligned axes. Measured max abs error over 200 random states: D 5e-15,
  G 1.4e-14, C v 5.7e-14, rnea 8.5e-14 (planar n = 3 and Panda); the tolerance 1e-10 is the issue's.
- n = 1 planar arm with I = D - m lc^2 against the single-link model exactly.
- mass_and_bias's memo (D and the rotations of its last call): the bits of a fresh
  scratch at the same q with another v, for other parameters at the same q, for -0.0
  in place of 0.0 and for a NaN q; a planted D is returned (the memo is used).
- Energy of the unforced undamped flexible-joint plant conserved (n = 2, 7): DOP853 at
  rtol = atol = 1e-12, measured drift 1.1e-11 J (n = 2, 2 s) and 1.5e-11 J (n = 7, 0.5 s);
  bound 1e-9 J (about 70 x).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fjrun.dynamics import (
    coriolis,
    gravity,
    inverse_dynamics,
    kinetic_potential,
    mass_and_bias,
    mass_matrix,
    nonlinear_effects,
    pack_planar,
    packed_size,
    work_size,
)

TOL = 1e-10  # the required bound; measured agreement is <1e-13 (see the module docstring)


def terms(fp, po, n, q, v):
    """D, C v, G from the compiled kernels, through offsets into larger arrays."""
    pad = 3
    w = np.full(pad + work_size(n), np.nan)
    qq = np.concatenate([np.full(pad, np.nan), q])
    vv = np.concatenate([np.full(pad + 1, np.nan), v])
    M = np.full(pad + n * n, np.nan)
    out = np.full(pad + 2 * n, np.nan)
    mass_matrix(fp, po, qq, pad, n, M, pad, w, pad)
    coriolis(fp, po, qq, pad, vv, pad + 1, n, out, pad, w, pad)
    gravity(fp, po, qq, pad, n, out, pad + n, w, pad)
    return M[pad:].reshape(n, n), out[pad : pad + n].copy(), out[pad + n :].copy()


def random_planar(rng, n):
    m = rng.uniform(0.5, 5.0, n)
    l = rng.uniform(0.2, 1.0, n)
    lc = l * rng.uniform(0.05, 0.95, n)
    I = rng.uniform(0.005, 0.3, n)
    return m, l, lc, I


def test_sizes():
    assert packed_size(3) == pack_planar([1, 1, 1], [1, 1, 1], [0.5] * 3, [0.1] * 3).size
    assert work_size(2) < work_size(3)


def test_single_link_limit_exact():
    """n = 1, I = D - m lc^2: D(q) = D, C v = 0, G = m g lc sin q (to rounding)."""
    m, lc, Dval, g = 2.0, 1.0, 2.0, 9.81
    fp = pack_planar([m], [1.0], [lc], [Dval - m * lc * lc], g)
    for q in np.linspace(-3.0, 3.0, 13):
        M, cv, G = terms(fp, 0, 1, np.array([q]), np.array([2.5]))
        assert M[0, 0] == pytest.approx(Dval, rel=1e-15, abs=0)
        assert cv[0] == 0.0
        assert G[0] == pytest.approx(m * g * lc * np.sin(q), rel=1e-14, abs=1e-15)


def test_two_arms_at_two_offsets():
    """The same kernels on a nominal model and a true plant stored side by side in one array."""
    rng = np.random.default_rng(3)
    a = pack_planar(*random_planar(rng, 2))
    b = pack_planar(*random_planar(rng, 2))
    fp = np.concatenate([a, b])
    q, v = rng.uniform(-2, 2, 2), rng.uniform(-2, 2, 2)
    for own, po in ((a, 0), (b, a.size)):
        for x, y in zip(terms(fp, po, 2, q, v), terms(own, 0, 2, q, v), strict=True):
            np.testing.assert_array_equal(x, y)


def _fused(fp, n, q, v, w):
    M = np.full(n * n, np.nan)
    out = np.full(n, np.nan)
    mass_and_bias(fp, 0, q, 0, v, 0, n, M, 0, out, 0, w, 0)
    return M, out


def _bits(a):
    return np.ascontiguousarray(a).view(np.int64)


def test_mass_and_bias_memo_gives_the_bits_of_a_fresh_pass():
    """mass_and_bias remembers D and the rotations for the (parameters, q) of its last
    call: a call at the same q (another v) must give the bits a fresh scratch gives, and
    neither other parameters at the same q, nor -0.0 for 0.0, nor a NaN may hit."""
    rng = np.random.default_rng(5)
    n = 3
    a = pack_planar(*random_planar(rng, n))
    b = pack_planar(*random_planar(rng, n))
    q = rng.uniform(-2, 2, n)
    v1, v2 = rng.uniform(-2, 2, n), rng.uniform(-2, 2, n)
    w = np.full(work_size(n), np.nan)

    def fresh(fp, q, v):
        return _fused(fp, n, q, v, np.full(work_size(n), np.nan))

    for fp, qq, v in ((a, q, v1), (a, q, v2), (b, q, v2), (a, q, v1)):
        got, want = _fused(fp, n, qq, v, w), fresh(fp, qq, v)
        for g, f in zip(got, want, strict=True):
            np.testing.assert_array_equal(_bits(g), _bits(f))
    # the memo is used: its D stands in for the CRBA (a planted D comes back)
    memo_d = slice(work_size(n) - n * n, None)  # D, the memo's last n^2 floats
    _fused(a, n, q, v1, w)
    w[memo_d] = 7.0
    assert np.all(_fused(a, n, q, v1, w)[0] == 7.0)
    # a signed zero or a NaN in q is never taken for the remembered q
    qz = np.array([0.0, 0.5, -1.0])
    _fused(a, n, qz, v1, w)
    w[memo_d] = 7.0
    qn = qz.copy()
    qn[0] = -0.0
    np.testing.assert_array_equal(_bits(_fused(a, n, qn, v1, w)[0]), _bits(fresh(a, qn, v1)[0]))
    qn[1] = np.nan  # D depends on q[1:] only
    for _ in range(2):  # the second call finds its own NaN q in the memo: no hit either
        got = _fused(a, n, qn, v1, w)[0]
        w[memo_d] = 7.0
        assert np.isnan(got[0]) and not np.any(got == 7.0)


def test_planar_energy_terms_closed_form_two_link():
    """Two-link textbook D(q) (Spong): d11 = m1 lc1^2 + m2 (l1^2 + lc2^2 + 2 l1 lc2 cos q2) + I1 + I2."""
    m, l, lc, I = [6.5225, 2.0458], [0.26, 0.26], [0.0983, 0.0229], [0.1213, 0.01616]
    fp = pack_planar(m, l, lc, I, 9.81)
    rng = np.random.default_rng(0)
    for _ in range(5):
        q, v = rng.uniform(-3, 3, 2), rng.uniform(-4, 4, 2)
        M, cv, G = terms(fp, 0, 2, q, v)
        c2 = np.cos(q[1])
        d11 = m[0] * lc[0] ** 2 + m[1] * (l[0] ** 2 + lc[1] ** 2 + 2 * l[0] * lc[1] * c2) + I[0] + I[1]
        d12 = m[1] * (lc[1] ** 2 + l[0] * lc[1] * c2) + I[1]
        d22 = m[1] * lc[1] ** 2 + I[1]
        h = -m[1] * l[0] * lc[1] * np.sin(q[1])
        cv_ref = [h * v[1] ** 2 + 2 * h * v[0] * v[1], -h * v[0] ** 2]
        s1, s12 = np.sin(q[0]), np.sin(q[0] + q[1])
        G_ref = [9.81 * ((m[0] * lc[0] + m[1] * l[0]) * s1 + m[1] * lc[1] * s12), 9.81 * m[1] * lc[1] * s12]
        np.testing.assert_allclose(M, [[d11, d12], [d12, d22]], rtol=0, atol=TOL)
        np.testing.assert_allclose(cv, cv_ref, rtol=0, atol=TOL)
        np.testing.assert_allclose(G, G_ref, rtol=0, atol=TOL)


# ------------------------------------------------------------------ against Pinocchio
def _check_against_pin(fp, model, n, rng, q_span=3.0, count=20):
    pytest.importorskip("pinocchio")
    from tests.reference.arms import pin_terms

    worst = np.zeros(4)
    for _ in range(count):
        q, v, a = rng.uniform(-q_span, q_span, n), rng.uniform(-5, 5, n), rng.uniform(-5, 5, n)
        M, cv, G = terms(fp, 0, n, q, v)
        D, Cv, Gp, _ = pin_terms(model, q, v)
        import pinocchio as pin

        tau = np.zeros(n)
        w = np.zeros(work_size(n))
        inverse_dynamics(fp, 0, q, 0, v, 0, a, 0, n, tau, 0, w, 0)
        tau_pin = pin.rnea(model, model.createData(), q, v, a)
        h = np.zeros(n)
        nonlinear_effects(fp, 0, q, 0, v, 0, n, h, 0, w, 0)
        err = [abs(M - D).max(), abs(cv - Cv).max(), abs(G - Gp).max(),
               max(abs(tau - tau_pin).max(), abs(h - Cv - Gp).max())]
        worst = np.maximum(worst, err)
        np.testing.assert_allclose(M, M.T, rtol=0, atol=0)
    assert worst.max() < TOL, f"max abs error D, Cv, G, rnea/nle: {worst}"
    return worst


@pytest.mark.parametrize("n", [2, 3])
def test_planar_against_pinocchio(n):
    pytest.importorskip("pinocchio")
    from tests.reference.arms import planar_model

    rng = np.random.default_rng(10 + n)
    m, l, lc, I = random_planar(rng, n)
    _check_against_pin(pack_planar(m, l, lc, I, 9.81), planar_model(m, l, lc, I, 9.81), n, rng)


def test_panda_against_pinocchio():
    pytest.importorskip("pinocchio")
    from fjrun.dynamics.urdf import pack_urdf
    from tests.reference.arms import panda_model

    fp, names = pack_urdf("panda", g=9.81)
    assert names == [f"panda_joint{i}" for i in range(1, 8)]  # fingers (prismatic) locked
    _check_against_pin(fp, panda_model(9.81), 7, np.random.default_rng(7), q_span=2.8)


def test_branching_tree_against_pinocchio():
    """A tree (two branches off body 0), random placements and unaligned axes."""
    pin = pytest.importorskip("pinocchio")
    from fjrun.dynamics.urdf import pack_model

    rng = np.random.default_rng(5)
    model = pin.Model()
    parents = [0, 1, 2, 1, 4]  # Pinocchio joint ids: 1 is the root body, two branches
    for i, p in enumerate(parents):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        place = pin.SE3(pin.exp3(rng.normal(size=3)), rng.uniform(-0.5, 0.5, 3))
        jid = model.addJoint(p, pin.JointModelRevoluteUnaligned(axis), place, f"j{i}")
        A = rng.normal(size=(3, 3))
        model.appendBodyToJoint(jid, pin.Inertia(rng.uniform(0.5, 3), rng.uniform(-0.3, 0.3, 3),
                                                 A @ A.T + 0.1 * np.eye(3)), pin.SE3.Identity())
    model.armature = rng.uniform(0.0, 0.2, 5)
    model.gravity = pin.Motion(np.array([0.0, 0.0, -9.81]), np.zeros(3))
    _check_against_pin(pack_model(model, 9.81), model, 5, rng)


def test_kinetic_potential_against_pinocchio():
    pin = pytest.importorskip("pinocchio")
    from fjrun.dynamics.urdf import pack_urdf
    from tests.reference.arms import panda_model

    fp, _ = pack_urdf("panda")
    model = panda_model()
    data = model.createData()
    rng = np.random.default_rng(2)
    w = np.zeros(work_size(7) + 49)
    for _ in range(5):
        q, v = rng.uniform(-2, 2, 7), rng.uniform(-2, 2, 7)
        kin, pot = kinetic_potential(fp, 0, q, v, 7, w)
        assert kin == pytest.approx(pin.computeKineticEnergy(model, data, q, v), rel=1e-12)
        assert pot == pytest.approx(pin.computePotentialEnergy(model, data, q), abs=1e-10)


# ------------------------------------------------------------- energy conservation
def _flexible_rhs(fp, n, k, J):
    M = np.zeros(n * n)
    h = np.zeros(2 * n)
    w = np.zeros(work_size(n))

    def rhs(t, x):
        q, v, th, om = x[:n], x[n : 2 * n], x[2 * n : 3 * n], x[3 * n :]
        mass_matrix(fp, 0, x, 0, n, M, 0, w, 0)
        coriolis(fp, 0, x, 0, x, n, n, h, 0, w, 0)
        gravity(fp, 0, x, 0, n, h, n, w, 0)
        spring = k * (q - th)
        # D q'' + C q' + G + K (q - theta) = 0;  J theta'' + K (theta - q) = 0
        acc = np.linalg.solve(M.reshape(n, n), -h[:n] - h[n:] - spring)
        return np.concatenate([v, acc, om, spring / J])

    return rhs


def _energy(fp, n, k, J, x):
    w = np.zeros(work_size(n) + n * n)
    kin, pot = kinetic_potential(fp, 0, x[:n], x[n : 2 * n], n, w)
    th, om = x[2 * n : 3 * n], x[3 * n :]
    return kin + pot + 0.5 * np.sum(J * om**2) + 0.5 * np.sum(k * (x[:n] - th) ** 2)


def _drift(fp, n, k, J, x0, t_end):
    sol = solve_ivp(_flexible_rhs(fp, n, k, J), (0.0, t_end), x0, method="DOP853", rtol=1e-12,
                    atol=1e-12, dense_output=False, t_eval=np.linspace(0.0, t_end, 41))
    assert sol.status == 0
    E = np.array([_energy(fp, n, k, J, sol.y[:, i]) for i in range(sol.y.shape[1])])
    swing = np.ptp([_energy(fp, n, k, J, np.concatenate([sol.y[:n, i], 0 * sol.y[n:, i]]))
                    for i in range(sol.y.shape[1])])  # how much energy moves between forms
    return np.max(np.abs(E - E[0])), swing


def test_energy_conserved_planar_two_link():
    """Pelican arm, k = [10, 1], J = [0.1, 0.005]: measured drift 1.1e-11 J over 2 s (swing 10 J)."""
    fp = pack_planar([6.5225, 2.0458], [0.26, 0.26], [0.0983, 0.0229], [0.1213, 0.01616])
    k, J = np.array([10.0, 1.0]), np.array([0.1, 0.005])
    x0 = np.array([1.0, -0.5, 0.7, 0.2, 0.0, 0.0, 0.0, 0.0])
    drift, swing = _drift(fp, 2, k, J, x0, 2.0)
    assert swing > 1.0  # the motion is not trivial: energy really moves between forms
    assert drift < 1e-9, drift


def test_energy_conserved_panda():
    """Panda, k = 100 N m/rad, J = FR3 reflected rotor inertias: measured drift 1.5e-11 J over 0.5 s."""
    pytest.importorskip("pinocchio")
    from fjrun.dynamics.urdf import pack_urdf

    fp, _ = pack_urdf("panda")
    k = np.full(7, 100.0)
    J = np.array([0.6057, 0.6057, 0.4625, 0.4625, 0.2055, 0.2055, 0.2055])
    x0 = np.concatenate([[0.3, -0.4, 0.5, -1.8, 0.2, 1.2, 0.4], np.zeros(7),
                         [0.2, -0.3, 0.4, -1.7, 0.3, 1.1, 0.5], np.zeros(7)])
    drift, swing = _drift(fp, 7, k, J, x0, 0.5)
    assert swing > 0.1
    assert drift < 1e-9, drift


# ------------------------------------------------------------------- bad input
def test_planar_bad_lists_name_the_field():
    with pytest.raises(ValueError, match=r"plant\.lc: expected 2 values"):
        pack_planar([1.0, 1.0], [1.0, 1.0], [0.5], [0.1, 0.1])
    with pytest.raises(ValueError, match=r"plant\.m: masses must be positive"):
        pack_planar([1.0, -1.0], [1.0, 1.0], [0.5, 0.5], [0.1, 0.1])


def test_urdf_without_pinocchio_says_what_to_install(monkeypatch):
    import sys

    from fjrun.dynamics.urdf import RobotsMissing, pack_urdf

    monkeypatch.setitem(sys.modules, "pinocchio", None)  # import pinocchio now fails
    with pytest.raises(RobotsMissing, match=r"pip install 'fjrun\[robots\]'"):
        pack_urdf("panda")


def test_urdf_bad_names():
    pytest.importorskip("pinocchio")
    from fjrun.dynamics.urdf import pack_urdf

    with pytest.raises(ValueError, match=r"plant\.urdf: no robot 'no_such_arm'"):
        pack_urdf("no_such_arm")
    with pytest.raises(ValueError, match=r"plant\.joints: no joint 'elbow'"):
        pack_urdf("panda", ["panda_joint1", "elbow"])
    with pytest.raises(ValueError, match=r"plant\.joints: joint 'panda_finger_joint1' is "):
        pack_urdf("panda", ["panda_joint1", "panda_finger_joint1"])


def test_urdf_subset_of_joints_against_pinocchio():
    """Joints 1, 2, 4 of the Panda free, the rest locked at neutral (buildReducedModel)."""
    pin = pytest.importorskip("pinocchio")
    from fjrun.dynamics.urdf import pack_urdf, robot_urdf

    free = ["panda_joint1", "panda_joint2", "panda_joint4"]
    fp, names = pack_urdf("panda", free)
    assert names == free
    full = pin.buildModelFromUrdf(str(robot_urdf("panda")))
    lock = [full.getJointId(n) for n in full.names[1:] if n not in free]
    model = pin.buildReducedModel(full, lock, pin.neutral(full))
    _check_against_pin(fp, model, 3, np.random.default_rng(4))
