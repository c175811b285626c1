"""Known answers for every numerical block: each kernel function against the formula
it implements, written here directly with NumPy, on random inputs.

- the RBF layer psi_j = exp(-|x - c_j|^2 / (2 b^2)) and the network output W^T psi;
- the whole closed-loop right-hand side, equation by equation, against
  tests/reference/proposed.py (the proposed scheme (13)-(33) and the true plant
  (1)-(2)) and against the standard DSC formulas (NOTES.md section 3), at random
  states, robust plant with disturbances, both adaptation-error readings;
- the plant blocks D(q), C(q, v) v, G(q), the n x n solve and product, saturation
  and the energy of the single-link arm; the actuator stage (direct, saturation);
- the signal terms (sums of sines and constants, per joint and for every joint)
  and their time derivatives.

Metrics on analytic signals are in tests/test_metrics_known.py.
"""

import importlib
import math

import numpy as np
import pytest
from reference.proposed import ROBUST_DIST, ROBUST_PLANT, ProposedReference

from fjrun.build import build
from fjrun.spec import spec_from_dict

# --- the one place this file reaches fjrun's compiled kernels --------------------------
# (importing fjrun.blocks.loop makes every loaded kernel compiled, so the names below
# are read from their modules after it)
KERNELS = {"loop": "fjrun.blocks.loop", "prop": "fjrun.blocks.controllers.proposed",
           "layout": "fjrun.blocks.layout", "plant": "fjrun.blocks.plants.dispatch",
           "single_link": "fjrun.blocks.plants.single_link", "linalg": "fjrun.blocks.linalg",
           "signals": "fjrun.blocks.signals", "saturation": "fjrun.blocks.actuators.saturation",
           "direct": "fjrun.blocks.actuators.direct"}
_cl, _prop, _lay, _plant, _sl, _la, _sig, _sat, _dir = (importlib.import_module(KERNELS[k])
                                                        for k in KERNELS)
importlib.import_module("fjrun._jit").activate()
rbf, net_out = _prop.rbf, _prop.net_out
# the single-link plant's functions: (fp, po, ...), a parameter set at fp[po:]
mass_matrix, coriolis, gravity = _sl.mass_matrix, _sl.coriolis, _sl.gravity
matvec, solve_small = _la.matvec, _la.solve_small
saturate, potential = _sat.saturate, _sl.potential
eval_signal, eval_signal_d2 = _sig.eval_signal, _sig.eval_signal_d2
P = dict(m=_sl.M, l=_sl.L, g=_sl.G, D=_sl.D, k=_lay.P_K, J=_lay.P_J, rows=_sl.ROWS)
TERM_SINE, TERM_CONSTANT, TERM_COLS = _lay.TERM_SINE, _lay.TERM_CONSTANT, _lay.TERM_COLS


