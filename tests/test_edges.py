"""Edge cases an expert review found: the smooth start in every controller, motor
friction in the model-based laws, per-joint torque limits in the metrics, malformed
kinematic trees, the exact stability test of the surrogate loop, URDF data, encoders.

Each number is checked against an independent computation: a formula written here,
an eigenvalue solve, or Pinocchio.
"""

import math

import numpy as np
import pytest
from conftest import spec_dict

from fjrun.build import build
from fjrun.simulation import simulate
from fjrun.spec import spec_from_dict

CONTROLLERS = ("pd", "singular-perturbation", "backstepping", "cf-backstepping", "dsc",
               "proposed")


def _smoothstep(u):
    u = np.clip(u, 0.0, 1.0)
    return 126 * u**5 - 420 * u**6 + 540 * u**7 - 315 * u**8 + 70 * u**9


def _evaluate(problem, t, x):
    from fjrun.blocks.layout import IT_NW
    from fjrun.blocks.loop import closed_loop

    dx = np.empty_like(x)
    y = np.empty(len(problem.signal_names))
    w = np.empty(int(problem.it[IT_NW]))
    closed_loop(t, np.ascontiguousarray(x, dtype=np.float64), dx, y, w, *problem.args)
    return dx, y


# ------------------------------------------------------------------ smooth start


@pytest.mark.parametrize("kind", CONTROLLERS)
def test_every_controller_tracks_and_is_scored_on_the_blended_reference(kind):
    """q_r(t) = q0 + s(t / T) (sin t - q0) for t < T (the formula here, not fjrun's):
    the stored error and the controller's own first error are q_link - q_r."""
    T, q0 = 0.4, 0.3
    d = spec_dict(kind, reference={"smooth_start": T}, sim={"t_end": 0.6, "dt_out": 0.01})
    d["plant"] = {"initial": {"q_link": q0, "q_motor": q0 + 2.0 * 9.81 * 1.0 * math.sin(q0) / 10}}
    df = simulate(spec_from_dict(d)).timeseries
    t = df["t"].to_numpy()
    qr = np.where(t < T, q0 + _smoothstep(t / T) * (np.sin(t) - q0), np.sin(t))
    ql = df["q_link_1"].to_numpy()
    np.testing.assert_allclose(df["q_ref_1"].to_numpy(), qr, rtol=0, atol=1e-14)
    np.testing.assert_allclose(df["e_1"].to_numpy(), ql - qr, rtol=0, atol=1e-14)
    first = {"backstepping": "backstepping.z1_1", "dsc": "dsc.S1_1",
             "cf-backstepping": None, "pd": None, "singular-perturbation": None,
             "proposed": None}[kind]
    if first is not None:
        np.testing.assert_allclose(df[first].to_numpy(), ql - qr, rtol=0, atol=1e-14)


def test_backstepping_from_rest_on_the_blended_reference_keeps_every_z_at_zero():
    """From the equilibrium q_r(0) = q0 at rest, the blended reference and its four
    derivatives start at (q0, 0, 0, 0, 0): z = 0 at t = 0, and on the nominal model
    V' = -sum c z^2 keeps z = 0, so the tracking error stays at rounding level. A law
    on the raw reference sin t starts with z2 = -1 and leaves e of order 0.1."""
    q0 = 0.3
    d = spec_dict("backstepping", reference={"smooth_start": 0.5},
                  sim={"t_end": 1.0, "rtol": 1e-10, "atol": 1e-12})
    d["plant"] = {"initial": {"q_link": q0, "q_motor": q0 + 2.0 * 9.81 * math.sin(q0) / 10.0}}
    df = simulate(spec_from_dict(d)).timeseries
    z = np.abs(df[[f"backstepping.z{i}_1" for i in range(1, 5)]].to_numpy())
    assert np.max(np.abs(df["e_1"].to_numpy())) < 1e-6
    assert z.max() < 1e-4


# ------------------------------------------------ friction in the model-based laws

FRICTION = {"B": 0.3, "fc": 0.8, "v_eps": 0.05}


