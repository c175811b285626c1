"""Accuracy of every compiled integrator on the four paper experiments (first second),
against a very tight solution (compiled dopri5 at rtol 1e-12, atol 1e-14), with the
documented accuracy as the bound and a check that the error falls with the tolerance
(ros34pw2, dopri5) or with the step at the design order (rk4).

Measured on this machine (max over the four experiments; "state" is
max |x - x_tight| / max |x_tight| over the grid and the four plant states):

  ros34pw2 rtol 1e-3 .. 1e-6 (atol rtol/100): ITAE rel 4.9e-5, 4.9e-6 (6.3e-6 robust dsc),
      5.4e-7, 7.7e-8; state 2.0e-3, 1.6e-4, 2.1e-5, 1.9e-6; each decade of rtol cuts the
      state error by 6.2 .. 17 x
  dopri5 rtol 1e-4, 1e-6, 1e-8: state 2.0e-5, 1.6e-7, 2.2e-9 (proposed; the DSC runs are
      stability-limited: 1e-8 at every rtol); ITAE rel <= 1e-11
  rk4 substeps 5, 10, 20: state error ratios 16.0 .. 17.7 per halving (order 4: 16)
"""

from functools import cache

import numpy as np
import pytest
from conftest import ROOT

import fjrun

EXPERIMENTS = ["nominal-proposed", "robust-proposed", "nominal-dsc", "robust-dsc"]
COLS = ["q_link_1", "dq_link_1", "q_motor_1", "dq_motor_1"]


def _run(name, *sets):
    spec = fjrun.load_spec(ROOT / "fjrun" / "paper" / f"paper-{name}.toml",
                           ["sim.t_end=1.0", *sets])
    return fjrun.simulate(spec)


@cache
def _tight(name):
    r = _run(name, 'sim.method="dopri5"', "sim.rtol=1e-12", "sim.atol=1e-14")
    return r.timeseries[COLS].to_numpy(), r.timeseries["e_1"].to_numpy(), r.metrics["itae"]


def _errors(name, *sets):
    X0, e0, itae0 = _tight(name)
    r = _run(name, *sets)
    X = r.timeseries[COLS].to_numpy()
    state = float((np.abs(X - X0) / np.abs(X0).max(axis=0)).max())
    return state, abs(r.metrics["itae"] / itae0 - 1), float(np.abs(r.timeseries["e_1"] - e0).max())


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_ros34pw2_accuracy_and_refinement(name):
    errs = [_errors(name, 'sim.method="ros34pw2"', f"sim.rtol={rt}", f"sim.atol={rt / 100}")
            for rt in (1e-3, 1e-4, 1e-5, 1e-6)]
    state, itae, de = errs[1]  # the paper files' setting: rtol 1e-4, atol 1e-6
    # documented (paper files, docs/performance.md): ITAE within 1e-4 of a tight solution;
    # measured <= 6.3e-6 (safety factor 16)
    assert itae < 1e-4, itae
    assert de < 1e-5, de  # measured <= 1.3e-6 rad (robust proposed); factor 7.7
    assert state < 1e-3, state  # measured <= 1.6e-4; factor 6
    # the error falls with the tolerance: >= 6.2 x per decade measured, 3 x required
    states = [s for s, _, _ in errs]
    assert all(b < a / 3 for a, b in zip(states, states[1:], strict=False)), states


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_dopri5_accuracy_and_refinement(name):
    errs = [_errors(name, 'sim.method="dopri5"', f"sim.rtol={rt}", f"sim.atol={rt / 100}")
            for rt in (1e-4, 1e-6, 1e-8)]
    for rt, (state, itae, _) in zip((1e-4, 1e-6, 1e-8), errs, strict=True):
        assert state < 10 * rt, (rt, state)  # measured <= 0.22 rtol
        assert itae < 1e-9, (rt, itae)  # measured <= 1e-11 (stability-limited steps)
    if "proposed" in name:  # the DSC runs are stability-limited: the error is 1e-8 at any rtol
        states = [s for s, _, _ in errs]
        assert states[1] < states[0] / 20 and states[2] < states[1] / 20, states  # 74 .. 125 x


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_rk4_is_fourth_order(name):
    states = [_errors(name, 'sim.method="rk4"', f"sim.substeps={s}")[0] for s in (5, 10, 20)]
    ratios = [states[0] / states[1], states[1] / states[2]]
    assert all(13 < r < 20 for r in ratios), ratios  # 2^4 = 16; measured 16.0 .. 17.7
    assert states[1] < 1e-6, states  # substeps 10 (dt 1e-4): measured <= 9.5e-8


