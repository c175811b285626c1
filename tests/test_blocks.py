"""The block interface: registry-derived names, the differential (compiled against
plain-Python) guard of the fast path, spec ``extends``, one copy of the paper's
experiment files, the store reading runs without numba, and the ``pd`` block
against an independent NumPy implementation."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from conftest import EXPERIMENTS, ROOT, spec_dict

from fjrun.errors import SpecError
from fjrun.spec import load_spec, spec_from_dict

PAPER = ["nominal-dsc", "nominal-proposed", "robust-dsc", "robust-proposed"]
SHORT = ["sim.t_end=0.3", "metrics.steady_state_from=0.1"]

_DUMP = textwrap.dedent("""
    import json, sys
    import numpy as np
    from fjrun.simulation import simulate
    from fjrun.spec import load_spec
    out = {}
    for name in sys.argv[2:]:
        r = simulate(load_spec(f"{sys.argv[1]}/paper-{name}.toml", %r))
        out[name] = {"metrics": r.metrics, "stats": {k: v for k, v in r.stats.items()},
                     "table": r.timeseries.to_numpy().tolist(),
                     "columns": list(r.timeseries.columns)}
    print(json.dumps(out))
""") % (SHORT,)


def _runs(no_jit: bool) -> dict:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("FJRUN_NO_JIT", None)
    if no_jit:
        env["FJRUN_NO_JIT"] = "1"
    out = subprocess.run([sys.executable, "-c", _DUMP, str(EXPERIMENTS), *PAPER], env=env,
                         capture_output=True, text=True, check=True, timeout=600)
    return json.loads(out.stdout)


def test_compiled_equals_plain_python_on_the_paper_experiments():
    """The compiled kernels (numba, with the unchecked ``borrow`` intrinsic) against the
    same code run as plain Python (FJRUN_NO_JIT=1), 0.3 s of each paper experiment:
    the same solver path (steps, rejections, RHS calls) and the same trajectories.
    Measured: bit-identical; the bound allows 1e-12 relative for libm differences."""
    plain, fast = _runs(True), _runs(False)
    for name in PAPER:
        a, b = plain[name], fast[name]
        assert a["columns"] == b["columns"]
        assert a["stats"] == b["stats"], name
        A, B = np.array(a["table"]), np.array(b["table"])
        assert A.shape == B.shape and A.shape[0] == 301
        scale = np.maximum(np.abs(A).max(axis=0), 1e-300)
        assert np.all(np.abs(A - B) / scale <= 1e-12), name
        for key, v in a["metrics"].items():
            assert b["metrics"][key] == pytest.approx(v, rel=1e-12, abs=0), (name, key)


def test_reading_a_stored_run_imports_neither_numba_nor_the_builder(tmp_path):
    from fjrun.simulation import simulate

    spec = spec_from_dict(spec_dict("dsc"), ["sim.t_end=0.2"])
    r = simulate(spec, tmp_path)
    code = textwrap.dedent(f"""
        import sys
        from fjrun.store import Store
        r = Store({str(tmp_path)!r}).load_result({r.run_id!r})
        assert r.status == "cached" and len(r.timeseries) == 201
        bad = [m for m in ("numba", "fjrun.build", "fjrun.simulation", "fjrun.blocks.loop")
               if m in sys.modules]
        print(",".join(bad))
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={**os.environ, "PYTHONPATH": str(ROOT)}, check=True)
    assert out.stdout.strip() == ""


def test_error_exit_codes_are_attributes():
    from fjrun.errors import SimulationError, StoreError, StoreWriteError

    assert (SpecError.exit_code, StoreError.exit_code) == (2, 2)
    assert (SimulationError.exit_code, StoreWriteError.exit_code) == (1, 1)
    assert not issubclass(StoreError, SpecError)


def test_registry_labels_and_kinds():
    from fjrun.blocks import registry
    from fjrun.store import reading_of

    # the built-ins in code order (plug-ins from other packages are appended after them)
    assert registry.CONTROLLERS.kinds[:7] == ("dsc", "proposed", "open-loop", "pd", "backstepping",
                                              "cf-backstepping", "singular-perturbation")
    assert reading_of({"controller": {"kind": "dsc"}}) == "full-state"
    assert reading_of({"controller": {"kind": "pd"}}) == "motor-side (q_r, dq_r)"
    assert reading_of({"controller": {"kind": "open-loop"}}) == "open-loop"
    assert reading_of({"controller": {"kind": "proposed", "adaptation_error": "true"}}
                      ).startswith("true (not implementable")
    with pytest.raises(SpecError, match="controller: unknown kind 'nope'; valid kinds: .*'pd'"):
        spec_from_dict(spec_dict("nope"))


