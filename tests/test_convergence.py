"""Convergence under refinement: the integrators reach the tight-tolerance answer at
their design order."""

import numpy as np
from conftest import spec_dict

from fjrun.simulation import simulate
from fjrun.spec import spec_from_dict


def _final(overrides):
    r = simulate(spec_from_dict(spec_dict("dsc"), ["sim.t_end=1.0", *overrides]))
    return r.timeseries.iloc[-1][["q_link_1", "dq_link_1", "q_motor_1", "dq_motor_1"]].to_numpy(
        dtype=float), r.metrics["itae"]


def test_rk4_fourth_order_and_dopri5_tolerance():
    ref, ref_itae = _final(["sim.method=\"DOP853\"", "sim.rtol=1e-12", "sim.atol=1e-13"])
    errs = []
    for sub in (2, 4, 8):
        x, _ = _final(["sim.method=\"rk4\"", f"sim.substeps={sub}"])
        errs.append(np.max(np.abs(x - ref)))
    ratios = [errs[0] / errs[1], errs[1] / errs[2]]
    assert all(12 < r < 20 for r in ratios), ratios  # 2^4 = 16 for a 4th-order method
    for rtol, bound in ((1e-6, 1e-4), (1e-9, 1e-7)):
        x, itae = _final([f"sim.rtol={rtol}", f"sim.atol={rtol * 1e-2}"])
        assert np.max(np.abs(x - ref)) < bound
        assert abs(itae - ref_itae) / ref_itae < 10 * rtol + 1e-6