# ------------------------------------------------------ an exact solution: linear plant
# g = 0 makes the open-loop plant linear; with tau = A sin(w t) + c and a constant link
# disturbance, z = (q_l, dq_l, q_r, dq_r, sin w t, cos w t, 1) obeys dz = M z exactly, so
# z(t) = expm(M t) z(0). Fast enough to run with FJRUN_NO_JIT=1 (bench/mutation.py).
K_, D_, J_, A_, W_, C_, TDL_ = 40.0, 2.0, 0.5, 3.0, 5.0, 0.4, 0.7


def _linear_run(method, dt_out, **sim):
    from fjrun.spec import spec_from_dict

    spec = spec_from_dict({
        "name": "linear", "plant": {"g": 0.0, "k": K_, "D": D_, "J": J_,
                                    "initial": {"q_link": 0.3, "dq_motor": -1.0}},
        "controller": {"kind": "open-loop", "torque": [
            {"kind": "sine", "amplitude": A_, "omega": W_}, {"kind": "constant", "value": C_}]},
        "disturbance": {"link": [{"kind": "constant", "value": TDL_}]},
        "sim": {"t_end": 2.0, "dt_out": dt_out, "method": method, **sim},
    })
    return fjrun.simulate(spec)


def _linear(method, dt_out, **sim):
    r = _linear_run(method, dt_out, **sim)
    return r.timeseries["t"].to_numpy(), r.timeseries[COLS].to_numpy()


def _linear_error(method, dt_out, **sim):
    from scipy.linalg import expm

    M = np.zeros((7, 7))
    M[0, 1], M[1, 0], M[1, 2], M[1, 6] = 1.0, -K_ / D_, K_ / D_, TDL_ / D_
    M[2, 3], M[3, 0], M[3, 2], M[3, 4], M[3, 6] = 1.0, K_ / J_, -K_ / J_, A_ / J_, C_ / J_
    M[4, 5], M[5, 4] = W_, -W_
    z0 = np.array([0.3, 0.0, 0.0, -1.0, 0.0, 1.0, 1.0])
    T, X = _linear(method, dt_out, **sim)
    exact = np.array([expm(M * t) @ z0 for t in T])[:, :4]
    return float((np.abs(X - exact) / np.abs(exact).max(axis=0)).max())


def test_dopri5_on_an_exact_solution():
    # output every 0.1 s so the tolerance, not the output grid, sets the step
    errs = [_linear_error("dopri5", 0.1, rtol=rt, atol=rt / 100) for rt in (1e-4, 1e-6, 1e-8)]
    # measured 4.0e-4, 3.3e-6, 3.7e-8 (3.3 .. 4.0 x rtol): bound 20 x rtol (factor 5)
    assert all(e < 20 * rt for e, rt in zip(errs, (1e-4, 1e-6, 1e-8), strict=True)), errs
    assert errs[0] / errs[1] > 30 and errs[1] / errs[2] > 30, errs  # measured 121, 90


def test_dopri5_on_an_exact_solution_step_statistics():
    """Known answer for the reported statistics: dopri5 (7 stages, first same as last)
    costs 1 evaluation to start and 6 per attempted step; every output time is a step's
    end, so there are at least as many accepted steps as output intervals."""
    for rt in (1e-4, 1e-7):
        st = _linear_run("dopri5", 0.1, rtol=rt, atol=rt / 100).stats
        assert st["nfev"] == 1 + 6 * (st["naccept"] + st["nreject"]), st
        assert st["naccept"] >= 20, st  # 2 s in outputs of 0.1 s