def _random_states(problem, rng, count):
    nx = len(problem.x0)
    for _ in range(count):
        x = problem.x0 + rng.normal(0.0, 1.0, nx) * 0.3
        x[:4] = rng.normal(0.0, 1.0, 4) * [1.0, 2.0, 1.0, 3.0]
        yield rng.uniform(0.0, 5.0), x


def _flow_derivative(problem, t, x, names, h=1e-6):
    """d/dt of the signals ``names`` along the closed loop's own flow (central
    difference of the right-hand side's values, independent of the law's algebra)."""
    dx, y0 = _evaluate(problem, t, x)
    _, yp = _evaluate(problem, t + h, x + h * dx)
    _, ym = _evaluate(problem, t - h, x - h * dx)
    idx = [problem.signal_index(nm) for nm in names]
    return y0[idx], (yp[idx] - ym[idx]) / (2 * h)


@pytest.mark.parametrize(("kind", "errors", "gains"), [
    ("backstepping", [f"backstepping.z{i}_1" for i in range(1, 5)], ("c1", "c2", "c3", "c4")),
    ("cf-backstepping", [f"cf-backstepping.v{i}_1" for i in range(1, 5)],
     ("k1", "k2", "k3", "k4")),
])
def test_lyapunov_derivative_with_motor_damping_and_coulomb_friction(kind, errors, gains):
    """V = sum z^2 / 2 has V' = -sum c z^2 on the nominal model with B, fc > 0, at
    random states (V' along the loop's own flow, by central differences)."""
    d = spec_dict(kind, plant=dict(FRICTION))
    spec = spec_from_dict(d)
    problem = build(spec)
    c = np.array([getattr(spec.controller, g) for g in gains])
    rng = np.random.default_rng(11)
    for t, x in _random_states(problem, rng, 20):
        z, dz = _flow_derivative(problem, t, x, errors)
        vdot, want = float(z @ dz), float(-(c * z * z).sum())
        assert vdot == pytest.approx(want, rel=2e-5, abs=1e-6 * (1 + abs(want)))


def test_dsc_last_surface_decays_at_its_gain_with_friction():
    """DSC's fourth surface obeys S4' = -eta4 S4 on the nominal model with B, fc > 0."""
    spec = spec_from_dict(spec_dict("dsc", plant=dict(FRICTION)))
    problem = build(spec)
    rng = np.random.default_rng(5)
    for t, x in _random_states(problem, rng, 20):
        s4, ds4 = _flow_derivative(problem, t, x, ["dsc.S4_1"])
        assert ds4[0] == pytest.approx(-spec.controller.eta4 * s4[0], rel=1e-5, abs=1e-6)


# ------------------------------------------------------- per-joint torque limits


def _two_link(**plant):
    d = {"name": "edge-two-link", "plant": {
        "kind": "planar", "m": [1.0, 0.2], "l": [0.5, 0.4], "lc": [0.25, 0.2],
        "I": [0.02, 0.003], "k": [60.0, 20.0], "J": [0.05, 0.01], **plant},
        "controller": {"kind": "dsc"}, "sim": {"t_end": 0.5, "dt_out": 0.001}}
    return d


def test_per_joint_torque_limits_give_per_joint_saturation_metrics():
    """tau_max = [87, 12]: each joint's fraction of time at its own limit and peak
    ratio, computed here from the stored torques."""
    from conftest import EXPERIMENTS

    from fjrun.spec import load_spec

    spec = load_spec(EXPERIMENTS / "two-link-nominal-dsc.toml",
                     ["plant.tau_max=[87.0, 12.0]", "sim.t_end=0.5"])
    r = simulate(spec)
    df, m = r.timeseries, r.metrics
    t = df["t"].to_numpy()
    for i, lim in ((1, 87.0), (2, 12.0)):
        tau = np.abs(df[f"tau_{i}"].to_numpy())
        assert tau.max() <= lim * (1 + 1e-12)
        at = (tau >= lim * (1 - 1e-9)).astype(float)
        frac = float(np.sum(0.5 * (at[1:] + at[:-1]) * np.diff(t)) / (t[-1] - t[0]))
        assert m[f"torque_limit_fraction_{i}"] == pytest.approx(frac, abs=1e-15)
        assert m[f"peak_torque_ratio_{i}"] == pytest.approx(tau.max() / lim, rel=1e-12)
    # DSC's start transient (384 and 38.5 N m unlimited) saturates both joints
    assert m["torque_limit_fraction_1"] > 0.0 and m["torque_limit_fraction_2"] > 0.0
    assert m["torque_limit_fraction"] == max(m["torque_limit_fraction_1"],
                                             m["torque_limit_fraction_2"])


