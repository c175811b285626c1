"""The adaptive time loop (fjrun.solvers.common.adaptive) as dopri5 and ros34pw2 run it:
the same stops, limits, status codes and counts for both methods, and compiled code
that a second process loads from the cache."""

from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from conftest import spec_dict

from fjrun.build import build
from fjrun.simulation import output_grid, sample_instants
from fjrun.solvers import method
from fjrun.solvers.common import BOUND, MAX_STEPS, OK, STATUS_TEXT
from fjrun.spec import spec_from_dict

ROOT = Path(__file__).resolve().parents[1]
ADAPTIVE = ["dopri5", "ros34pw2"]


def _solve(name, t_end=0.2, rate_hz=None, **sim):
    """(problem, T, TS, X, status, t_fail, stats) of a short DSC run by method name."""
    extra = {"implementation": {"rate_hz": rate_hz}} if rate_hz else {}
    spec = spec_from_dict(spec_dict("dsc", sim={"t_end": t_end, "method": name, **sim},
                                    **extra))
    p = build(spec)
    T = output_grid(spec.sim.t_end, spec.sim.dt_out)
    TS = sample_instants(p, T)
    X, status, t_fail, stats = method(name).runner()(p, T, TS)
    return p, T, TS, X, status, t_fail, stats


@pytest.mark.parametrize("name", ADAPTIVE)
def test_the_step_limit_stops_both_methods_alike(name, monkeypatch):
    monkeypatch.setattr(importlib.import_module(method(name).module), "MAX_STEPS_LIMIT", 7)
    _, T, _, X, status, t_fail, stats = _solve(name)
    assert status == MAX_STEPS
    assert stats.naccept + stats.nreject == 7
    assert T[0] < t_fail < T[-1]
    # rows up to the failure are written, later ones never were
    assert np.isfinite(X[T <= t_fail]).all()
    assert np.isnan(X[T > t_fail * (1 + 1e-9)]).all()


@pytest.mark.parametrize("name", ADAPTIVE)
def test_a_state_beyond_the_bound_stops_both_methods(name):
    # a filter state starts at 225 and peaks near 265 within 0.2 s
    _, T, _, X, status, t_fail, _ = _solve(name, max_abs_state=250.0)
    assert status == BOUND and "max_abs_state" in STATUS_TEXT[status]
    assert T[0] < t_fail < T[-1]
    assert np.abs(X[T < t_fail]).max() <= 250.0


@pytest.mark.parametrize("rate_hz", [None, 1000.0])
def test_dopri5_evaluation_count(rate_hz):
    """Six evaluations a trial step (five stages and the FSAL one), one at the start and
    two at every sample instant (the update and f afresh): every instant is a stop."""
    _, _, TS, _, status, _, stats = _solve("dopri5", rate_hz=rate_hz)
    assert status == OK
    assert stats.nfev == 1 + 6 * (stats.naccept + stats.nreject) + 2 * TS.size


@pytest.mark.parametrize("rate_hz", [None, 1000.0])
def test_ros34pw2_evaluation_count(rate_hz):
    """With dense Jacobians: three stage evaluations a trial, one at every accepted state,
    nx + 1 a Jacobian (a column each and df/dt), one at the start, two a sample instant."""
    p, _, TS, _, status, _, stats = _solve("ros34pw2", rate_hz=rate_hz, jacobian="dense")
    assert status == OK
    nx = p.x0.size
    assert stats.jac_colours == 0 and stats.jac_dense == stats.njev
    assert stats.nfev == (1 + 3 * (stats.naccept + stats.nreject) + stats.naccept
                          + stats.njev * (nx + 1) + 2 * TS.size)


@pytest.mark.parametrize("name", ADAPTIVE)
def test_statistics_by_scipy_names(name):
    *_, status, _, stats = _solve(name)
    assert status == OK
    d = stats.as_dict()
    assert d["method"] == name and {"nfev", "naccept", "nreject"} <= set(d)
    assert ("njev" in d and "nlu" in d) == (name == "ros34pw2")


def test_the_solvers_load_from_the_cache_in_a_second_process(tmp_path):
    """Every method's compiled code is cacheable: a second process compiles none of the
    solvers' kernels (a kernel passed as a function value to a compiled, not inlined,
    call would make it uncacheable)."""
    code = textwrap.dedent("""
        import json
        from fjrun.spec import spec_from_dict
        from fjrun.simulation import simulate
        from fjrun import _jit
        for m in ("dopri5", "rk4", "ros34pw2"):
            simulate(spec_from_dict({"name": "x", "controller": {"kind": "dsc"},
                                     "sim": {"t_end": 0.01, "method": m}}))
        missed = sorted({d.py_func.__qualname__ for d in _jit._dispatchers.values()
                         if d.py_func.__module__.startswith("fjrun.solvers")
                         and sum(d.stats.cache_misses.values())})
        print(json.dumps(missed))
    """)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop("FJRUN_NO_JIT", None)
    outs = []
    for _ in range(2):
        out = subprocess.run([sys.executable, "-c", code], env=env, cwd=tmp_path,
                             capture_output=True, text=True, timeout=900)
        assert out.returncode == 0, out.stderr[-3000:]
        outs.append(json.loads(out.stdout.strip().splitlines()[-1]))
    assert outs[1] == [], f"compiled again in a second process: {outs[1]}"