def fjrun_eval(problem, t, x):
    """(dx, signals by name) at (t, x); scratch and outputs start as NaN, so a value
    read before it is written shows."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    dx = np.full(x.shape[0], np.nan)
    y = np.full(len(problem.signal_names), np.nan)
    w = np.full(int(problem.it[_lay.IT_NW]), np.nan)
    _cl.closed_loop(t, x, dx, y, w, *problem.args)
    return dx, dict(zip(problem.signal_names, y, strict=True))


def fjrun_rhs(problem, t, x):
    return fjrun_eval(problem, t, x)[0]
# ----------------------------------------------------------------------------------------


RNG = np.random.default_rng(17)


# ---------------------------------------------------------------- RBF layer and network
@pytest.mark.parametrize("nodes,m,width", [(5, 3, 10.0), (7, 4, 2.5), (1, 2, 0.7)])
def test_rbf_layer_is_the_gaussian_formula(nodes, m, width):
    centres = RNG.normal(size=(nodes, m)) * 3.0
    for _ in range(5):
        x = RNG.normal(size=m) * 3.0
        xin = np.concatenate([RNG.normal(size=2), x, RNG.normal(size=3)])  # at an offset
        psi = np.full(nodes + 4, -7.0)
        rbf(xin, 2, m, centres, width, psi, 3)
        want = np.exp(-np.sum((x[None, :] - centres) ** 2, axis=1) / (2.0 * width**2))
        # measured: agreement to 1 ulp-scale (<= 2e-16 relative); bound 1e-14
        np.testing.assert_allclose(psi[3 : 3 + nodes], want, rtol=1e-14, atol=0)
        assert np.all(psi[:3] == -7.0) and np.all(psi[3 + nodes :] == -7.0)  # nothing else


def test_rbf_layer_far_from_every_centre_is_zero_and_at_a_centre_is_one():
    centres = np.array([[0.0, 0.0], [1.0, 2.0]])
    psi = np.empty(2)
    rbf(np.array([1.0, 2.0]), 0, 2, centres, 1.0, psi, 0)
    assert psi[1] == 1.0 and psi[0] == pytest.approx(math.exp(-2.5), rel=1e-15)
    rbf(np.array([1e3, 0.0]), 0, 2, centres, 1.0, psi, 0)  # |x - c|^2 / 2 ~ 5e5 > 708
    assert np.all(psi == 0.0)
    # just inside the underflow cut-off the exact exponential is returned
    rbf(np.array([math.sqrt(2 * 707.0), 0.0]), 0, 2, centres[:1], 1.0, psi, 0)
    assert psi[0] == pytest.approx(math.exp(-707.0), rel=1e-12) and psi[0] > 0


@pytest.mark.parametrize("nodes,n", [(5, 1), (4, 3)])
def test_network_output_is_w_transpose_psi(nodes, n):
    W = RNG.normal(size=(nodes, n))
    psi = RNG.random(nodes)
    Wbuf = np.concatenate([RNG.normal(size=4), W.ravel()])
    psibuf = np.concatenate([RNG.normal(size=1), psi])
    out = np.full(n + 2, 99.0)  # net_out must overwrite, not accumulate on, its slot
    net_out(Wbuf, 4, psibuf, 1, nodes, n, out, 1)
    np.testing.assert_allclose(out[1 : 1 + n], W.T @ psi, rtol=1e-14, atol=1e-15)
    assert out[0] == 99.0 and out[-1] == 99.0


# ---------------------------------------------- closed-loop right-hand side, per equation
ROBUST = {"plant": {"actual": {"m": 2.2, "l": 1.1, "k": 11.0, "D": 2.2, "J": 0.55}},
          "disturbance": {"link": [{"kind": "sine", "amplitude": 50.0, "omega": 8.0}],
                          "motor": [{"kind": "sine", "amplitude": 100.0, "omega": 8.0}]}}


def _random_state(nn):
    x = np.empty(11 + 2 * nn)
    x[:4] = RNG.uniform(-1, 1), RNG.uniform(-2, 2), RNG.uniform(-5, 5), RNG.uniform(-50, 50)
    x[4:8] = x[:4] + RNG.normal(size=4) * (0.01, 0.5, 0.01, 5.0)
    x[8], x[9], x[10] = RNG.uniform(-5, 5), RNG.uniform(-50, 50), RNG.uniform(-300, 300)
    x[11:] = RNG.normal(size=2 * nn)
    return x


@pytest.mark.parametrize("reading", ["surrogate", "true"])
def test_proposed_rhs_is_each_equation(reading):
    over = dict(F_r=1000.0, tau_filter=0.002, kp=81.0, kd=17.0, h1=150.0, kappa_l=12.0,
                h3=220.0, kappa_r=40.0, alpha3=2e-3, alpha4=1.5e-3, eta3=90.0, eta4=210.0,
                F_l=900.0, eta_l=0.3, eta_r=0.2)
    spec = spec_from_dict({
        "name": "rhs", **ROBUST, "plant": {**ROBUST["plant"], "tau_max": 1.5e6},
        "controller": {"kind": "proposed", "adaptation_error": reading, **over,
                       "rbf": {"nodes": 5, "width": 7.0}},
    })
    problem = build(spec)
    ref = ProposedReference(plant=ROBUST_PLANT, dist=ROBUST_DIST, reading=reading, width=7.0,
                            tau_max=1.5e6, **over)
    assert problem.state_names[4:11] == tuple(
        f"proposed.{s}_1" for s in ("z1", "z2", "z3", "z4", "x3f", "x4f", "tau_f"))
    worst = 0.0
    clipped = 0
    for _ in range(20):
        t = RNG.uniform(0, 10)
        x = _random_state(5)
        (got, sig), want = fjrun_eval(problem, t, x), ref.rhs(t, x)
        err = np.abs(got - want) / (np.abs(want) + 1e-6)
        worst = max(worst, err.max())
        bad = np.flatnonzero(err > 1e-11)
        assert bad.size == 0, [(problem.state_names[j], got[j], want[j]) for j in bad]
        # every signal the controller reports, against the same formulas
        c = ref.controller(t, x)
        nn = ref.nn
        want_sig = {
            "q_ref_1": math.sin(t), "dq_ref_1": math.cos(t), "e_1": x[0] - math.sin(t),
            "tau_1": c["tau"], "tau_cmd_1": c["tau_cmd"], "tau_dl_1": 50 * math.sin(8 * t),
            "tau_dr_1": 100 * math.sin(8 * t),
            "proposed.q_link_hat_1": x[4], "proposed.dq_link_hat_1": c["xh2"],
            "proposed.q_motor_hat_1": x[6], "proposed.dq_motor_hat_1": c["xh4"],
            "proposed.tau_l_1": c["tau_l"], "proposed.x3d_1": c["x3d"], "proposed.x4d_1": c["x4d"],
            "proposed.S3_1": c["S3"], "proposed.S4_1": c["S4"],
            "proposed.E_link_hat_1": c["El"], "proposed.E_motor_hat_1": c["Er"],
            "proposed.tau_f_1": x[10], "proposed.W_link_norm": np.linalg.norm(x[11 : 11 + nn]),
            "proposed.W_motor_norm": np.linalg.norm(x[11 + nn :]),
        }
        assert set(want_sig) == set(sig)
        for name, v in want_sig.items():
            assert abs(sig[name] - v) <= 1e-11 * (abs(v) + 1e-6), (name, sig[name], v)
        clipped += c["tau"] != c["tau_cmd"]
    # measured worst relative deviation over 200 random states: 4.7e-15 (surrogate),
    # 4.4e-14 (true; rounding order); bound 1e-11 per component (safety factor ~200);
    # a planted wrong sign or constant moves a component by >= 1e-3
    assert worst < 1e-11
    assert 0 < clipped < 20  # the torque limit acts in some states, not all


def test_dsc_rhs_is_each_equation():
    gains = dict(alpha2=0.02, alpha3=0.015, alpha4=0.012, eta1=6.0, eta2=40.0, eta3=27.0,
                 eta4=7.0)
    problem = build(spec_from_dict({"name": "rhs", **ROBUST, "controller": {"kind": "dsc", **gains},
                                    "plant": {**ROBUST["plant"], "tau_max": 8e4}}))
    m, l, g, k, D, J = 2.0, 1.0, 9.81, 10.0, 2.0, 0.5
    mt, lt, kt, Dt, Jt = 2.2, 1.1, 11.0, 2.2, 0.55
    a2, a3, a4 = gains["alpha2"], gains["alpha3"], gains["alpha4"]
    e1, e2, e3, e4 = gains["eta1"], gains["eta2"], gains["eta3"], gains["eta4"]
    clipped = 0
    for _ in range(20):
        t = RNG.uniform(0, 10)
        x = np.concatenate([_random_state(0)[:4], RNG.uniform(-5, 5, 3)])
        x1, x2, x3, x4, x2f, x3f, x4f = x
        S1 = x1 - math.sin(t)
        x2d = -e1 * S1 + math.cos(t)
        dx2f = (x2d - x2f) / a2
        S2 = x2 - x2f
        x3d = x1 + (D * (dx2f - e2 * S2) + m * g * l * math.sin(x1)) / k
        dx3f = (x3d - x3f) / a3
        x4d = -e3 * (x3 - x3f) + dx3f
        dx4f = (x4d - x4f) / a4
        tau_cmd = J * (dx4f - e4 * (x4 - x4f)) - k * (x1 - x3)
        tau = min(max(tau_cmd, -8e4), 8e4)
        clipped += tau != tau_cmd
        want = [x2, (50 * math.sin(8 * t) - mt * g * lt * math.sin(x1) - kt * (x1 - x3)) / Dt,
                x4, (tau + 100 * math.sin(8 * t) + kt * (x1 - x3)) / Jt, dx2f, dx3f, dx4f]
        # bound 1e-11 relative (rounding order is ~1e-14, as for the proposed rhs)
        dx, sig = fjrun_eval(problem, t, x)
        np.testing.assert_allclose(dx, want, rtol=1e-11, atol=1e-10)
        want_sig = {"dsc.x2d_1": x2d, "dsc.x3d_1": x3d, "dsc.x4d_1": x4d, "dsc.S1_1": S1,
                    "dsc.S2_1": S2, "dsc.S3_1": x3 - x3f, "dsc.S4_1": x4 - x4f, "tau_1": tau,
                    "tau_cmd_1": tau_cmd, "e_1": S1, "q_ref_1": math.sin(t), "dq_ref_1": math.cos(t)}
        for name, v in want_sig.items():
            assert abs(sig[name] - v) <= 1e-11 * (abs(v) + 1e-6), (name, sig[name], v)
    assert 0 < clipped < 20  # the torque limit acts in some states, not all


def test_open_loop_rhs_with_saturation_and_signal_terms():
    spec = spec_from_dict({
        "name": "ol", "plant": {"tau_max": 3.0, "actual": {"k": 12.0}},
        "controller": {"kind": "open-loop", "torque": [
            {"kind": "sine", "amplitude": 5.0, "omega": 2.0, "phase": 0.3},
            {"kind": "constant", "value": 0.5}]},
        "disturbance": {"link": [{"kind": "constant", "value": 0.7}]},
    })
    problem = build(spec)
    for t in (0.0, 0.4, 1.3, 2.9):
        x = _random_state(0)[:4]
        tau = min(max(5.0 * math.sin(2 * t + 0.3) + 0.5, -3.0), 3.0)
        want = [x[1], (0.7 - 2 * 9.81 * math.sin(x[0]) - 12.0 * (x[0] - x[2])) / 2.0, x[3],
                (tau + 12.0 * (x[0] - x[2])) / 0.5]
        np.testing.assert_allclose(fjrun_rhs(problem, t, x), want, rtol=1e-13, atol=1e-13)


# ---------------------------------------------------------------------- plant blocks
PO = 3  # a parameter set placed at an offset in fp, behind values that must not be read


def _rows(n, **vals):
    pp = np.zeros((P["rows"], n))
    for name, v in vals.items():
        pp[P[name]] = v
    return pp


def _fp(pp):
    return np.concatenate([np.full(PO, 1e300), pp.ravel()])


def test_single_link_mass_coriolis_gravity():
    n = 3
    pp = _rows(n, m=[2.0, 1.5, 0.5], l=[1.0, 0.3, 2.0], g=9.81, D=[2.0, 0.7, 4.0])
    fp = _fp(pp)
    q = np.concatenate([[9.0], RNG.uniform(-3, 3, n)])  # at offset 1
    v = np.concatenate([[9.0, 9.0], RNG.uniform(-3, 3, n)])
    wk = np.full(4, np.nan)  # the kind's scratch (single link: none used)
    M = np.full(n * n + 1, 5.0)
    mass_matrix(fp, PO, q, 1, n, M, 1, wk, 0)
    np.testing.assert_array_equal(M[1:].reshape(n, n), np.diag(pp[P["D"]]))
    assert M[0] == 5.0
    out = np.full(n + 1, 5.0)
    coriolis(fp, PO, q, 1, v, 2, n, out, 1, wk, 0)
    np.testing.assert_array_equal(out[1:], 0.0)
    gravity(fp, PO, q, 1, n, out, 1, wk, 0)
    np.testing.assert_allclose(out[1:], pp[P["m"]] * 9.81 * pp[P["l"]] * np.sin(q[1:]),
                               rtol=1e-15)
    assert out[0] == 5.0


@pytest.mark.parametrize("n", [1, 3])
def test_plant_derivative_is_the_flexible_joint_model(n):
    """plant_deriv on hand-built tables (n joints; the single-link rows per joint, motor
    damping B set, the true parameter set at an offset, NaN-filled scratch) against
    D ddq_l = tau_dl - G - K (q_l - q_r), J ddq_r = tau + tau_dr + K (q_l - q_r) - B dq_r."""
    pp = _rows(n, m=RNG.uniform(0.5, 3, n), l=RNG.uniform(0.3, 2, n), g=9.81,
               D=RNG.uniform(0.5, 3, n), k=RNG.uniform(5, 20, n), J=RNG.uniform(0.1, 1, n))
    pp[_lay.P_B] = RNG.uniform(0.1, 2, n)
    fp = _fp(pp)
    b = _lay.IT_HEADER
    flexible = importlib.import_module("fjrun.blocks.plants.flexible")
    # the plant row's extra ints as the builder writes them: its INTS in their order,
    # then the offsets of its layout's fields (states at 2, scratch at 1)
    slots = flexible.LAYOUT.slot_ints({"params": 0, "states": 2, "signals": 0, "scratch": 1},
                                      n=n)
    it = np.zeros(b + _lay.BLOCK_ROW + len(_plant.INTS) + len(slots), dtype=np.int64)
    it[_lay.IT_N], it[_lay.IT_PLANT] = n, b
    it[b + _lay.B_XO], it[b + _lay.B_WO] = 2, 1
    importlib.import_module("fjrun.blocks.abi").bind_block(it, b, "plant", _sl)  # its hooks
    it[b + _lay.B_EXTRA + _plant.INTS.index("actual")] = PO
    it[b + _lay.B_EXTRA + _plant.INTS.index("kind_work")] = 1 + _plant.deriv_work(n)
    first = b + _lay.B_EXTRA + len(_plant.INTS)
    it[first: first + len(slots)] = slots
    x = np.concatenate([[7.0, 7.0], RNG.uniform(-2, 2, 4 * n)])
    y = RNG.normal(size=_lay.Y_COMMON * n) * 10.0
    w = np.full(2 + _plant.deriv_work(n) + _sl.work_size(n), np.nan)
    dx = np.full(x.size, -3.0)
    _plant.plant_deriv(0.7, x, dx, y, w, it, fp, b)
    ql, dql, qr, dqr = x[2:].reshape(4, n)
    tau, tdl, tdr = (y[s * n : (s + 1) * n] for s in (_lay.Y_TAU, _lay.Y_TDL, _lay.Y_TDR))
    spring = pp[P["k"]] * (ql - qr)
    want = np.concatenate([
        dql, (tdl - pp[P["m"]] * 9.81 * pp[P["l"]] * np.sin(ql) - spring) / pp[P["D"]], dqr,
        (tau + tdr + spring - pp[_lay.P_B] * dqr) / pp[P["J"]]])
    np.testing.assert_allclose(dx[2:], want, rtol=1e-13, atol=1e-13)
    assert np.all(dx[:2] == -3.0)  # nothing outside the plant's states


@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_solve_small_and_matvec_against_numpy(n):
    for trial in range(10):
        A = RNG.normal(size=(n, n))
        if trial % 2 and n > 1:
            A[0, 0] = 1e-14  # needs pivoting
            A[n - 1, 0] = 3.0
        b = RNG.normal(size=n)
        Mbuf = np.concatenate([[1.0, 2.0], A.ravel()])
        bbuf = np.concatenate([[3.0], b])
        scratch = np.zeros(n * n + n + 1)
        out = np.full(n + 1, 7.0)
        solve_small(Mbuf, 2, bbuf, 1, n, out, 1, scratch, 1)
        want = np.linalg.solve(A, b)
        np.testing.assert_allclose(out[1:], want, rtol=1e-9, atol=1e-11)
        np.testing.assert_array_equal(Mbuf[2:], A.ravel())  # inputs untouched
        np.testing.assert_array_equal(bbuf[1:], b)
        mv = np.full(n + 2, 7.0)
        matvec(Mbuf, 2, bbuf, 1, n, mv, 2)
        np.testing.assert_allclose(mv[2:], A @ b, rtol=1e-13, atol=1e-14)
        assert mv[0] == mv[1] == 7.0


@pytest.mark.parametrize("m", [40, 77])
def test_ros34pw2_w_solve_against_numpy(m):
    """The W solve of ros34pw2 (Schur complement over the trailing diagonal block,
    sparse coupling lists; from LARGE_M on the factors transposed and the
    substitutions by columns, below by rows) against numpy.linalg.solve of the
    whole W = I / (h gamma) - J."""
    from fjrun.solvers import rosenbrock as ros

    for mm, trials in ((m, 3), (ros.LARGE_M - 1, 1)):
        nx = mm + 30
        for trial in range(trials):
            J = RNG.normal(size=(nx, nx)) / nx
            J[mm:, mm:] = np.diag(RNG.normal(size=nx - mm))  # weights: diagonal only
            J[:mm, mm:] *= RNG.random((mm, nx - mm)) < 0.1  # sparse coupling
            J[mm:, :mm] *= RNG.random((nx - mm, mm)) < 0.4
            if trial == 1:
                J[0, 0] = 1e3  # pivoting needed
            gi = 1.0 / (1e-3 * ros._GD)
            W = gi * np.eye(nx) - J
            dinv = np.zeros(nx)
            dinv[mm:] = 1.0 / (gi - np.diag(J)[mm:])
            LU = np.zeros((nx, nx))
            B, C = J[:mm, mm:], J[mm:, :mm]
            LU[:mm, :mm] = gi * np.eye(mm) - J[:mm, :mm] - B @ np.diag(dinv[mm:]) @ C
            piv = np.zeros(nx, dtype=np.int64)
            factor = ros._lu_factor_t if mm >= ros.LARGE_M else ros._lu_factor
            assert factor(LU, piv, mm)
            sp = np.zeros(2 + nx * nx // 2 + 2 * nx + 4, dtype=np.int64)
            ros._block_pattern(np.ascontiguousarray(J), mm, sp)
            b = RNG.normal(size=(2, nx))
            want = np.linalg.solve(W, b[1])
            ros._w_solve(LU, piv, np.ascontiguousarray(J), dinv, mm, sp, b, 1)
            np.testing.assert_allclose(b[1], want, rtol=1e-10, atol=1e-12)


def test_saturate_clips_to_the_limit():
    fp = np.concatenate([[9.0], [1.0, 2.0, 3.0]])  # tau_max at fp[1:]
    cmd = np.array([0.0, 5.0, -5.0, 2.5])
    out = np.full(4, 8.0)
    saturate(fp, 1, cmd, 1, out, 0, 3)
    np.testing.assert_array_equal(out, [1.0, -2.0, 2.5, 8.0])


@pytest.mark.parametrize("tau_max", [None, 1.5])
def test_actuator_stage_clips_only_with_a_limit(tau_max):
    """The actuator block chosen by the builder (saturation with plant.tau_max, else
    direct) sets y[tau] from y[tau_cmd] in the loop's own tables."""
    plant = {} if tau_max is None else {"tau_max": tau_max}
    problem = build(spec_from_dict({"name": "act", "plant": plant,
                                    "controller": {"kind": "dsc"}}))
    blk = problem.blocks["actuator"]
    assert blk.kind == ("direct" if tau_max is None else "saturation")
    apply = (_dir if tau_max is None else _sat).apply
    for cmd in (0.3, -1.2, 4.0, -7.5):
        y = np.full(len(problem.signal_names), np.nan)
        y[problem.signal_index("tau_cmd_1")] = cmd
        w = np.full(int(problem.it[_lay.IT_NW]), np.nan)
        apply(0.0, problem.x0.copy(), y, w, problem.it, problem.fp, blk.base)
        want = cmd if tau_max is None else min(max(cmd, -tau_max), tau_max)
        assert y[problem.signal_index("tau_1")] == want
        assert y[problem.signal_index("tau_cmd_1")] == cmd