# ------------------------------------------------------------ malformed trees


@pytest.mark.parametrize(("body", "parent"), [(1, 1.0), (1, 2.0), (0, -2.0), (1, 0.5)])
def test_builder_refuses_a_malformed_tree_in_one_line(monkeypatch, body, parent):
    """A packed tree whose walk to the base would not end (a body its own parent, a
    later parent, an index out of range, a fraction) is refused before any run."""
    from fjrun.blocks.layout import PLANT_COMMON
    from fjrun.blocks.plants import planar
    from fjrun.dynamics.tree import BODY, HEADER, PARENT
    from fjrun.errors import SpecError

    good = planar.pack

    def bad(spec, n, actual):
        p = good(spec, n, actual).copy()
        p[PLANT_COMMON * n + HEADER + body * BODY + PARENT] = parent
        return p

    monkeypatch.setattr(planar, "pack", bad)
    spec = spec_from_dict(_two_link())
    with pytest.raises(SpecError, match="parents before children") as info:
        build(spec)
    assert "\n" not in str(info.value)


# ----------------------------------------------------------------- URDF data

PANDA = {"kind": "urdf", "urdf": "panda", "k": 100.0,
         "J": [0.6057, 0.6057, 0.4625, 0.4625, 0.2055, 0.2055, 0.2055]}


def _pin_panda():
    pin = pytest.importorskip("pinocchio")
    from fjrun.dynamics.urdf import robot_urdf

    model = pin.buildModelFromUrdf(str(robot_urdf("panda")))
    lock = [model.getJointId(nm) for nm in list(model.names)[1:] if "finger" in nm]
    if lock:
        model = pin.buildReducedModel(model, lock, pin.neutral(model))
    return pin, model


def _plant_accel(problem, x):
    from fjrun.blocks.layout import IT_NW, IT_PLANT, Y_COMMON
    from fjrun.blocks.plants.dispatch import plant_deriv

    dx = np.zeros_like(x)
    y = np.zeros(len(problem.signal_names) + Y_COMMON * problem.n)
    w = np.zeros(int(problem.it[IT_NW]))
    it, fp = problem.args
    plant_deriv(0.0, x, dx, y, w, it, fp, int(it[IT_PLANT]))
    return dx


def test_urdf_joint_damping_is_the_link_side_viscous_friction():
    """The plant's link acceleration against Pinocchio's ABA with the URDF's damping
    as a link torque -B_l dq (Panda: 0.003 N m s/rad on each joint)."""
    pin, model = _pin_panda()
    data = model.createData()
    spec = spec_from_dict({"name": "edge-panda", "plant": dict(PANDA),
                           "controller": {"kind": "dsc"}})
    assert spec.plant.link_damping().tolist() == pytest.approx(list(model.damping))
    assert np.all(np.asarray(model.damping) == 0.003)
    problem = build(spec)
    n = problem.n
    rng = np.random.default_rng(2)
    for _ in range(5):
        q, v, th, om = (rng.normal(0, 1, n) for _ in range(4))
        x = np.concatenate([q, v, th, om, problem.x0[4 * n:]])
        tau = 100.0 * (th - q) - np.asarray(model.damping) * v
        want = pin.aba(model, data, q, v, tau)
        got = _plant_accel(problem, x)[n:2 * n]
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10)
    # B_link overrides the URDF's value
    spec0 = spec_from_dict({"name": "edge-panda", "plant": dict(PANDA, B_link=0.0),
                            "controller": {"kind": "dsc"}})
    assert spec0.plant.link_damping().tolist() == [0.0] * 7


