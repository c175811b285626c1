"""Known answers for the flexible-joint plant: energy conservation, rigid limit."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fjrun.simulation import simulate
from fjrun.spec import spec_from_dict

M, L, G, D, J = 2.0, 1.0, 9.81, 2.0, 0.5


def energy(df, k):
    q, dq, qr, dqr = (df[c].to_numpy() for c in ("q_link_1", "dq_link_1", "q_motor_1", "dq_motor_1"))
    return 0.5 * D * dq**2 + 0.5 * J * dqr**2 + 0.5 * k * (q - qr) ** 2 + M * G * L * (1 - np.cos(q))


@pytest.mark.parametrize("method", ["dopri5", "rk4", "DOP853"])
def test_unforced_plant_conserves_energy(method):
    spec = spec_from_dict({
        "name": "energy", "controller": {"kind": "open-loop"},
        "plant": {"initial": {"q_link": 0.8, "dq_link": -0.5, "q_motor": -0.3, "dq_motor": 1.0}},
        "sim": {"t_end": 5.0, "dt_out": 1e-3, "method": method, "rtol": 1e-10, "atol": 1e-12,
                "substeps": 4},
    })
    df = simulate(spec).timeseries
    e = energy(df, 10.0)
    assert e[0] > 1.0  # a real motion, not a resting pendulum
    assert np.max(np.abs(e - e[0])) / e[0] < 1e-7
    # and it does move: the spring exchanges energy between link and motor
    assert np.ptp(df["q_link_1"]) > 0.5


def _rigid(tau_amp, omega, t_eval):
    """Rigid one-link arm: (D + J) ddq + m g l sin q = tau(t)."""
    def f(t, x):
        return [x[1], (tau_amp * np.sin(omega * t) - M * G * L * np.sin(x[0])) / (D + J)]
    sol = solve_ivp(f, (0, t_eval[-1]), [0.0, 0.0], t_eval=t_eval, rtol=1e-11, atol=1e-12)
    return sol.y[0]


def _flexible(k, tau_amp, omega, t_end):
    spec = spec_from_dict({
        "name": "rigid-limit", "controller": {"kind": "open-loop", "torque": [
            {"kind": "sine", "amplitude": tau_amp, "omega": omega}]},
        "plant": {"k": k}, "sim": {"t_end": t_end, "dt_out": 1e-3, "rtol": 1e-10, "atol": 1e-12},
    })
    return simulate(spec).timeseries


def test_stiff_joint_approaches_rigid_model():
    tau_amp, omega, t_end = 30.0, 2.0, 3.0
    errs = []
    for k in (1e2, 1e3, 1e4):
        df = _flexible(k, tau_amp, omega, t_end)
        rigid = _rigid(tau_amp, omega, df["t"].to_numpy())
        errs.append(np.max(np.abs(df["q_link_1"].to_numpy() - rigid)))
        # link and motor move together when the joint is stiff
        assert np.max(np.abs(df["q_link_1"] - df["q_motor_1"])) < 2 * tau_amp / k
    assert errs[-1] < 1e-2
    # the deviation shrinks like 1/k (measured ratio 0.10 per decade)
    assert 0.07 < errs[1] / errs[0] < 0.13 and 0.07 < errs[2] / errs[1] < 0.13