def test_energy_formula():
    """Kinetic + spring + gravity energy of the arm from the plant blocks (D(q) by
    mass_matrix, the gravity potential by single_link.potential) against the formula."""
    n = 2
    pp = _rows(n, m=[2.0, 1.0], l=[1.0, 0.5], g=9.81, D=[2.0, 0.3], k=[10.0, 4.0], J=[0.5, 0.2])
    ql, dql, qr, dqr = (RNG.uniform(-2, 2, n) for _ in range(4))
    want = (0.5 * np.sum(pp[P["D"]] * dql**2) + 0.5 * np.sum(pp[P["J"]] * dqr**2)
            + 0.5 * np.sum(pp[P["k"]] * (ql - qr) ** 2)
            + np.sum(pp[P["m"]] * 9.81 * pp[P["l"]] * (1 - np.cos(ql))))
    pot = potential(pp.ravel(), n, ql)
    assert pot == pytest.approx(np.sum(pp[P["m"]] * 9.81 * pp[P["l"]] * (1 - np.cos(ql))),
                                rel=1e-14)
    M = np.empty(n * n)
    mass_matrix(_fp(pp), PO, ql, 0, n, M, 0, np.empty(0), 0)
    Mv = np.empty(n)
    matvec(M, 0, dql, 0, n, Mv, 0)
    got = (0.5 * dql @ Mv + 0.5 * np.sum(pp[P["J"]] * dqr**2)
           + 0.5 * np.sum(pp[P["k"]] * (ql - qr) ** 2) + pot)
    assert got == pytest.approx(want, rel=1e-14)