def test_urdf_effort_limits_and_joint_limit_metrics():
    """tau_max = "urdf" is the URDF's effort limits (87 x 4, 12 x 3); the velocity and
    position limit fractions are the fraction of time beyond the URDF's limits."""
    import pandas as pd

    from fjrun.metrics import metrics_of

    _, model = _pin_panda()
    spec = spec_from_dict({"name": "edge-panda", "plant": dict(PANDA, tau_max="urdf"),
                           "controller": {"kind": "dsc"}})
    assert spec.plant.tau_max == [87.0] * 4 + [12.0] * 3
    assert spec.plant.tau_max == list(model.effortLimit)
    t = np.linspace(0.0, 1.0, 1001)
    cols = {"t": t}
    vmax = np.asarray(model.velocityLimit)
    lo, hi = np.asarray(model.lowerPositionLimit), np.asarray(model.upperPositionLimit)
    for i in range(7):
        cols[f"e_{i + 1}"] = np.zeros_like(t)
        cols[f"tau_{i + 1}"] = np.full_like(t, 1.0)
        # beyond the velocity limit on t in (0.25, 0.5), beyond the upper limit t > 0.8
        cols[f"dq_link_{i + 1}"] = np.where((t > 0.25) & (t < 0.5), 1.5 * vmax[i], 0.0)
        cols[f"q_link_{i + 1}"] = np.where(t > 0.8, hi[i] + 0.1, 0.5 * (lo[i] + hi[i]))
    m = metrics_of(pd.DataFrame(cols), spec)
    for i in range(1, 8):
        # the indicator on the grid, trapezoid rule: 249 interior points + 2 half steps
        assert m[f"velocity_limit_fraction_{i}"] == pytest.approx(0.249, abs=1e-12)
        assert m[f"position_limit_fraction_{i}"] == pytest.approx(0.1995, abs=1e-12)
    assert m["peak_torque_ratio"] == pytest.approx(1.0 / 12.0)


def test_urdf_armature_is_not_counted_twice(monkeypatch):
    """A model with rotor inertias (armature): D is the links' alone (Pinocchio's CRBA
    without armature); the rotor is the motor side, plant.J."""
    pin, model = _pin_panda()
    from fjrun.blocks.plants import urdf as urdf_kind
    from fjrun.dynamics import urdf as urdf_dyn

    real = urdf_dyn.load_model

    def with_armature(*a, **k):
        m = real(*a, **k)
        m.armature = np.full(m.nv, 0.25)
        return m

    monkeypatch.setattr(urdf_dyn, "load_model", with_armature)
    urdf_kind.arm.cache_clear()
    try:
        spec = spec_from_dict({"name": "edge-panda", "plant": dict(PANDA),
                               "controller": {"kind": "dsc"}})
        problem = build(spec)
        plant = problem.blocks["plant"]
        q = np.linspace(-0.5, 0.5, 7)
        M = np.empty(49)
        w = np.empty(plant.module.work_size(7))
        plant.module.mass_matrix(problem.fp, plant.po, q, 0, 7, M, 0, w, 0)
        data = model.createData()
        want = pin.crba(model, data, q)
        want = np.triu(want) + np.triu(want, 1).T
        np.testing.assert_allclose(M.reshape(7, 7), want, rtol=1e-12, atol=1e-12)
    finally:
        urdf_kind.arm.cache_clear()


# ------------------------------------------- exact test of the surrogate loop


def _A(Dinv, h, kappa, F, eta, psi2):
    """The coupled linearisation, written out here: (x~1, x~2, u)."""
    n = Dinv.shape[0]
    Z, eye = np.zeros((n, n)), np.eye(n)
    F = np.broadcast_to(F, (n,))
    return np.block([[-h * eye, eye, Z],
                     [-Dinv, -kappa * eye, Dinv],
                     [-np.diag(F * h * psi2), Z, -np.diag(F * eta)]])


