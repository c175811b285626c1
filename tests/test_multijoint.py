"""Multi-joint plants (``planar``, ``urdf``) and the controllers on n joints, through the
compiled loop.

Everything here goes through fjrun's block interface (build -> it, fp -> the compiled
right-hand side or a whole simulation) and is checked against independent
computations: Pinocchio's crba / nonLinearEffects / aba on models built from the
arm's convention (tests/reference/arms.py), an independent scipy integration, the
single-link plant, the rigid arm, energy conservation, and the NumPy + Pinocchio
closed loops of tests/reference/closed_loop.py. Tolerances: measured agreement
(docs/multijoint.md) times a safety factor, stated at each check.
"""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from scipy.integrate import solve_ivp

pin = pytest.importorskip("pinocchio")

from fjrun.build import build  # noqa: E402
from fjrun.spec import load_spec, spec_from_dict  # noqa: E402
from tests.reference.arms import panda_model, pin_terms, planar_model  # noqa: E402
from tests.reference.closed_loop import PELICAN, pelican_loop  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PANDA_JOINTS = [f"panda_joint{i}" for i in range(1, 8)]
TWO_LINK_K = [1.82108, 0.0861642]  # the benchmark's joints (fjrun/paper/two-link-*.toml)
TWO_LINK_J = [0.0910541, 0.00430821]


def _open_loop(plant: dict, torque=(), link=(), t_end=1.0, **sim) -> dict:
    return dict(name="t", plant=plant, controller=dict(kind="open-loop", torque=list(torque)),
                disturbance=dict(link=list(link)), reference=dict(terms=[]),
                sim=dict(t_end=t_end, dt_out=0.01, **sim))


def _rhs():
    from fjrun.blocks.loop import rhs

    return rhs


def _block_terms(problem, q, v):
    """D, C v, G recovered from the compiled right-hand side of the loop (zero torque):
    ddq = D^-1 (K (theta - q) - C v - G); n + 2 evaluations give D^-1, G and C v."""
    n = problem.n
    K = problem.fp[problem.blocks["plant"].po: problem.blocks["plant"].po + n]
    rhs = _rhs()

    def acc(vel, spring):
        x = problem.x0.copy()
        x[:n], x[n:2 * n] = q, vel
        x[2 * n:3 * n] = q + spring / K
        x[3 * n:4 * n] = 0.0
        return rhs(0.0, x, *problem.args)[n:2 * n]

    a0 = acc(np.zeros(n), np.zeros(n))
    Dinv = np.column_stack([acc(np.zeros(n), np.eye(n)[j]) - a0 for j in range(n)])
    D = np.linalg.inv(Dinv)
    G = -D @ a0
    Cv = -D @ acc(v, np.zeros(n)) - G
    return D, Cv, G


def _planar_plant(m, l, lc, I, k, J, **kw):
    return dict(kind="planar", m=list(m), l=list(l), lc=list(lc), I=list(I), k=list(k),
                J=list(J), **kw)


@pytest.mark.parametrize("n", [2, 3])
def test_planar_terms_through_the_block_match_pinocchio(n):
    rng = np.random.default_rng(n)
    m = rng.uniform(0.5, 5.0, n)
    l = rng.uniform(0.2, 1.0, n)
    lc = l * rng.uniform(0.05, 0.95, n)
    I = rng.uniform(0.005, 0.3, n)
    spec = spec_from_dict(_open_loop(_planar_plant(m, l, lc, I, [50.0] * n, [0.1] * n)))
    problem = build(spec)
    model = planar_model(m, l, lc, I, g=9.81)
    worst = 0.0
    for _ in range(20):
        q, v = rng.uniform(-np.pi, np.pi, n), rng.uniform(-3, 3, n)
        D, Cv, G = _block_terms(problem, q, v)
        Dp, Cvp, Gp, _ = pin_terms(model, q, v)
        worst = max(worst, np.abs(D - Dp).max(), np.abs(Cv - Cvp).max(), np.abs(G - Gp).max())
    print(f"planar n={n}: D, C v, G through the block vs Pinocchio {worst:.1e}")
    # measured 1.6e-13 (n = 2), 2.8e-12 (n = 3): the D^-1 round trip through the loop;
    # 1e-10 is the required bound
    assert worst < 1e-10