def test_ros34pw2_on_an_exact_solution_through_its_dense_output():
    # steps of ~0.01 s, output every 0.1 s: every stored state comes from the dense output
    errs = [_linear_error("ros34pw2", 0.1, rtol=rt, atol=rt / 100)
            for rt in (1e-3, 1e-4, 1e-5, 1e-6)]
    # measured 5.6e-3, 6.2e-4, 5.8e-5, 5.9e-6 (5.6 .. 6.2 x rtol): bound 30 x rtol (factor 5)
    assert all(e < 30 * rt for e, rt in zip(errs, (1e-3, 1e-4, 1e-5, 1e-6), strict=True)), errs
    assert all(a / b > 4 for a, b in zip(errs, errs[1:], strict=False)), errs  # 9.0 .. 10.8


def test_rk4_on_an_exact_solution_is_fourth_order():
    errs = [_linear_error("rk4", 0.01, substeps=s) for s in (2, 4, 8)]
    # measured 8.0e-7, 5.0e-8, 3.1e-9: ratios 16.03, 16.00 (order 4, exact problem)
    assert 15 < errs[0] / errs[1] < 17 and 15 < errs[1] / errs[2] < 17, errs
    assert errs[1] < 2.5e-7, errs  # factor 5


def test_ros34pw2_with_adapting_networks_short():
    """The robust proposed run with a wrong initial velocity estimate (the link network
    adapts: ros34pw2 solves W through its Schur-complement path), 0.05 s, against
    dopri5 at rtol 1e-11. Short enough to run with FJRUN_NO_JIT=1 (bench/mutation.py)."""
    path = ROOT / "fjrun" / "paper" / "paper-robust-proposed.toml"
    sets = ["sim.t_end=0.05", "controller.F_r=1000.0", "controller.dq_link_hat0=0.5"]
    cols = [*COLS, "proposed.W_link_norm"]
    tight = fjrun.simulate(fjrun.load_spec(path, [*sets, 'sim.method="dopri5"', "sim.rtol=1e-11",
                                                  "sim.atol=1e-13"])).timeseries[cols].to_numpy()
    assert np.ptp(tight[:, -1]) > 1.0  # the weights move
    errs = []
    for rt in (1e-4, 1e-5, 1e-6):
        r = fjrun.simulate(fjrun.load_spec(path, [*sets, 'sim.method="ros34pw2"', f"sim.rtol={rt}",
                                                  f"sim.atol={rt / 100}"]))
        X = r.timeseries[cols].to_numpy()
        errs.append(float((np.abs(X - tight) / np.abs(tight).max(axis=0)).max()))
    # measured 3.3e-4, 1.1e-5, 1.7e-6 (dq_motor dominates): bound 20 x rtol (factor >= 6)
    assert all(e < 20 * rt for e, rt in zip(errs, (1e-4, 1e-5, 1e-6), strict=True)), errs
    assert errs[0] / errs[1] > 3 and errs[1] / errs[2] > 3, errs  # measured 31, 6.3


# ------------------------------------------------- coloured Jacobian (sim.jacobian)


def _colouring(pat, groups=None):
    """(colours, cc) of _colour; groups: rank-one column groups (GROUP_COLS a row)."""
    from fjrun.solvers import rosenbrock as ros

    nx = pat.shape[0]
    cc = np.empty(4 * nx + 1, dtype=np.int64)
    g = np.zeros((0, 4), np.int64) if groups is None else np.asarray(groups, np.int64)
    grp = np.empty(nx, dtype=np.int64)
    ros._group_of(g, nx, grp)
    ncol = ros._colour(np.ascontiguousarray(pat, dtype=np.uint8), np.empty((nx, nx), np.uint8),
                       cc[3 * nx + 1:], cc, grp, g, groups is not None)
    return ncol, cc


