"""The baseline controllers (pd, backstepping, cf-backstepping, singular-perturbation)
against independent NumPy implementations (tests/reference/baselines.py) and known
answers: regulation to a set point, the backstepping Lyapunov decay, the rigid limit.
"""

import numpy as np
import pytest
from conftest import spec_dict
from reference import baselines as ref

from fjrun.build import build
from fjrun.simulation import simulate
from fjrun.spec import resolved_dict, spec_from_dict

BASELINES = ("pd", "backstepping", "cf-backstepping", "singular-perturbation")
NOMINAL = ref.single_link()
TRUE_ROBUST = ref.single_link(m=2.2, l=1.1, k=11.0, D=2.2, J=0.55)
R = ref.sine_reference()


def reference_law(kind, ctrl, model=NOMINAL, r=R):
    """The NumPy law with the gains of a resolved controller table."""
    if kind == "pd":
        return ref.pd(model, r, ctrl["kp"], ctrl["kd"])
    if kind == "singular-perturbation":
        return ref.singular_perturbation(model, r, ctrl["kp"], ctrl["kd"], ctrl["kv"])
    if kind == "backstepping":
        return ref.backstepping(model, r, *(ctrl[c] for c in ("c1", "c2", "c3", "c4")))
    return ref.cf_backstepping(model, r, *(ctrl[c] for c in ("k1", "k2", "k3", "k4", "omega_n",
                                                              "zeta")), ctrl["filter_init"])


def _evaluate(problem, t, x):
    from fjrun.blocks.layout import IT_NW
    from fjrun.blocks.loop import closed_loop

    dx = np.empty_like(x)
    y = np.empty(len(problem.signal_names))
    w = np.empty(int(problem.it[IT_NW]))
    closed_loop(t, np.ascontiguousarray(x), dx, y, w, *problem.args)
    return dx, y


# measured agreement of the torque at random states (max relative difference over 200
# states): pd 0, singular-perturbation 8e-15, cf-backstepping 0 (state derivatives
# 3e-15); backstepping 2.7e-9 (its central differences against exact Taylor
# arithmetic). Tolerances: 10x the measured worst, at least 1e-12.
LAW_RTOL = {"pd": 1e-12, "singular-perturbation": 1e-12, "cf-backstepping": 1e-12,
            "backstepping": 3e-8}


@pytest.mark.parametrize("kind", BASELINES)
def test_torque_matches_reference_at_random_states(kind):
    spec = spec_from_dict(spec_dict(kind))
    problem = build(spec)
    law, nc = reference_law(kind, resolved_dict(spec)["controller"])
    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(200):
        x = np.concatenate([rng.normal(0, 1, 4) * [1.0, 2.0, 2.0, 10.0], rng.normal(0, 1, nc)])
        t = rng.uniform(0, 10)
        dx, y = _evaluate(problem, t, x)
        u_ref, dxc_ref = law(t, x)
        u = y[problem.signal_index("tau_cmd_1")]
        worst = max(worst, abs(u - u_ref[0]) / max(1.0, abs(u_ref[0])))
        if nc:
            np.testing.assert_allclose(dx[4:], dxc_ref, rtol=1e-12, atol=1e-9)
    assert worst < LAW_RTOL[kind], worst


@pytest.mark.parametrize(("kind", "scenario", "t_end"), [
    ("pd", "nominal", 2.0), ("pd", "robust", 2.0),
    ("singular-perturbation", "nominal", 2.0), ("singular-perturbation", "robust", 2.0),
    # the Python references of these two are slow (Taylor arithmetic, stiff filters)
    ("backstepping", "robust", 0.5), ("cf-backstepping", "robust", 0.5),
])
def test_closed_loop_matches_reference(kind, scenario, t_end):
    """The closed loop, compiled dopri5 against scipy's DOP853 on the NumPy law
    (both at rtol 1e-10); robust = true plant 1.1 x nominal and both disturbances."""
    d = spec_dict(kind, scenario, sim={"t_end": t_end, "rtol": 1e-10, "atol": 1e-12})
    spec = spec_from_dict(d)
    r = simulate(spec)
    law, nc = reference_law(kind, resolved_dict(spec)["controller"])
    kw = {}
    true = NOMINAL
    if scenario == "robust":
        true = TRUE_ROBUST
        kw = {"dist_link": lambda t: np.array([50 * np.sin(8 * t)]),
              "dist_motor": lambda t: np.array([100 * np.sin(8 * t)])}
    T, X, U = ref.simulate(law, nc, true, t_end, **kw)
    e = r.timeseries["e_1"].to_numpy()
    np.testing.assert_allclose(r.timeseries["t"].to_numpy(), T, atol=1e-12)
    # measured over 2 s: error difference <= 1e-10 rad for every kind and scenario, torque
    # difference <= 2.3e-8 of the peak (cf-backstepping robust); tolerances 100x, 40x
    assert np.max(np.abs(e - (X[:, 0] - np.sin(T)))) < 1e-8
    tau = r.timeseries["tau_1"].to_numpy()
    assert np.max(np.abs(tau - U[:, 0])) < 1e-6 * max(1.0, np.max(np.abs(U)))


