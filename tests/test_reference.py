"""The n-joint NumPy + Pinocchio reference (tests/reference/closed_loop.py) on one joint
against the existing single-link NumPy baseline (bench/baseline.py), both written
independently from the paper: the planar arm with n = 1, I = D - m lc^2 is the
single-link model, so both controllers must give the same trajectories.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
T_END = 0.2


def _baseline(name):
    spec = importlib.util.spec_from_file_location("fjrun_bench_baseline", ROOT / "bench/baseline.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    p = mod.Problem(ROOT / "experiments" / name)
    p.t_end = T_END
    return p, p.solve(rtol=1e-9, atol=1e-10)


@pytest.mark.parametrize("kind", ["proposed", "dsc"])
def test_single_joint_reference_matches_single_link_baseline(kind):
    pytest.importorskip("pinocchio")
    from tests.reference.arms import planar_model
    from tests.reference.closed_loop import PAPER_DSC, PAPER_PROPOSED, Loop, PinArm

    p, sol_b = _baseline(f"paper-nominal-{kind}.toml")
    model = planar_model([2.0], [1.0], [1.0], [0.0], 9.81)  # I = D - m lc^2 = 0
    gains = dict(PAPER_PROPOSED if kind == "proposed" else PAPER_DSC)
    loop = Loop(nominal=PinArm(model), true=PinArm(planar_model([2.0], [1.0], [1.0], [0.0], 9.81)),
                k=[10.0], J=[0.5], kind=kind, gains=gains, reference=[(None, 1.0, 1.0, 0.0)])
    sol = loop.solve(T_END, rtol=1e-9, atol=1e-10)
    assert loop.x0.shape == p.x0.shape
    np.testing.assert_allclose(loop.x0, p.x0, rtol=0, atol=1e-12)
    # measured (0.2 s, rtol 1e-9): proposed |dq_link| 1.6e-12 rad, |dq_motor| 6.3e-11 rad, ITAE 8e-16;
    # dsc identical to the last bit. Bounds: about 15 x the measured values.
    err = np.abs(sol.y[:4] - sol_b.y[:4]).max(axis=1)
    assert err[0] < 3e-11 and err[2] < 1e-9, err
    assert abs(loop.itae(sol)[0] - p.itae(sol_b)) < 1e-12