def _crossing(stable, lo=1e-8, hi=1e8):
    for _ in range(200):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return math.sqrt(lo * hi)


def _panda_dinv():
    pin, model = _pin_panda()
    import fjrun

    spec = fjrun.load_spec(fjrun.__path__[0] + "/../experiments/panda-proposed.toml")
    q0 = np.array(spec.plant.initial.q_link, dtype=float)
    M = pin.crba(model, model.createData(), q0)
    M = np.triu(M) + np.triu(M, 1).T
    return spec, np.linalg.inv(M)


def test_exact_margins_of_the_coupled_loop_on_the_panda():
    """Paper gains on the Panda: per-mode margins (factor on F_l at which the mode's
    cubic loses stability, found here on numpy's roots) and the coupled margin (on the
    eigenvalues of the 21 x 21 matrix), D^-1 from Pinocchio."""
    from fjrun import stability

    spec, Dinv = _panda_dinv()
    c = spec.controller
    h, kappa, F, eta, psi2 = c.h1, c.kappa_l, float(c.F_l), c.eta_l, 1.79
    modes, dominant = stability.mode_margins(Dinv, h, kappa, F, eta, psi2)
    want = []
    for d in np.linalg.eigvalsh(Dinv):
        def ok(s, d=d):
            sig = s * F * eta
            return bool(np.all(np.roots([1.0, h + kappa + sig,
                                         h * kappa + sig * (h + kappa) + d,
                                         sig * (h * kappa + d) + d * s * F * h * psi2]).real < 0))
        want.append(_crossing(ok))
    np.testing.assert_allclose(modes, np.sort(want), rtol=1e-8)
    exact = stability.coupled_margin(Dinv, h, kappa, F, eta, psi2)
    coupled = _crossing(lambda s: np.max(np.linalg.eigvals(_A(Dinv, h, kappa, s * F, eta,
                                                                psi2)).real) < 0)
    assert exact == pytest.approx(coupled, rel=1e-6)
    assert exact == pytest.approx(modes[0], rel=1e-12)
    assert int(np.sum(modes > 1.0)) == 2  # two of seven modes pass
    assert dominant[0][0] == 7  # the weakest mode is the last wrist joint's
    rep = stability.report("link", Dinv, h, kappa, F, eta, psi2)
    assert not rep.stable and rep.max_real_eigenvalue > 0
    assert "2 of 7 modes" in rep.message() and "joint 7" in rep.message()


def test_diagonal_margins_above_one_do_not_make_the_coupled_loop_stable():
    """Per-joint gains from diag(D^-1) at margin 1.6 on every joint: the coupled loop is
    unstable (eigenvalues), and the report says so."""
    from fjrun import stability

    spec, Dinv = _panda_dinv()
    c = spec.controller
    psi2 = 1.79
    F = stability.normalised_gain(1.6, c.h1, c.kappa_l, np.diag(Dinv), psi2, c.eta_l)
    diag = stability.joint_margins(Dinv, c.h1, c.kappa_l, F, c.eta_l, psi2)
    np.testing.assert_allclose(diag, 1.6, rtol=1e-9)
    lam = np.max(np.linalg.eigvals(_A(Dinv, c.h1, c.kappa_l, F, c.eta_l, psi2)).real)
    assert lam > 0
    rep = stability.report("link", Dinv, c.h1, c.kappa_l, F, c.eta_l, psi2)
    assert not rep.stable and rep.exact < 1.0
    assert rep.max_real_eigenvalue == pytest.approx(lam, rel=1e-9)


