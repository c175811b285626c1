"""DSC and proposed controller against known answers and an independent implementation.

The reference implementations below are written straight from NOTES.md with
NumPy and scipy's Radau, sharing no code with fjrun's kernels.
"""

import numpy as np
import pytest
from conftest import spec_dict
from scipy.integrate import solve_ivp

from fjrun.simulation import output_grid, simulate
from fjrun.spec import spec_from_dict

m, l, g, k, D, J = 2.0, 1.0, 9.81, 10.0, 2.0, 0.5


def itae(t, e):
    y = t * np.abs(e)
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def reference_dsc(t_end, a2=0.01, a3=0.01, a4=0.01, e1=5.0, e2=45.0, e3=25.0, e4=5.0):
    def parts(t, x):
        x1, x2, x3, x4, x2f, x3f, x4f = x
        S1 = x1 - np.sin(t)
        x2d = -e1 * S1 + np.cos(t)
        dx2f = (x2d - x2f) / a2
        S2 = x2 - x2f
        x3d = x1 + (D * (dx2f - e2 * S2) + m * g * l * np.sin(x1)) / k
        dx3f = (x3d - x3f) / a3
        S3 = x3 - x3f
        x4d = -e3 * S3 + dx3f
        dx4f = (x4d - x4f) / a4
        S4 = x4 - x4f
        tau = J * (dx4f - e4 * S4) - k * (x1 - x3)
        return x2d, x3d, x4d, dx2f, dx3f, dx4f, tau

    def f(t, x):
        x1, x2, x3, x4 = x[:4]
        *_, dx2f, dx3f, dx4f, tau = parts(t, x)
        return [x2, (-m * g * l * np.sin(x1) - k * (x1 - x3)) / D, x4,
                (tau + k * (x1 - x3)) / J, dx2f, dx3f, dx4f]

    x0 = np.zeros(7)
    x0[4] = parts(0, x0)[0]
    x0[5] = parts(0, x0)[1]
    x0[6] = parts(0, x0)[2]
    T = output_grid(t_end, 1e-3)
    sol = solve_ivp(f, (0, t_end), x0, method="Radau", t_eval=T, rtol=1e-9, atol=1e-10)
    return T, sol.y[0] - np.sin(T)


def reference_proposed(t_end, kp=100.0, kd=20.0):
    """Nominal plant, networks idle (their weights stay zero without model error)."""
    h1, kl, h3, kr, a3, a4, eta3, eta4 = 200.0, 10.0, 200.0, 50.0, 1e-3, 1e-3, 100.0, 200.0
    H4 = 1 + kr * h3 * J

    def parts(t, x):
        x1, x2, x3, x4, z1, z2, z3, z4, x3f, x4f = x
        xt1, xt3 = x1 - z1, x3 - z3
        xh2, xh4 = z2 + kl * xt1, z4 + kr * xt3
        tau_l = D * (-np.sin(t) - kp * (x1 - np.sin(t)) - kd * (xh2 - np.cos(t))) \
            + m * g * l * np.sin(x1)
        x3d = x1 + tau_l / k
        S3 = x3 - x3f
        x4d = -eta3 * S3 + (x3d - x3f) / a3
        S4 = xh4 - x4f
        tau = -k * (x1 - x3) - H4 * xt3 + J * ((x4d - x4f) / a4 - eta4 * S4)
        return x3d, x4d, tau, xt1, xt3, xh2, xh4

    def f(t, x):
        x1, x2, x3, x4, z1, z2, z3, z4, x3f, x4f = x
        x3d, x4d, tau, xt1, xt3, xh2, xh4 = parts(t, x)
        return [x2, (-m * g * l * np.sin(x1) - k * (x1 - x3)) / D, x4, (tau + k * (x1 - x3)) / J,
                xh2 + h1 * xt1,
                (k * (x3 - x1) + (1 + kl * h1 * D) * xt1 - m * g * l * np.sin(x1)) / D,
                xh4 + h3 * xt3, (tau + H4 * xt3 + k * (x1 - x3)) / J,
                (x3d - x3f) / a3, (x4d - x4f) / a4]

    x0 = np.zeros(10)
    x0[8] = parts(0, x0)[0]
    x0[9] = parts(0, x0)[1]
    T = output_grid(t_end, 1e-3)
    sol = solve_ivp(f, (0, t_end), x0, method="Radau", t_eval=T, rtol=1e-9, atol=1e-10)
    return T, sol.y[0] - np.sin(T)