def test_panda_terms_through_the_block_match_pinocchio():
    spec = spec_from_dict(_open_loop(dict(kind="urdf", urdf="panda", joints=PANDA_JOINTS,
                                          k=100.0, J=0.2, B_link=0.0)))  # Pinocchio's nle
    problem = build(spec)
    assert problem.n == 7
    model = panda_model()
    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(10):
        q = rng.uniform(model.lowerPositionLimit, model.upperPositionLimit)
        v = rng.uniform(-2, 2, 7)
        D, Cv, G = _block_terms(problem, q, v)
        Dp, Cvp, Gp, _ = pin_terms(model, q, v)
        worst = max(worst, np.abs(D - Dp).max(), np.abs(Cv - Cvp).max(), np.abs(G - Gp).max())
    print(f"Panda: D, C v, G through the block vs Pinocchio {worst:.1e}")
    # measured 9.2e-13 (the D^-1 round trip); 1e-10 is the required bound
    assert worst < 1e-10


def _flexible_rhs(arm, K, J, B, tau, tdl=None):
    """The flexible-joint plant with Pinocchio's forward dynamics (independent of fjrun)."""
    n = len(K)

    def f(t, x):
        q, v, th, w = x[:n], x[n:2 * n], x[2 * n:3 * n], x[3 * n:]
        spring = K * (q - th)
        ext = -spring if tdl is None else tdl(t) - spring
        return np.concatenate([v, arm.aba(q, v, ext), w, (tau(t) + spring - B * w) / J])

    return f


@pytest.mark.parametrize("which", ["two-link", "panda"])
def test_open_loop_trajectory_matches_pinocchio_aba(which):
    from tests.reference.closed_loop import PinArm

    if which == "two-link":
        n = 2
        K, J, B = np.array([10.0, 1.0]), np.array([0.1, 0.005]), np.array([0.01, 0.001])
        plant = _planar_plant(**PELICAN, k=K, J=J, B=list(B))
        plant["initial"] = dict(q_link=[0.3, -0.2], q_motor=[0.25, -0.1])
        arm = PinArm(planar_model(**PELICAN))
        amp = np.array([2.0, 0.2])
        t_end = 2.0
    else:
        n = 7
        spec0 = load_spec(os.path.join(ROOT, "fjrun/paper/panda-dsc.toml"))
        K, J = np.array(spec0.plant.k), np.array(spec0.plant.J)
        B = np.zeros(n)
        plant = dict(kind="urdf", urdf="panda", joints=PANDA_JOINTS, k=list(K), J=list(J),
                     B_link=0.0,  # Pinocchio's aba has no joint damping
                     initial=dict(q_link=list(spec0.plant.initial.q_link),
                                  q_motor=list(spec0.plant.initial.q_motor)))
        arm = PinArm(panda_model())
        amp = np.full(n, 0.5)
        t_end = 1.0
    torque = [dict(kind="sine", amplitude=float(amp[i]), omega=3.0, joint=i + 1) for i in range(n)]
    link = [dict(kind="sine", amplitude=0.1, omega=5.0, phase=0.3, joint=1)]
    spec = spec_from_dict(_open_loop(plant, torque, link, t_end=t_end, method="dopri5",
                                     rtol=1e-11, atol=1e-12))
    from fjrun.simulation import simulate

    r = simulate(spec, None)
    ts = r.timeseries

    def tdl(t):
        out = np.zeros(n)
        out[0] = 0.1 * np.sin(5.0 * t + 0.3)
        return out

    x0 = r.problem.x0[:4 * n]
    sol = solve_ivp(_flexible_rhs(arm, K, J, B, lambda t: amp * np.sin(3.0 * t), tdl),
                    (0.0, t_end), x0, method="DOP853", t_eval=ts["t"].to_numpy(), rtol=1e-12,
                    atol=1e-12)
    got = np.column_stack([ts[f"q_link_{i}"] for i in range(1, n + 1)]
                          + [ts[f"q_motor_{i}"] for i in range(1, n + 1)])
    want = np.vstack([sol.y[:n], sol.y[2 * n:3 * n]]).T
    err = np.abs(got - want).max()
    print(f"{which}: open loop vs Pinocchio aba {err:.1e} rad")
    # required: within 1e-6 rad; measured 2.4e-11 (two-link, 2 s) and 2.9e-11 (Panda, 1 s)
    assert err < 1e-6
    assert np.abs(got[-1] - got[0]).max() > 0.05  # the arm moved