def test_backstepping_reference_jets_match_hand_derivation():
    """The reference's Taylor arithmetic against the single link derived by hand."""
    a, _ = ref.backstepping(NOMINAL, R, 10, 50, 50, 50)
    b, _ = ref.backstepping_single_link(2.0, 1.0, 10.0, 2.0, 0.5, 9.81, 10, 50, 50, 50)
    rng = np.random.default_rng(3)
    for _ in range(50):
        x, t = rng.normal(size=4), rng.uniform(0, 10)
        assert a(t, x)[0][0] == pytest.approx(b(t, x)[0][0], rel=1e-12, abs=1e-9)


def test_backstepping_lyapunov_decay():
    """Nominal model: V = sum z_i^2 / 2 obeys V' = -sum c_i z_i^2; with every c_i = c that
    is V(t) = V(0) exp(-2 c t) exactly (a check of the law and its derivatives)."""
    c = 10.0
    d = spec_dict("backstepping", sim={"t_end": 0.6, "rtol": 1e-10, "atol": 1e-12})
    d["controller"].update(c1=c, c2=c, c3=c, c4=c)
    df = simulate(spec_from_dict(d)).timeseries
    V = 0.5 * sum(df[f"backstepping.z{i}_1"].to_numpy() ** 2 for i in range(1, 5))
    t = df["t"].to_numpy()
    assert V[0] > 1.0
    # measured: max relative deviation 5e-7 (differences along the flow, solver)
    np.testing.assert_allclose(V, V[0] * np.exp(-2 * c * t), rtol=1e-5)
    # unequal gains: only the bound V(t) <= V(0) exp(-2 min(c) t)
    d["controller"].update(c2=30.0, c4=20.0)
    df = simulate(spec_from_dict(d)).timeseries
    V = 0.5 * sum(df[f"backstepping.z{i}_1"].to_numpy() ** 2 for i in range(1, 5))
    assert np.all(V <= V[0] * np.exp(-2 * c * t) * (1 + 1e-5))
    assert V[-1] < 0.5 * V[0] * np.exp(-2 * c * t[-1])


@pytest.mark.parametrize("kind", ["pd", "singular-perturbation"])
def test_regulation_to_a_set_point(kind):
    """A constant reference: both laws have the exact equilibrium q_l = q_ld (pd's slowest
    mode decays in about 13 s with its defaults, hence the long horizon)."""
    d = spec_dict(kind, reference={"terms": [{"kind": "constant", "value": 0.5}]},
                  sim={"t_end": 200.0, "dt_out": 0.05})
    r = simulate(spec_from_dict(d))
    e = r.timeseries["e_1"].to_numpy()
    assert abs(e[0]) == pytest.approx(0.5)
    assert np.max(np.abs(e[-100:])) < 1e-4


def test_singular_perturbation_rigid_limit():
    """Stiff joints: the composite law becomes computed torque on the rigid arm, so its
    steady tracking error shrinks like 1/k."""
    errs = []
    for k in (1e3, 1e4):
        d = spec_dict("singular-perturbation", plant={"k": k}, sim={"t_end": 10.0})
        errs.append(simulate(spec_from_dict(d)).metrics["max_ss_error"])
    assert errs[1] < 0.15 * errs[0]
    assert errs[1] < 1e-3


def test_pd_cannot_track_sin_t():
    """A regulation law: no reference feedforward, the error does not decay."""
    r = simulate(spec_from_dict(spec_dict("pd")))
    assert r.metrics["max_ss_error"] > 0.1


@pytest.mark.parametrize("kind", ["backstepping", "cf-backstepping"])
def test_tracking_laws_track_sin_t(kind):
    m = simulate(spec_from_dict(spec_dict(kind))).metrics
    assert m["max_ss_error"] < 2e-3


@pytest.mark.parametrize("kind", BASELINES)
def test_defaults_run_via_set(kind):
    """`--set 'controller={kind="..."}'` on a paper file: the documented defaults validate."""
    from fjrun.compare import paper_spec_paths
    from fjrun.spec import load_spec

    path = paper_spec_paths(("nominal",))[0][2]
    spec = load_spec(path, [f'controller={{kind="{kind}"}}'])
    assert spec.controller.kind == kind


def test_unknown_gain_is_refused_with_a_suggestion():
    from fjrun.errors import SpecError

    with pytest.raises(SpecError, match="c2"):
        spec_from_dict(spec_dict("backstepping") | {"controller": {"kind": "backstepping",
                                                                   "c22": 5.0}})