def test_dsc_matches_independent_implementation():
    T, e = reference_dsc(10.0)
    r = simulate(spec_from_dict(spec_dict("dsc")))
    # measured: ITAE 2.9e-13 relative, e 4.5e-12 rad (dopri5 rtol 1e-6 is stability-limited
    # to steps far below what its tolerance asks); bounds ~300 x and ~200 x those
    assert r.metrics["itae"] == pytest.approx(itae(T, e), rel=1e-10)
    assert np.max(np.abs(r.timeseries["e_1"].to_numpy() - e)) < 1e-9


def test_dsc_tracks_sine_with_paper_gains():
    r = simulate(spec_from_dict(spec_dict("dsc")))
    m_ = r.metrics
    assert m_["max_ss_error"] < 5e-3  # steady error for t >= 5 s
    assert m_["max_abs_error"] < 0.15
    # the error decays: second half much smaller than the first
    df = r.timeseries
    first = df.loc[df.t < 2, "e_1"].abs().max()
    assert m_["max_ss_error"] < 0.1 * first


def test_proposed_matches_independent_implementation():
    T, e = reference_proposed(10.0)
    d = spec_dict("proposed")
    d["controller"].update(kp=100.0, kd=20.0)
    r = simulate(spec_from_dict(d))
    # measured: ITAE 5.5e-12 relative, e 3.9e-12 rad; bounds 18 x and 250 x those
    assert r.metrics["itae"] == pytest.approx(itae(T, e), rel=1e-10)
    assert np.max(np.abs(r.timeseries["e_1"].to_numpy() - e)) < 1e-9
    assert r.timeseries["proposed.W_link_norm"].max() == 0.0  # the NN is idle (nominal)


def test_observers_converge_nominal():
    """Known answer: nominal plant, observers started at the true state (the arm is at
    rest): the observer error dynamics start at 0 with no forcing, so every estimate
    equals the true state for all t (measured: exactly 0.0 in floating point)."""
    r = simulate(spec_from_dict(spec_dict("proposed")))
    df = r.timeseries
    for est, true in (("proposed.q_link_hat_1", "q_link_1"), ("proposed.q_motor_hat_1", "q_motor_1"),
                      ("proposed.dq_link_hat_1", "dq_link_1"),
                      ("proposed.dq_motor_hat_1", "dq_motor_1")):
        assert (df[est] - df[true]).abs().max() < 1e-12, est
    assert df["proposed.W_link_norm"].max() == 0.0 and df["proposed.W_motor_norm"].max() == 0.0
    assert r.metrics["max_ss_error"] <= 0.0018  # the paper's value


def test_observers_converge_with_model_error():
    """Parameter error without disturbances: the velocity estimates stay accurate."""
    d = spec_dict("proposed", "robust")
    d["disturbance"] = {}
    r = simulate(spec_from_dict(d))
    df = r.timeseries
    late = df.t >= 2.0
    assert df.loc[late, "proposed.dq_link_err_1"].abs().max() < 5e-3
    assert df.loc[late, "proposed.dq_motor_err_1"].abs().max() < 0.5
    assert r.metrics["max_ss_error"] < 5e-3


@pytest.mark.parametrize("reading", ["surrogate", "true"])
def test_weights_bounded_and_readings_run(reading):
    d = spec_dict("proposed", "robust")
    d["controller"]["adaptation_error"] = reading
    d["sim"] = {"t_end": 4.0}
    r = simulate(spec_from_dict(d))
    w = r.timeseries["proposed.W_link_norm"].to_numpy()
    assert np.all(np.isfinite(w)) and w.max() < 1e3
    assert w.max() > 1.0  # the network is actually learning here
    # bounded: the second half does not grow beyond the first
    half = len(w) // 2
    assert w[half:].max() < 2.0 * w[:half].max()


def test_ablation_runs_and_networks_matter_in_robust_case():
    d = spec_dict("proposed", "robust")
    d["sim"] = {"t_end": 4.0}
    with_nn = simulate(spec_from_dict(d))
    d["controller"]["rbf"] = {"enabled": False}
    without = simulate(spec_from_dict(d))
    assert without.timeseries["proposed.W_link_norm"].max() == 0.0
    assert without.metrics["itae"] > 2 * with_nn.metrics["itae"]


def run_controller(prob, t, x1, v2, x3, v4, qd, dqd, ddqd, xc):
    """The controller stage alone (output -> actuator -> update) on a given measurement
    [x1, v2, x3, v4] and reference: (dxc, controller signals, applied torque)."""
    from fjrun.blocks.layout import IT_NW, IT_WMEAS, W_REF, Y_COMMON, Y_DQREF, Y_QREF, Y_TAU
    from fjrun.blocks.loop import controller_only

    n = prob.n
    it, fp = prob.args
    x = np.concatenate([x1, np.full(n, np.nan), x3, np.full(n, np.nan), xc])
    dx = np.zeros_like(x)
    y = np.zeros(len(prob.signal_names))
    w = np.full(int(it[IT_NW]), np.nan)
    om = int(it[IT_WMEAS])
    w[om:om + 4 * n] = np.concatenate([x1, v2, x3, v4])
    w[W_REF:W_REF + n] = ddqd
    y[Y_QREF * n:Y_QREF * n + n] = qd
    y[Y_DQREF * n:Y_DQREF * n + n] = dqd
    controller_only(t, x, dx, y, w, it, fp)
    return dx[4 * n:].copy(), y[Y_COMMON * n:].copy(), y[Y_TAU * n:Y_TAU * n + n].copy()