def test_planar_one_link_is_the_single_link_model_through_the_whole_simulation():
    from fjrun.simulation import simulate

    # the paper's robust true plant (D = 2.2, m = 2.2, l = 1.1) would need I = D - m l^2 < 0:
    # not a planar arm, so the nominal files only
    for name in ("paper-nominal-dsc", "paper-nominal-proposed"):
        over = ["sim.t_end=1.5", "sim.rtol=1e-8", "sim.atol=1e-10"]
        single = simulate(load_spec(os.path.join(ROOT, f"fjrun/paper/{name}.toml"), over), None)
        # single link: D = 2 about the joint, m g l sin q with l the centre of mass: I = D - m l^2
        plant = ('plant={kind="planar", m=[2.0], l=[1.0], lc=[1.0], I=[0.0], k=[10.0], '
                 'J=[0.5], g=9.81}')
        planar = simulate(load_spec(os.path.join(ROOT, f"fjrun/paper/{name}.toml"),
                                    over + [plant]), None)
        a, b = single.timeseries, planar.timeseries
        for col in ("q_link_1", "q_motor_1", "tau_1"):
            scale = max(1.0, np.abs(a[col]).max())
            # measured 0 (bit-identical: the tree's rotation gives the same sin q); the bound
            # leaves room for a different rounding order
            print(f"planar n=1 vs single-link {name} {col} {np.abs(a[col] - b[col]).max():.1e}")
            assert np.abs(a[col] - b[col]).max() < 1e-8 * scale, col
        assert abs(single.metrics["itae"] / planar.metrics["itae"] - 1) < 1e-8


def _energy(problem, X):
    from fjrun.blocks.layout import P_J, P_K, PLANT_COMMON
    from fjrun.dynamics import kinetic_potential, work_size

    n = problem.n
    po = problem.blocks["plant"].po
    fp = problem.fp
    K, J = fp[po + P_K * n:po + (P_K + 1) * n], fp[po + P_J * n:po + (P_J + 1) * n]
    tree = np.ascontiguousarray(fp[po + PLANT_COMMON * n:])
    w = np.zeros(work_size(n) + n * n)
    out = []
    for x in X:
        q, v, th, om = x[:n], x[n:2 * n], x[2 * n:3 * n], x[3 * n:4 * n]
        kin, pot = kinetic_potential(tree, 0, q, v, n, w)
        out.append(kin + pot + 0.5 * np.sum(J * om**2) + 0.5 * np.sum(K * (q - th) ** 2))
    return np.array(out)


