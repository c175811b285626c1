"""The proposed controller with everything active, against an independent reference.

tests/reference/proposed.py writes the scheme from the paper's equations in
NumPy (no fjrun code) and integrates it with scipy's LSODA. Here the networks
adapt (both of them: F_r is raised from the paper's 1e-5, at which the motor
network barely moves, to 1000), the observers start with a wrong velocity
estimate (so x~1, x~3 and the corrections are non-zero), the weights start at
w0 = 0.1 (so the torque filter's fixed-point start matters), on the robust plant
(1.1 x parameters, 50 sin 8t / 100 sin 8t), in both adaptation-error readings.
Whole trajectories are compared: e, both observer velocity errors, |W_l|, |W_r|
and the applied torque.
"""

import numpy as np
import pytest
from conftest import ROOT
from reference.proposed import ROBUST_DIST, ROBUST_PLANT, ProposedReference

import fjrun

SPEC = ROOT / "fjrun" / "paper" / "paper-robust-proposed.toml"
ACTIVE = dict(dq_link_hat0=0.5, dq_motor_hat0=-2.0, F_r=1000.0, w0=0.1)
RTOL = 1e-9  # both solvers; the comparison is limited by LSODA at this setting

# Measured max |fjrun - reference| / max |reference| over the whole trajectory
# (fjrun dopri5 and LSODA both at rtol 1e-9, atol 1e-10; 0.3 s surrogate, 0.2 s true):
#   e 2.4e-9, dq_link_err 2.3e-9, dq_motor_err 4.4e-9, |W_l| 1.5e-9, |W_r| 5.1e-9,
#   tau 1.2e-8; true reading: at most 9.1e-9 (|W_r|)
#   (with Radau at rtol 1e-11 against dopri5 at 1e-11: 2e-13 .. 5e-12).
# Bound: 1e-7, a safety factor of about 8 over the worst (tau) and 20 over the rest.
# A single planted bug in the RBF width, an adaptive law or an observer gain moves
# these by 1e-3 or more.
BOUND = 1e-7
PAIRS = [("e", "e_1"), ("dq_link_err", "proposed.dq_link_err_1"),
         ("dq_motor_err", "proposed.dq_motor_err_1"), ("W_link_norm", "proposed.W_link_norm"),
         ("W_motor_norm", "proposed.W_motor_norm"), ("tau", "tau_1")]


def fjrun_run(reading, t_end):
    sets = [f"controller.{k}={v}" for k, v in ACTIVE.items() if k != "w0"]
    sets += [f"controller.rbf.w0={ACTIVE['w0']}", f"controller.adaptation_error=\"{reading}\"",
             f"sim.t_end={t_end}", "sim.method=dopri5", f"sim.rtol={RTOL}", "sim.atol=1e-10"]
    return fjrun.simulate(fjrun.load_spec(SPEC, sets)).timeseries


@pytest.mark.parametrize("reading,t_end", [("surrogate", 0.3), ("true", 0.2)])
def test_proposed_everything_active_matches_reference(reading, t_end):
    ts = fjrun_run(reading, t_end)
    ref = ProposedReference(plant=ROBUST_PLANT, dist=ROBUST_DIST, reading=reading, **ACTIVE)
    sol = ref.solve(ts["t"].to_numpy(), method="LSODA", rtol=RTOL, atol=1e-10)
    # everything is active: the observer errors and the weights really move
    assert np.abs(sol["dq_link_err"]).max() > 0.1
    assert np.abs(sol["dq_motor_err"]).max() > 1.0
    assert np.ptp(sol["W_link_norm"]) > 1.0
    assert np.ptp(sol["W_motor_norm"]) > 1e-3
    for name, col in PAIRS:
        got = ts[col].to_numpy()
        scale = np.abs(sol[name]).max()
        err = np.abs(got - sol[name]).max() / scale
        assert err < BOUND, f"{name}: relative deviation {err:.3g} (bound {BOUND:g})"