def test_normalised_gains_pass_the_exact_test():
    """The normalised option on the Panda: the coupled margin at the bound |psi|^2 = nodes
    is the target (eigenvalues of the matrix written here), hence > 1 at the start."""
    from fjrun.blocks.controllers.proposed import _net, normalised_link_gains

    spec0, Dinv = _panda_dinv()
    import fjrun

    spec = fjrun.load_spec(fjrun.__path__[0] + "/../experiments/panda-proposed.toml",
                           ["controller.adaptation_gains='normalised'"])
    c = spec.controller
    x0 = np.concatenate([np.array(spec.plant.initial.q_link, dtype=float), np.zeros(21)])
    F = normalised_link_gains(spec, 7, x0)
    nodes = float(_net(c.rbf, "link", 21)[0].shape[0])
    coupled = _crossing(lambda s: np.max(np.linalg.eigvals(_A(Dinv, c.h1, c.kappa_l, s * F,
                                                                c.eta_l, nodes)).real) < 0)
    assert coupled == pytest.approx(c.target_margin, rel=1e-6)
    from fjrun import checks

    rep = checks.initial_report(spec)
    assert rep is not None and rep.stable and rep.exact > c.target_margin


# -------------------------------------- the singular-perturbation stability bound


def _sp_poly(Kp, Kd, Kv, D=2.0, J=0.5, k=10.0, mgl=2.0 * 9.81 * 1.0):
    """docs/baselines.md: J D / k s^4 + Kv D / k s^3 + (D + J + J mgl / k) s^2
    + (Kv mgl / k + (D + J) Kd) s + (D + J) Kp, linearised about q = 0."""
    return [J * D / k, Kv * D / k, D + J + J * mgl / k, Kv * mgl / k + (D + J) * Kd,
            (D + J) * Kp]


def _sp_jacobian(Kp, Kd, Kv):
    from fjrun.blocks.loop import rhs

    d = spec_dict("singular-perturbation",
                  reference={"terms": [{"kind": "constant", "value": 0.0}]})
    d["controller"].update(kp=Kp, kd=Kd, kv=Kv)
    p = build(spec_from_dict(d))
    x = np.zeros(p.x0.size)
    Jm = np.empty((x.size, x.size))
    for j in range(x.size):
        e = np.zeros(x.size)
        e[j] = 1e-6
        Jm[:, j] = (rhs(0.0, x + e, *p.args) - rhs(0.0, x - e, *p.args)) / 2e-6
    return Jm


def test_singular_perturbation_polynomial_includes_gravity():
    """fjrun's closed loop linearised about q = 0 (finite differences of its right-hand
    side) has the roots of the documented quartic; Kp = 9, Kd = Kv = 2 is linearly
    stable (largest real part -0.214); the bound for Kd = Kv is Kp < 11.155."""
    for Kp, Kd, Kv in ((9.0, 2.0, 2.0), (4.0, 4.0, 4.0), (20.0, 5.0, 1.0)):
        ev = np.sort_complex(np.linalg.eigvals(_sp_jacobian(Kp, Kd, Kv)))
        np.testing.assert_allclose(ev, np.sort_complex(np.roots(_sp_poly(Kp, Kd, Kv))),
                                   rtol=1e-6, atol=1e-6)
    assert np.max(np.roots(_sp_poly(9.0, 2.0, 2.0)).real) == pytest.approx(-0.2136, abs=1e-4)
    # Routh-Hurwitz on the quartic: Kp < (a3 a2 a1 - a4 a1^2) / (a3^2 (D + J))
    for Kd in (2.0, 4.0):
        a4, a3, a2, a1, _ = _sp_poly(0.0, Kd, Kd)
        bound = (a3 * a2 * a1 - a4 * a1 * a1) / (a3 * a3 * 2.5)
        assert bound == pytest.approx(11.155, abs=1e-3)
        assert np.max(np.linalg.eigvals(_sp_jacobian(bound - 0.01, Kd, Kd)).real) < 0
        assert np.max(np.linalg.eigvals(_sp_jacobian(bound + 0.01, Kd, Kd)).real) > 0