@pytest.mark.parametrize("which", ["two-link", "panda"])
def test_energy_conserved_through_the_block(which):
    from fjrun.simulation import simulate

    if which == "two-link":
        plant = _planar_plant(**PELICAN, k=[10.0, 1.0], J=[0.1, 0.005])
        plant["initial"] = dict(q_link=[1.0, -0.5], q_motor=[0.8, 0.0], dq_link=[0.5, 1.0])
        t_end = 2.0
    else:
        plant = dict(kind="urdf", urdf="panda", joints=PANDA_JOINTS, k=100.0, B_link=0.0,
                     J=[0.6057, 0.6057, 0.4625, 0.4625, 0.2055, 0.2055, 0.2055],
                     initial=dict(q_link=[0.0, -0.5, 0.0, -2.0, 0.0, 1.5, 0.5], dq_link=0.3))
        t_end = 0.5
    spec = spec_from_dict(_open_loop(plant, t_end=t_end, method="dopri5", rtol=1e-12,
                                     atol=1e-13))
    r = simulate(spec, None)
    n = r.problem.n
    cols = [f"{b}_{i}" for b in ("q_link", "dq_link", "q_motor", "dq_motor")
            for i in range(1, n + 1)]
    X = r.timeseries[cols].to_numpy()
    E = _energy(r.problem, X)
    print(f"{which}: energy drift {np.abs(E - E[0]).max():.1e} J")
    # measured drift 9.7e-12 J (two-link, 2 s), 6.1e-10 J (Panda, 0.5 s), dopri5 rtol 1e-12;
    # 1e-8 J: 16 x the worst
    assert np.abs(E - E[0]).max() < 1e-8
    assert np.abs(X[-1] - X[0]).max() > 0.1


def test_rigid_limit_is_the_rigid_arm():
    """k -> infinity: link and motor move together, (D(q) + J) q'' + C v + G = tau."""
    from fjrun.simulation import simulate
    from tests.reference.closed_loop import PinArm

    J = np.array([0.1, 0.005])
    amp = np.array([2.0, 0.2])
    model = planar_model(**PELICAN)
    model.armature = J.copy()
    arm = PinArm(model)
    T = np.linspace(0.0, 1.0, 101)
    sol = solve_ivp(lambda t, x: np.concatenate([x[2:], arm.aba(x[:2], x[2:], amp * np.sin(3 * t))]),
                    (0.0, 1.0), np.zeros(4), method="DOP853", t_eval=T, rtol=1e-12, atol=1e-12)
    errors = []
    for k in (1e2, 1e4):
        torque = [dict(kind="sine", amplitude=float(amp[i]), omega=3.0, joint=i + 1)
                  for i in range(2)]
        spec = spec_from_dict(_open_loop(_planar_plant(**PELICAN, k=[k, k], J=J), torque,
                                         method="ros34pw2", rtol=1e-8, atol=1e-10))
        ts = simulate(spec, None).timeseries
        q = np.column_stack([ts["q_link_1"], ts["q_link_2"]])
        errors.append(np.abs(q - sol.y[:2].T).max())
    print(f"rigid limit: k = 1e2, 1e4: {errors[0]:.1e}, {errors[1]:.1e} rad")
    # the elastic correction is O(1/k): measured 6.5e-3 rad at k = 1e2, 6.1e-5 at k = 1e4
    # (ratio 107 for 100 x k); the deviation is the model's, not the solver's
    assert errors[1] < 2e-4
    assert 50 < errors[0] / errors[1] < 200


def _reference_agreement(kind: str, t_end: float):
    """ITAE per joint of the two-link benchmark file, fjrun against the reference.

    The proposed scheme in the paper's literal ("true") reading: with the default
    surrogate reading and the paper's F_l the loop is unstable on this arm
    (docs/multijoint.md), and a growing oscillation amplifies solver error, which
    would measure the instability, not the implementation. The true reading uses the
    same n-joint terms (D, C x^2, G in (24) and the observer, RBF 3n and 4n inputs,
    N x n weights) with the plant's velocities in the adaptive laws.
    """
    from fjrun.simulation import simulate

    over = [f"sim.t_end={t_end}", "sim.rtol=1e-9", "sim.atol=1e-11"]
    if kind == "proposed":
        over.append('controller.adaptation_error="true"')
    spec = load_spec(os.path.join(ROOT, f"fjrun/paper/two-link-nominal-{kind}.toml"), over)
    r = simulate(spec, None)
    kw = {}
    if kind == "proposed":
        kw = dict(reading="true", spans=spec.controller.rbf.span.model_dump())
    loop = pelican_loop(kind, k=TWO_LINK_K, J=TWO_LINK_J, **kw)
    sol = loop.solve(t_end, rtol=1e-8, atol=1e-10)
    ref = loop.itae(sol)
    got = np.array([r.metrics["itae_1"], r.metrics["itae_2"]])
    return got, ref