def _fd(problem, t, x, f0, Jm, pat, ncol, cc, groups=None):
    """_fd_jacobian with its scratch; returns the evaluations made."""
    from fjrun.blocks.layout import IT_NW, IT_NY
    from fjrun.solvers import rosenbrock as ros

    it, fp = problem.args
    nx = x.size
    g = np.zeros((0, 4), np.int64) if groups is None else groups
    grp = np.empty(nx, dtype=np.int64)
    ros._group_of(g, nx, grp)
    y, w = np.empty(int(it[IT_NY])), np.empty(int(it[IT_NW]))
    work = [np.empty(nx) for _ in range(3)]
    return ros._fd_jacobian(t, x, f0, *work, Jm, pat, ncol, cc, grp, g, np.zeros(nx),
                            np.zeros(max(1, g.shape[0])), y, w, it, fp)


def test_colouring_groups_share_no_row():
    """Every colour's columns share no row (one evaluation gives each its own entries),
    the groups list each column once, and no colouring beats the fullest row's count."""
    rng = np.random.default_rng(5)
    for trial in range(40):
        nx = int(rng.integers(1, 70))
        pat = rng.random((nx, nx)) < rng.uniform(0.01, 0.6)
        if trial % 2:
            np.fill_diagonal(pat, True)
        ncol, cc = _colouring(pat)
        colour = cc[:nx]
        assert sorted(set(colour.tolist())) == list(range(ncol))
        g = nx + ncol + 1
        for c in range(ncol):
            cols = np.flatnonzero(colour == c)
            assert (pat[:, cols].sum(axis=1) <= 1).all()
            assert sorted(cc[g + cc[nx + c]: g + cc[nx + c + 1]].tolist()) == cols.tolist()
        assert ncol >= (pat.sum(axis=1).max() if nx else 0)
    # a block-diagonal pattern of blocks of 3 needs exactly 3 colours
    pat = np.kron(np.eye(10, dtype=bool), np.ones((3, 3), dtype=bool))
    assert _colouring(pat)[0] == 3


def test_coloured_jacobian_against_the_dense_one():
    """On the two-link robust proposed loop (42 states) at a perturbed state, the
    coloured finite-difference Jacobian (pattern from the dense one) takes 18
    evaluations instead of 42 and gives the same matrix to finite-difference accuracy."""
    from fjrun.blocks.layout import IT_NW, IT_NY
    from fjrun.blocks.loop import closed_loop
    from fjrun.build import build

    problem = build(fjrun.load_spec(ROOT / "experiments" / "two-link-robust-proposed.toml"))
    it, fp = problem.args
    rng = np.random.default_rng(3)
    x = problem.x0 + 1e-2 * rng.normal(size=problem.x0.size)
    nx = x.size
    f0 = np.empty(nx)
    closed_loop(0.3, x, f0, np.empty(int(it[IT_NY])), np.empty(int(it[IT_NW])), it, fp)
    Jd = np.empty((nx, nx))
    assert _fd(problem, 0.3, x, f0, Jd, np.zeros((1, 1), np.uint8), 0,
               np.zeros(1, np.int64)) == nx
    pat = Jd != 0
    ncol, cc = _colouring(pat)
    assert ncol == 18 <= nx // 2
    Jc = np.full((nx, nx), np.nan)
    assert _fd(problem, 0.3, x, f0, Jc, pat.astype(np.uint8), ncol, cc) == ncol
    assert (Jc[~pat] == 0).all()
    scale = np.abs(Jd).max(axis=0)  # per column
    assert np.all(np.abs(Jc - Jd) <= 1e-6 * scale + 1e-9), np.max(np.abs(Jc - Jd) / scale)


