"""Metrics on analytic signals: exact known answers of the trapezoid rule and the
steady-state window (fjrun.metrics.compute_metrics, the definitions in
docs/reproduction.md)."""

import numpy as np
import pandas as pd
import pytest

from fjrun.metrics import METRIC_KEYS, compute_metrics

RNG = np.random.default_rng(5)


def _grid(t_end=3.0, m=200):
    """A non-uniform grid from 0 to t_end (a left sum or midpoint rule is not exact on it)."""
    inner = np.sort(RNG.uniform(0, t_end, m - 2))
    return np.concatenate([[0.0], inner, [t_end]])


def _table(t, es, taus=None):
    d = {"t": t}
    for i, e in enumerate(es, 1):
        d[f"e_{i}"] = e
        d[f"tau_{i}"] = np.zeros_like(t) if taus is None else taus[i - 1]
    return pd.DataFrame(d)


def test_constant_error_gives_exact_integrals():
    t = _grid()
    c = -0.37  # |e| = 0.37
    m = compute_metrics(_table(t, [np.full_like(t, c)]), 1.5)
    T = t[-1]
    # trapezoid is exact for t |e| linear in t: ITAE = |c| T^2 / 2; IAE = |c| T; ISE = c^2 T
    assert m["itae"] == pytest.approx(0.37 * T**2 / 2, rel=1e-13)
    assert m["iae"] == pytest.approx(0.37 * T, rel=1e-13)
    assert m["ise"] == pytest.approx(c * c * T, rel=1e-13)
    assert m["max_abs_error"] == m["max_ss_error"] == pytest.approx(0.37, rel=1e-15)
    assert m["rms_ss_error"] == pytest.approx(0.37, rel=1e-14)
    assert list(m)[: len(METRIC_KEYS)] == list(METRIC_KEYS)


def test_linear_error_trapezoid_values():
    """e = a t: t |e| = a t^2 is not integrated exactly; the trapezoid's known value is
    sum (t_k^2 + t_{k+1}^2)/2 dt_k, which differs from the exact a T^3 / 3 and from a
    left or right Riemann sum on this grid."""
    t = _grid(2.0, 50)
    a = 0.8
    m = compute_metrics(_table(t, [a * t]), 1.0)
    dt = np.diff(t)
    trap = a * np.sum(0.5 * (t[1:] ** 2 + t[:-1] ** 2) * dt)
    assert m["itae"] == pytest.approx(trap, rel=1e-13)
    assert abs(m["itae"] - a * np.sum(t[:-1] ** 2 * dt)) > 1e-3 * trap  # not a left sum
    assert abs(m["itae"] - a * np.sum(t[1:] ** 2 * dt)) > 1e-3 * trap  # not a right sum
    assert m["iae"] == pytest.approx(a * 2.0**2 / 2, rel=1e-13)  # linear: exact
    # ISE of a t: trapezoid of a^2 t^2
    assert m["ise"] == pytest.approx(a * a * np.sum(0.5 * (t[1:] ** 2 + t[:-1] ** 2) * dt),
                                     rel=1e-13)
    # steady window t >= 1: max |e| = a T, rms = sqrt(mean (a t)^2) over those points
    ss = t >= 1.0
    assert m["max_ss_error"] == pytest.approx(a * 2.0, rel=1e-15)
    assert m["rms_ss_error"] == pytest.approx(np.sqrt(np.mean((a * t[ss]) ** 2)), rel=1e-13)


def test_sign_changing_error_uses_abs_value():
    t = np.linspace(0, 2 * np.pi, 20001)
    m = compute_metrics(_table(t, [np.sin(t)]), np.pi)
    # exact: int_0^{2 pi} t |sin t| dt = pi + 3 pi = 4 pi; trapezoid error O(h^2) ~ 1e-7
    assert m["itae"] == pytest.approx(4 * np.pi, rel=1e-6)
    assert m["iae"] == pytest.approx(4.0, rel=1e-6)
    assert m["ise"] == pytest.approx(np.pi, rel=1e-6)


def test_steady_state_window_edge():
    """The window is t >= steady_state_from: the point at the edge is in, the one
    before it is out (even when it is the largest error)."""
    t = np.array([0.0, 0.5, 0.999, 1.0, 1.5, 2.0])
    e = np.array([0.0, 0.1, 5.0, 0.3, -0.2, 0.1])
    m = compute_metrics(_table(t, [e]), 1.0)
    assert m["max_ss_error"] == 0.3  # the edge point t = 1.0 counts, t = 0.999 does not
    assert m["rms_ss_error"] == pytest.approx(np.sqrt((0.09 + 0.04 + 0.01) / 3), rel=1e-14)
    assert m["max_abs_error"] == 5.0
    m = compute_metrics(_table(t, [e]), 1.0 + 1e-6)  # the edge point now is out
    assert m["max_ss_error"] == 0.2
    assert m["rms_ss_error"] == pytest.approx(np.sqrt((0.04 + 0.01) / 2), rel=1e-14)
    m = compute_metrics(_table(t, [e]), 0.999)
    assert m["max_ss_error"] == 5.0
    m = compute_metrics(_table(t, [e]), 2.5)  # empty window
    assert np.isnan(m["max_ss_error"]) and np.isnan(m["rms_ss_error"])


def test_joints_are_summed_maxed_and_rms_combined():
    t = _grid(1.0, 30)
    e1, e2 = np.full_like(t, 0.2), np.full_like(t, -0.5)
    tau1 = np.sin(7 * t) * 3.0
    tau2 = -np.linspace(0, 8.5, t.size)
    m = compute_metrics(_table(t, [e1, e2], [tau1, tau2]), 0.5)
    assert m["itae_1"] == pytest.approx(0.2 / 2, rel=1e-13)
    assert m["itae_2"] == pytest.approx(0.5 / 2, rel=1e-13)
    assert m["itae"] == pytest.approx(0.7 / 2, rel=1e-13)
    assert m["iae"] == pytest.approx(0.7, rel=1e-13)
    assert m["ise"] == pytest.approx(0.04 + 0.25, rel=1e-13)
    assert m["max_abs_error"] == pytest.approx(0.5) and m["max_abs_error_1"] == pytest.approx(0.2)
    assert m["max_ss_error"] == pytest.approx(0.5)
    assert m["rms_ss_error"] == pytest.approx(np.sqrt((0.04 + 0.25) / 2), rel=1e-13)
    assert m["peak_torque"] == 8.5 and m["peak_torque_1"] == pytest.approx(np.abs(tau1).max())