@pytest.mark.parametrize("kind", ["dsc", "proposed"])
def test_controllers_on_the_two_link_arm_match_the_numpy_pinocchio_reference(kind):
    got, ref = _reference_agreement(kind, 1.0 if kind == "dsc" else 0.6)
    rel = np.abs(got / ref - 1)
    print(f"{kind}: ITAE fjrun {got}, reference {ref}, relative {rel}")
    # required: 0.5 %; measured over 1 s: 3.5e-11 / 4.9e-11 (dsc, joints 1 / 2) and
    # 2.2e-11 / 2.0e-11 (proposed; 2.4e-11 / 2.6e-11 over 0.6 s), fjrun rtol 1e-9 against
    # Radau rtol 1e-8. Bound 1e-7:
    # 2000 x the measured, room for the reference's own solver error
    assert np.all(rel < 1e-7), (got, ref)


def test_urdf_without_pinocchio_is_refused_in_one_line(tmp_path):
    code = ("import sys; sys.modules['pinocchio'] = None; sys.argv = ['fjrun', 'validate', "
            f"{os.path.join(ROOT, 'fjrun/paper/panda-dsc.toml')!r}]; "
            "from fjrun.cli import main; main()")
    env = dict(os.environ, PYTHONPATH=ROOT)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 2
    lines = [ln for ln in (out.stdout + out.stderr).splitlines() if ln.strip()]
    assert len(lines) == 1, lines
    assert "pip install 'fjrun[robots]'" in lines[0]
    assert "Traceback" not in out.stderr


@pytest.mark.parametrize("bad, field", [
    ({"joints": ["panda_joint1", "nope"]}, "plant.joints"),
    ({"k": [1.0, 2.0]}, "plant.k"),
])
def test_urdf_bad_input_names_the_field(bad, field):
    from fjrun.errors import SpecError

    plant = dict(kind="urdf", urdf="panda", joints=PANDA_JOINTS, k=10.0, J=0.2)
    plant.update(bad)
    with pytest.raises(SpecError, match=field.replace(".", r"\.")):
        spec_from_dict(_open_loop(plant))


def test_planar_list_lengths_are_checked():
    from fjrun.errors import SpecError

    plant = _planar_plant(**PELICAN, k=[10.0, 1.0], J=[0.1, 0.005, 0.1])
    with pytest.raises(SpecError, match=r"plant\.J: expected 2 values"):
        spec_from_dict(_open_loop(plant))


def test_compare_benchmark_option_refuses_unknown_names(tmp_path, capsys):
    from fjrun.cli import main
    from fjrun.compare import paper_spec_paths

    def cli(args):
        with pytest.raises(SystemExit) as exc:
            main(args)
        out = capsys.readouterr()
        return exc.value.code, out.out + out.err

    store = str(tmp_path / "s")
    code, text = cli(["compare", "proposed-vs-dsc", "--benchmark", "three-link", "--store", store])
    assert code == 2 and "--benchmark" in text
    code, text = cli(["compare", "proposed-vs-dsc", "--benchmark", "panda", "--scenario", "robust",
                      "--store", store])
    assert code == 2 and "only nominal" in text
    assert not (tmp_path / "s").exists()
    names = [p.name for _, _, p in paper_spec_paths(benchmark="two-link")]
    assert names == ["two-link-nominal-proposed.toml", "two-link-nominal-dsc.toml",
                     "two-link-robust-proposed.toml", "two-link-robust-dsc.toml"]
    assert [p.name for _, _, p in paper_spec_paths()][0] == "paper-nominal-proposed.toml"
    for _, _, p in paper_spec_paths(benchmark="panda"):
        assert load_spec(p).plant.n_joints == 7