def test_jacobian_modes_end_to_end():
    """'auto' colours the two-link arm (18 colours for 42 states without the weight
    groups) and keeps the paper's single link dense (15 colours for 21 states is more
    than half), so the paper runs keep their bits; with the weight groups ('auto' is
    'structured' there) the two-link arm takes fewer colours; coloured, structured and
    dense runs agree to the solver's accuracy."""
    two = ROOT / "experiments" / "two-link-robust-proposed.toml"
    runs = {mode: fjrun.simulate(fjrun.load_spec(two, ["sim.t_end=1.0", f'sim.jacobian="{mode}"']))
            for mode in ("auto", "dense", "coloured", "structured")}
    assert runs["coloured"].stats["jac_colours"] == 18
    assert runs["auto"].stats["jac_colours"] == runs["structured"].stats["jac_colours"] < 18
    assert runs["dense"].stats["jac_colours"] == 0
    assert runs["auto"].timeseries.equals(runs["structured"].timeseries)

    def per_jacobian(st):  # every step evaluates 3 stages, every accepted one f(t_new)
        return (st["nfev"] - 1 - 3 * (st["naccept"] + st["nreject"]) - st["naccept"]) / st["njev"]

    assert per_jacobian(runs["dense"].stats) == 43  # 42 columns and df/dt
    assert runs["dense"].stats["jac_dense"] == runs["dense"].stats["njev"]

    def evaluations(st, per_coloured):  # dense: 42 columns and df/dt
        return st["jac_dense"] * 43 + (st["njev"] - st["jac_dense"]) * per_coloured

    # coloured: 18 colours and df/dt; structured: the colours, psi and df/dt (the
    # colours of the last colouring: earlier ones, on a pattern not yet complete,
    # may have had fewer)
    ns = runs["structured"].stats["jac_colours"]
    for mode, per in (("coloured", 19), ("structured", ns + 2)):
        st = runs[mode].stats
        used = per_jacobian(st) * st["njev"]
        assert evaluations(st, per - 2) < used <= evaluations(st, per), mode
        # the first Jacobian is dense, then one in 8 at most (one in 32 once the
        # pattern stops growing)
        assert 1 <= st["jac_dense"] <= 1 + (st["njev"] - 1) // 8, mode
    b = runs["dense"].metrics["itae"]
    for mode in ("coloured", "structured"):
        assert abs(runs[mode].metrics["itae"] - b) <= 1e-4 * abs(b), mode
    assert _run("robust-proposed", 'sim.method="ros34pw2"', "sim.t_end=0.2").stats["jac_colours"] == 0
    from fjrun.errors import SpecError

    with pytest.raises(SpecError, match=r"sim\.jacobian: 'coloured' applies to method "
                       r"'ros34pw2' only \(got method 'dopri5'\)"):
        fjrun.load_spec(two, ['sim.method="dopri5"', 'sim.jacobian="coloured"'])


def test_colouring_with_rank_one_groups():
    """A group's columns share one colour and count as one unit with the rows of all of
    them; units of one colour share no row; a block of groups that clash only through
    their shared rows needs one colour per group, not per column."""
    rng = np.random.default_rng(11)
    for _ in range(30):
        n, nodes, m = int(rng.integers(1, 5)), int(rng.integers(1, 6)), int(rng.integers(2, 15))
        nx = m + nodes * n
        groups = [(m + i, nodes, n, 0) for i in range(n)]  # W[j]_i at m + j n + i
        pat = rng.random((nx, nx)) < 0.2
        for first, count, stride, _ in groups:
            cols = [first + k * stride for k in range(count)]
            for c in cols:  # the structure: a group's rows shared, its own rows diagonal
                pat[:, c] = pat[:, cols[0]]
                pat[cols, c] = False
                pat[c, c] = True
        ncol, cc = _colouring(pat, groups)
        colour = cc[:nx]
        for first, count, stride, _ in groups:
            assert len({int(colour[first + k * stride]) for k in range(count)}) == 1
        unit = list(range(nx))
        for g, (first, count, stride, _) in enumerate(groups):
            for k in range(count):
                unit[first + k * stride] = nx + g
        for c in range(ncol):
            cols = np.flatnonzero(colour == c)
            rows_of = {}
            for j in cols:
                for i in np.flatnonzero(pat[:, j]):
                    assert rows_of.setdefault(int(i), unit[j]) == unit[j], (c, i)
    # a state and n groups of 5 columns all reaching its row: n + 1 colours (without
    # the groups, 5 n + 1)
    n, nodes = 4, 5
    pat = np.zeros((1 + nodes * n, 1 + nodes * n), dtype=bool)
    pat[0, 1:] = True
    np.fill_diagonal(pat, True)
    groups = [(1 + i, nodes, n, 0) for i in range(n)]
    assert _colouring(pat, groups)[0] == n + 1
    assert _colouring(pat)[0] == nodes * n + 1