def test_velocity_free_property():
    """The default reading receives positions only: changing the true velocities the
    controller could see changes nothing."""
    from fjrun.build import build

    prob = build(spec_from_dict(spec_dict("proposed", "robust")))
    rng = np.random.default_rng(0)
    for _ in range(20):
        xc = rng.normal(size=prob.x0.size - 4) * 0.1
        x1, x3 = rng.normal(size=1), rng.normal(size=1)
        outs = []
        for v in (rng.normal(size=2) * 10, rng.normal(size=2) * 10, np.array([np.nan, np.nan])):
            outs.append(run_controller(prob, 0.3, x1, v[:1], x3, v[1:], np.array([0.2]),
                                       np.array([0.9]), np.array([-0.2]), xc))
        for other in outs[1:]:
            for a, b in zip(outs[0], other, strict=True):
                assert np.array_equal(a, b)
        assert np.all(np.isfinite(outs[0][0]))


def test_true_reading_does_use_velocities():
    from fjrun.build import build

    d = spec_dict("proposed", "robust")
    d["controller"]["adaptation_error"] = "true"
    prob = build(spec_from_dict(d))
    xc = prob.x0[4:].copy()
    res = []
    for v in (0.0, 1.0):
        _, _, tau = run_controller(prob, 0.3, np.array([0.1]), np.array([v]), np.array([0.1]),
                                   np.array([v]), np.array([0.2]), np.array([0.9]),
                                   np.array([-0.2]), xc)
        res.append(tau[0])
    assert res[0] != res[1]


def test_default_sensor_hands_nan_velocities():
    """The ideal measurement block gives the velocity-free controller NaN velocities
    (so any use would show), and the full-state DSC the true ones."""
    from fjrun.blocks.layout import IT_NW, IT_NY, IT_WMEAS
    from fjrun.blocks.loop import closed_loop
    from fjrun.build import build

    for kind, measured in (("proposed", False), ("dsc", True)):
        prob = build(spec_from_dict(spec_dict(kind)))
        it, fp = prob.args
        x = prob.x0.copy()
        x[1], x[3] = 0.7, -0.4  # link and motor velocities
        w = np.zeros(int(it[IT_NW]))
        closed_loop(0.1, x, np.zeros_like(x), np.zeros(int(it[IT_NY])), w, it, fp)
        om = int(it[IT_WMEAS])
        assert w[om] == x[0] and w[om + 2] == x[2]
        if measured:
            assert (w[om + 1], w[om + 3]) == (0.7, -0.4)
        else:
            assert np.isnan(w[om + 1]) and np.isnan(w[om + 3])


def test_saturation_limits_torque():
    d = spec_dict("proposed")
    d["plant"] = {"tau_max": 200.0}
    d["sim"] = {"t_end": 3.0}
    r = simulate(spec_from_dict(d))
    assert r.metrics["peak_torque"] <= 200.0 + 1e-9
    assert r.timeseries["tau_cmd_1"].abs().max() > 200.0


def test_observer_initial_velocity_estimate_is_a_spec_choice():
    """A wrong initial velocity estimate is corrected by the observer (networks off);
    with the networks on, they learn from the observer transient and the error
    lingers (documented in docs/reproduction.md)."""
    d = spec_dict("proposed")
    d["controller"]["dq_link_hat0"] = 0.5
    d["controller"]["rbf"] = {"enabled": False}
    d["sim"] = {"t_end": 2.0}
    r = simulate(spec_from_dict(d))
    err = r.timeseries["proposed.dq_link_err_1"].abs()
    t = r.timeseries["t"]
    assert err.iloc[0] == pytest.approx(0.5)
    assert err[t > 1.0].max() < 1e-3 * err.iloc[0]
    d["controller"]["rbf"] = {"enabled": True}
    with_nn = simulate(spec_from_dict(d)).timeseries
    assert with_nn["proposed.W_link_norm"].max() > 1.0
    assert with_nn.loc[with_nn.t > 1.0, "proposed.dq_link_err_1"].abs().max() > err[t > 1.0].max()