def test_paper_experiments_have_one_copy():
    """experiments/paper-*.toml are links to the packaged files (fjrun/paper/), which
    fjrun compare uses after a plain pip install; no byte-identical second copy."""
    packaged = sorted((ROOT / "fjrun" / "paper").glob("*.toml"))
    # the paper's four, then the multi-joint benchmarks, all linked the same way
    assert len([p for p in packaged if p.name.startswith("paper-")]) == 4
    for p in packaged:
        link = EXPERIMENTS / p.name
        assert link.is_symlink() and link.resolve() == p.resolve()
    contents = {}
    for p in list(ROOT.joinpath("experiments").glob("*.toml")) + packaged:
        if not p.is_symlink():
            assert p.read_bytes() not in contents, (p, contents.get(p.read_bytes()))
            contents[p.read_bytes()] = p


def test_extends_merges_tables_and_reports_bad_bases(tmp_path):
    base = tmp_path / "base.toml"
    base.write_text('name = "b"\n[controller]\nkind = "dsc"\neta1 = 7.0\n[sim]\nt_end = 2.0\n')
    child = tmp_path / "child.toml"
    child.write_text('extends = "base.toml"\nname = "c"\n[controller]\neta2 = 40.0\n')
    s = load_spec(child)
    assert (s.name, s.controller.eta1, s.controller.eta2, s.sim.t_end) == ("c", 7.0, 40.0, 2.0)
    mc = load_spec(EXPERIMENTS / "robust-montecarlo.toml")
    robust = load_spec(EXPERIMENTS / "paper-robust-dsc.toml")
    assert mc.plant == robust.plant and mc.disturbance == robust.disturbance
    child.write_text('extends = "fjrun:nope.toml"\nname = "c"\n')
    with pytest.raises(SpecError, match="not a spec shipped with fjrun"):
        load_spec(child)
    base.write_text('extends = "child.toml"\n')
    child.write_text('extends = "base.toml"\n')
    with pytest.raises(SpecError, match="cycle"):
        load_spec(child)


# ----------------------------------------------------------------- pd block


def _pd_numpy(t_end, kp, kd, p):
    """Independent: single-link plant (58) with Tomei's PD, NumPy + scipy Radau."""
    from scipy.integrate import solve_ivp

    m, l, g, D, k, J = p
    def G(q):
        return m * g * l * np.sin(q)

    def f(t, s):
        q, dq, th, dth = s
        qd = np.sin(t)
        th_d = qd + G(qd) / k
        tau = -kp * (th - th_d) - kd * dth + G(qd)
        return [dq, (-G(q) - k * (q - th)) / D, dth, (tau + k * (q - th)) / J]

    T = np.linspace(0.0, t_end, int(round(t_end / 1e-3)) + 1)
    sol = solve_ivp(f, (0.0, t_end), [0.0, 0.0, 0.0, 0.0], method="Radau", t_eval=T,
                    rtol=1e-10, atol=1e-12)
    return T, sol.y


def test_pd_against_independent_numpy():
    from fjrun.simulation import simulate

    d = spec_dict("pd")
    d["controller"] = {"kind": "pd", "kp": 150.0, "kd": 25.0}
    d["sim"] = {"t_end": 4.0, "method": "dopri5", "rtol": 1e-10, "atol": 1e-12}
    r = simulate(spec_from_dict(d))
    T, Y = _pd_numpy(4.0, 150.0, 25.0, (2.0, 1.0, 9.81, 2.0, 10.0, 0.5))
    df = r.timeseries
    assert np.allclose(df["t"], T)
    # measured agreement ~1e-10 rad; bound 1e-7 rad
    assert np.max(np.abs(df["q_link_1"] - Y[0])) < 1e-7
    assert np.max(np.abs(df["q_motor_1"] - Y[2])) < 1e-7
    th_d = np.sin(T) + 2.0 * 9.81 * np.sin(np.sin(T)) / 10.0
    assert np.max(np.abs(df["pd.theta_d_1"] - th_d)) < 1e-12


def test_pd_defaults_regulate():
    """Regulation is the law's guarantee: with the defaults the error to a constant q_d
    decays (slowly: the link mode is damped only through the spring; the independent
    NumPy model gives max |e| 0.32 rad over 5-10 s and 0.05 over 30-40 s)."""
    from fjrun.simulation import simulate

    d = spec_dict("pd")
    d["reference"] = {"terms": [{"kind": "constant", "value": 0.5}]}
    d["sim"] = {"t_end": 40.0, "dt_out": 0.01, "method": "ros34pw2", "rtol": 1e-7,
                "atol": 1e-9}
    df = simulate(spec_from_dict(d)).timeseries
    e = df["e_1"].abs()
    early, late = e[(df.t >= 5) & (df.t <= 10)].max(), e[df.t >= 30].max()
    assert early == pytest.approx(0.3234, rel=1e-3)
    assert late == pytest.approx(0.0522, rel=1e-2)