@pytest.mark.parametrize("name", ["two-link-robust-proposed", "panda-proposed"])
def test_structured_jacobian_weight_columns(name):
    """The loop sees each joint's RBF weights only through the network output
    W^T psi: the structured Jacobian takes each group's columns from one evaluation,
    as psi_j times one vector. At a perturbed state: the other columns are the plain
    coloured Jacobian's bits; the weight columns match the exact ones (the loop is
    affine in the weights, so a large step has no truncation error) at least as well
    as the dense finite differences; one evaluation per colour plus one for psi."""
    if name.startswith("panda"):
        pytest.importorskip("pinocchio")
    from fjrun.blocks.layout import IT_NW, IT_NY
    from fjrun.blocks.loop import closed_loop
    from fjrun.build import build
    from fjrun.solvers import rosenbrock as ros

    problem = build(fjrun.load_spec(ROOT / "experiments" / f"{name}.toml",
                                    ['controller.adaptation_gains="normalised"']))
    it, fp = problem.args
    G = problem.jac_groups
    n = problem.n
    assert G.shape == (2 * n, 4)  # link and motor network, per joint
    x = problem.x0 + 1e-2 * np.random.default_rng(3).normal(size=problem.x0.size)
    nx = x.size
    y, w = np.empty(int(it[IT_NY])), np.empty(int(it[IT_NW]))
    f0 = np.empty(nx)
    closed_loop(0.3, x, f0, y, w, it, fp)
    Jd = np.empty((nx, nx))
    _fd(problem, 0.3, x, f0, Jd, np.zeros((1, 1), np.uint8), 0, np.zeros(1, np.int64))
    pat = (Jd != 0).astype(np.uint8)
    grp = np.empty(nx, dtype=np.int64)
    ros._group_of(G, nx, grp)
    ros._group_pattern(pat, grp, G)
    ncol_plain, cc_plain = _colouring(pat)
    ncol, cc = _colouring(pat, G)
    assert ncol < ncol_plain
    Jc = np.full((nx, nx), np.nan)
    assert _fd(problem, 0.3, x, f0, Jc, pat, ncol_plain, cc_plain) == ncol_plain
    Js = np.full((nx, nx), np.nan)
    assert _fd(problem, 0.3, x, f0, Js, pat, ncol, cc, G) == ncol + 1
    weights = grp >= 0
    assert weights.sum() == G[:, 1].sum()
    assert np.array_equal(Js[:, ~weights], Jc[:, ~weights])
    exact = np.empty((nx, weights.sum()))
    fs = np.empty(nx)
    for k, j in enumerate(np.flatnonzero(weights)):
        xs = x.copy()
        xs[j] += 1e-2
        closed_loop(0.3, xs, fs, y, w, it, fp)
        exact[:, k] = (fs - f0) / (xs[j] - x[j])
    scale = np.abs(exact).max(axis=0)
    err_s = (np.abs(Js[:, weights] - exact) / scale).max()
    err_d = (np.abs(Jd[:, weights] - exact) / scale).max()
    assert err_s <= max(err_d, 1e-7), (err_s, err_d)
    assert err_s < 1e-4