# --------------------------------------------------------------------------- signals
def test_signal_terms_and_derivatives():
    # signal 0: 1.5 sin(2 t + 0.4) on every joint, 0.3 sin(5 t) on joint 2, constant 0.7 on
    # joint 1; signal 1 (must be ignored when evaluating 0): constant 9
    rows = np.array([
        [0, -1, TERM_SINE, 1.5, 2.0, 0.4],
        [0, 1, TERM_SINE, 0.3, 5.0, 0.0],
        [0, 0, TERM_CONSTANT, 0.7, 0.0, 0.0],
        [1, -1, TERM_CONSTANT, 9.0, 0.0, 0.0],
    ])
    assert rows.shape[1] == TERM_COLS
    # the table at fp[2:], between values not to be read (a signal-0 row past its end)
    so, nrows = 2, rows.shape[0]
    sig = np.concatenate([[1.0, 1.0], rows.ravel(), [0, -1, TERM_CONSTANT, 100.0, 0, 0]])
    n = 3

    def want(t, order):
        base = 1.5 * 2.0**order * math.sin(2 * t + 0.4 + order * math.pi / 2)
        out = np.full(n, base)
        out[1] += 0.3 * 5.0**order * math.sin(5 * t + order * math.pi / 2)
        out[0] += 0.7 if order == 0 else 0.0
        return out

    for t in (0.0, 0.37, 2.0, 7.9):
        for order in (0, 1, 2, 3):
            out = np.full(n + 1, 4.0)
            eval_signal(sig, so, nrows, 0, t, order, n, out, 1)
            np.testing.assert_allclose(out[1:], want(t, order), rtol=1e-12, atol=1e-13)
            assert out[0] == 4.0
        o0, o1, o2 = np.full(n + 1, 4.0), np.full(n + 2, 4.0), np.full(n, 4.0)
        eval_signal_d2(sig, so, nrows, 0, t, n, o0, 1, o1, 2, o2, 0)
        np.testing.assert_allclose(o0[1:], want(t, 0), rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(o1[2:], want(t, 1), rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(o2, want(t, 2), rtol=1e-12, atol=1e-13)
        out = np.zeros(n)
        eval_signal(sig, so, nrows, 1, t, 0, n, out, 0)
        np.testing.assert_array_equal(out, 9.0)