@pytest.mark.parametrize(("kind", "reads"), [
    ("pd", {"q_motor", "dq_motor"}), ("singular-perturbation", {"q_link", "dq_link", "dq_motor"}),
    ("dsc", {"q_link", "dq_link", "q_motor", "dq_motor"}),
    ("backstepping", {"q_link", "dq_link", "q_motor", "dq_motor"}),
])
def test_reading_label_is_what_the_law_reads(kind, reads):
    """The torque changes with exactly the measured signals the label names (perturbing
    each measured signal in turn at a random state)."""
    from fjrun.blocks.layout import IT_NW, IT_WMEAS
    from fjrun.blocks.loop import controller_only
    from fjrun.store import reading_of

    spec = spec_from_dict(spec_dict(kind))
    p = build(spec)
    label = reading_of({"controller": {"kind": kind}})
    names = {"q_link": "q_l", "dq_link": "dq_l", "q_motor": "q_r", "dq_motor": "dq_r"}
    if reads != set(names):
        assert set(label.replace("motor-side", "").replace("(", "").replace(")", "")
                   .replace(",", " ").split()) == {names[r] for r in reads}
    else:
        assert label == "full-state"
    rng = np.random.default_rng(1)
    x = p.x0.copy()
    x[:4] = rng.normal(size=4)
    it, fp = p.args
    om = int(it[IT_WMEAS])

    def torque(meas):
        from fjrun.blocks.sampled import reference

        w = np.zeros(int(it[IT_NW]))
        y = np.zeros(len(p.signal_names))
        dx = np.zeros_like(x)
        reference(0.3, y, w, it, fp)
        w[om:om + 4] = meas
        controller_only(0.3, x, dx, y, w, it, fp)
        return y[p.signal_index("tau_cmd_1")]

    base = torque(x[:4])
    for k, nm in enumerate(("q_link", "dq_link", "q_motor", "dq_motor")):
        m = x[:4].copy()
        m[k] += 0.1
        assert (torque(m) != base) == (nm in reads), nm


# ------------------------------------------------------------------ encoders


@pytest.mark.parametrize("mode", ["nearest", "floor"])
def test_encoder_quantisation_and_motor_gear_ratio(mode):
    """The held measurement at each sample is Q(q(t_k)) with delta = 2 pi / counts on
    the link and 2 pi / (counts r) on q_r; floor truncates (bias -delta / 2)."""
    imp = {"rate_hz": 100.0, "link_counts": 512, "motor_counts": 64, "motor_gear_ratio": 50.0,
           "quantisation": mode}
    d = spec_dict("dsc", implementation=imp, sim={"t_end": 0.5, "dt_out": 0.01,
                                                  "method": "rk4"})
    df = simulate(spec_from_dict(d)).timeseries
    q = {"link": df["q_link_1"].to_numpy(), "motor": df["q_motor_1"].to_numpy()}
    for which, delta in (("link", 2 * np.pi / 512), ("motor", 2 * np.pi / (64 * 50.0))):
        meas = df[f"q_{which}_meas_1"].to_numpy()
        r = q[which] / delta
        want = delta * (np.floor(r) if mode == "floor" else np.sign(r) * np.floor(np.abs(r) + 0.5))
        # every output time but t_end is a sample instant (t_end holds t = 0.49's)
        np.testing.assert_allclose(meas[:-1], want[:-1], rtol=0, atol=1e-12)
        err = (meas - q[which])[:-1]
        if mode == "floor":
            assert np.all(err <= 1e-15) and np.all(err > -delta)
        else:
            assert np.all(np.abs(err) <= delta / 2 + 1e-15)


def test_rk4_warns_about_stiff_coulomb_friction():
    """fc / (J v_eps) against rk4's real-axis limit 2.785 / h: at 1 kHz, J = 0.5,
    v_eps = 0.01 the bound is fc < 2.785 * 0.5 * 0.01 / 1e-3 = 13.93 N m."""
    from fjrun.stability import solver_warnings

    def spec(fc, method="rk4"):
        return spec_from_dict(spec_dict("dsc", plant={"fc": fc, "v_eps": 0.01},
                                        sim={"method": method, "dt_out": 1e-3,
                                             "substeps": 1}))

    assert solver_warnings(spec(13.0)) == []
    msg = solver_warnings(spec(15.0))
    assert len(msg) == 1 and "13.9 N m" in msg[0] and "2.785" in msg[0]
    assert solver_warnings(spec(15.0, "ros34pw2")) == []
