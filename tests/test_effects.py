"""Implementation effects: spec checks, smooth start, actuator metrics, the diverged
status, motor friction and the sampled-data loop against an independent model."""

import json
import math

import numpy as np
import pandas as pd
import pytest
import sampled_reference as ref
from conftest import spec_dict

from fjrun.cli import main
from fjrun.errors import SpecError
from fjrun.metrics import compute_metrics
from fjrun.simulation import simulate
from fjrun.spec import spec_from_dict

# ------------------------------------------------------------------ spec checks


@pytest.mark.parametrize("imp, needle", [
    ({"rate_hz": -1000}, "implementation.rate_hz"),
    ({"rate_hz": 1000, "link_counts": 4096.5}, "implementation.link_counts"),
    ({"rate_hz": 1000, "motor_counts": True}, "implementation.motor_counts"),
    ({"rate_hz": 1000, "delay_samples": -1}, "implementation.delay_samples"),
    ({"delay_samples": 1}, "implementation.delay_samples: needs implementation.rate_hz"),
    ({"link_noise": 1e-3}, "implementation.link_noise: needs implementation.rate_hz"),
    ({"rate_hz": 1000, "motor_noise": -1e-3}, "implementation.motor_noise"),
    ({"rate_hz": 1000, "torque_rate_max": 0}, "implementation.torque_rate_max"),
    ({"rate_hz": 1000, "discretization": "tustin"}, "implementation.discretization"),
])
def test_bad_implementation_names_the_field(imp, needle):
    with pytest.raises(SpecError) as err:
        spec_from_dict(spec_dict("dsc", implementation=imp))
    msg = str(err.value)
    assert needle in msg and "\n" not in msg


def test_sampled_loop_refuses_solvers_it_does_not_drive():
    with pytest.raises(SpecError, match="sim.method"):
        spec_from_dict(spec_dict("dsc", implementation={"rate_hz": 1000},
                                 sim={"method": "Radau"}))


@pytest.mark.parametrize("discretization", ["euler", "exact"])
def test_ros34pw2_runs_the_sampled_loop_as_dopri5_does(discretization):
    """The stiff solver restarts at each sample instant and runs the per-sample update:
    the same sampled-data solution as dopri5 within the solvers' tolerances, the held
    values equal at every sample (the paper's robust DSC, 1 kHz, 4096-count encoders)."""
    from fjrun.simulation import simulate

    base = {"rate_hz": 1000, "link_counts": 4096, "discretization": discretization}
    runs = {m: simulate(spec_from_dict(spec_dict(
        "dsc", "robust", implementation=base,
        sim={"method": m, "t_end": 0.3, "rtol": 1e-8, "atol": 1e-10}))) for m in
        ("ros34pw2", "dopri5")}
    a, b = (runs[m].timeseries for m in ("ros34pw2", "dopri5"))
    assert list(a.columns) == list(b.columns)
    # the held measurement is a quantised sample: equal where both solvers agree to
    # within a fraction of a count, which they do here
    assert np.array_equal(a["q_link_meas_1"].to_numpy(), b["q_link_meas_1"].to_numpy())
    err = np.max(np.abs(a["q_link_1"].to_numpy() - b["q_link_1"].to_numpy()))
    assert err < 1e-6, err
    assert runs["ros34pw2"].metrics["itae"] == pytest.approx(runs["dopri5"].metrics["itae"],
                                                             rel=1e-5)


def test_cli_bad_implementation_exit_2(tmp_path, capsys):
    p = tmp_path / "s.toml"
    p.write_text('name = "x"\n[controller]\nkind = "dsc"\n[implementation]\nlink_counts = 4096\n')
    with pytest.raises(SystemExit) as exc:
        main(["simulate", str(p), "--store", str(tmp_path / "st")])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "implementation.link_counts: needs implementation.rate_hz" in err
    assert "Traceback" not in err
    assert not (tmp_path / "st" / "catalog.parquet").exists()


# ------------------------------------------------------------------ smooth start


def test_smoothstep_derivatives_match_the_polynomial():
    from fjrun.blocks.smooth import smoothstep

    p = np.polynomial.Polynomial([0, 0, 0, 0, 0, 126, -420, 540, -315, 70])
    u = np.linspace(0, 1, 41)
    for kk in range(5):
        want = p.deriv(kk)(u) if kk else p(u)
        got = np.array([smoothstep(v, kk) for v in u])
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-9)
    assert smoothstep(0.0, 0) == 0.0 and smoothstep(1.0, 0) == 1.0
    for kk in range(1, 5):  # derivatives 1..4 vanish at both ends
        assert smoothstep(0.0, kk) == 0.0 and abs(smoothstep(1.0, kk)) < 1e-9


def _blend_series(t, T, q0, omega=1.3, m=4):
    from fjrun.blocks.smooth import blend

    out = np.empty((t.size, m + 1))
    g = np.empty(m + 1)
    r = np.empty(m + 1)
    for i, s in enumerate(t):
        for kk in range(m + 1):  # q_ld = sin(omega t) and its derivatives
            g[kk] = omega**kk * math.sin(omega * s + 0.5 * math.pi * kk)
        blend(s, T, q0, g, r, m)
        out[i] = r
    return out


def test_blend_analytic_derivatives_against_finite_differences():
    T, q0, hh = 0.8, 0.3, 1e-4
    t = np.linspace(0.01, 1.2, 60)
    r = _blend_series(t, T, q0)
    rp = _blend_series(t + hh, T, q0)
    rm = _blend_series(t - hh, T, q0)
    fd = (rp[:, :4] - rm[:, :4]) / (2 * hh)  # derivative of order j from order j - 1
    # central-difference error ~ h^2 |r'''| / 6 with |r^(5)| up to ~1e5 here
    scale = np.abs(r[:, 1:5]).max(axis=0)
    assert np.all(np.abs(r[:, 1:5] - fd) <= 2e-3 * scale), np.abs(r[:, 1:5] - fd).max(axis=0)


def test_blend_starts_at_rest_and_joins_with_four_continuous_derivatives():
    T, q0 = 0.8, 0.3
    r = _blend_series(np.array([0.0, T - 1e-12, T, T + 1e-9]), T, q0)
    assert r[0, 0] == q0
    np.testing.assert_array_equal(r[0, 1:], 0.0)
    # no jump in q_r ... q_r^(4) at T: the left limit differs by O(1e-12 |r^(5)|) only
    np.testing.assert_allclose(r[1], r[2], atol=1e-7)
    g = _blend_series(np.array([T]), 0.0 + 1e-30, 0.0)  # T ~ 0: the plain reference
    np.testing.assert_allclose(r[2], g[0], atol=1e-12)


def test_loop_tracks_the_blended_reference():
    from fjrun.blocks.smooth import blend

    spec = spec_from_dict(spec_dict("dsc", reference={"smooth_start": 0.5},
                                    plant={"initial": {"q_link": 0.2, "q_motor": 0.2}},
                                    sim={"t_end": 1.0}))
    ts = simulate(spec).timeseries
    r = np.empty(3)
    for s, q, dq in zip(ts.t.values[::50], ts.q_ref_1.values[::50], ts.dq_ref_1.values[::50],
                        strict=True):
        blend(s, 0.5, 0.2, np.array([math.sin(s), math.cos(s), -math.sin(s)]), r, 2)
        assert q == pytest.approx(r[0], abs=1e-15) and dq == pytest.approx(r[1], abs=1e-14)
    assert ts.q_ref_1.iloc[0] == 0.2 and ts.dq_ref_1.iloc[0] == 0.0
    assert ts.q_ref_1.iloc[-1] == math.sin(1.0)
    np.testing.assert_allclose(ts.e_1, ts.q_link_1 - ts.q_ref_1, atol=1e-15)


# ------------------------------------------------------------------ metrics


def test_actuator_metrics_known_answers_continuous():
    t = np.linspace(0, 2 * np.pi, 200001)
    tab = pd.DataFrame({"t": t, "e_1": 0 * t, "tau_1": np.sin(t)})
    m = compute_metrics(tab, 1.0, tau_max=0.5)
    assert m["control_effort"] == pytest.approx(np.pi, rel=1e-9)  # integral of sin^2
    assert m["peak_torque_rate"] == pytest.approx(1.0, rel=1e-8)  # max |cos|
    # |sin t| >= 1/2 on [pi/6, 5pi/6] and [7pi/6, 11pi/6]: 2/3 of the period
    assert m["torque_limit_fraction"] == pytest.approx(2 / 3, abs=1e-4)
    assert compute_metrics(tab, 1.0)["torque_limit_fraction"] == 0.0


def test_actuator_metrics_known_answers_held():
    h = 0.01
    t = np.arange(0, 101) * h  # 1 s, every sample an output time
    seq = np.where(t < 0.5, 3.0, -2.0)  # held 3 N m for 0.5 s, then -2 N m
    tab = pd.DataFrame({"t": t, "e_1": 0 * t, "tau_1": seq})
    m = compute_metrics(tab, 0.5, tau_max=3.0, sample_period=h)
    assert m["control_effort"] == pytest.approx(9 * 0.5 + 4 * 0.5, rel=1e-12)
    assert m["torque_limit_fraction"] == pytest.approx(0.5, rel=1e-12)
    assert m["peak_torque_rate"] == pytest.approx(5.0 / h, rel=1e-12)
    # on a finer output grid the jump still counts over one sample period
    t2 = np.arange(0, 1001) * h / 10
    tab2 = pd.DataFrame({"t": t2, "e_1": 0 * t2, "tau_1": np.where(t2 < 0.5, 3.0, -2.0)})
    assert compute_metrics(tab2, 0.5, sample_period=h)["peak_torque_rate"] == pytest.approx(
        5.0 / h, rel=1e-9)


# ------------------------------------------------------------------ diverged


def test_diverged_run_is_kept_flagged_and_exits_1(tmp_path, capsys):
    p = tmp_path / "s.toml"
    p.write_text('name = "tight"\n[controller]\nkind = "dsc"\n[sim]\nt_end = 1.0\n'
                 "[metrics]\nerror_bound = 1e-4\n")
    store = tmp_path / "st"
    with pytest.raises(SystemExit) as exc:
        main(["simulate", str(p), "--store", str(store), "--json"])
    assert exc.value.code == 1
    run = json.loads(capsys.readouterr().out)["runs"][0]
    assert run["status"] == "diverged" and run["metrics"]["max_abs_error"] > 1e-4
    assert (store / "runs" / f"{run['run_id']}.parquet").is_file()
    cat = pd.read_parquet(store / "catalog.parquet")
    assert list(cat["status"]) == ["diverged"]
    # reused from the store: still diverged, still exit 1, shown in the report
    with pytest.raises(SystemExit) as exc:
        main(["simulate", str(p), "--store", str(store)])
    assert exc.value.code == 1
    assert "diverged" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["report", "--store", str(store), "--format", "json"])
    assert exc.value.code == 0
    assert json.loads(capsys.readouterr().out)["runs"][0]["status"] == "diverged"
    with pytest.raises(SystemExit) as exc:
        main(["store", "verify", "--store", str(store)])
    assert exc.value.code == 0, capsys.readouterr().out


def test_default_error_bound_flags_the_spinning_arm():
    """The issue's case: the paper's proposed scheme under a 200 N m limit spins the arm."""
    spec = spec_from_dict(spec_dict("proposed", plant={"tau_max": 200.0},
                                    sim={"t_end": 3.0, "method": "ros34pw2", "rtol": 1e-4,
                                         "atol": 1e-6}))
    r = simulate(spec)
    assert r.status == "diverged"
    assert r.metrics["max_abs_error"] > math.pi
    assert r.metrics["torque_limit_fraction"] > 0.9


# ------------------------------------------------------------------ friction


def test_motor_friction_steady_speed():
    """A free motor (k ~ 0) under a constant torque settles where
    tau = B v + fc tanh(v / v_eps): v = (2 - 1) / 0.5 = 2 rad/s (tanh(200) = 1)."""
    spec = spec_from_dict({
        "name": "friction", "controller": {"kind": "open-loop",
                                            "torque": [{"kind": "constant", "value": 2.0}]},
        "plant": {"k": 1e-9, "g": 0.0, "B": 0.5, "fc": 1.0, "v_eps": 0.01},
        "sim": {"t_end": 25.0, "dt_out": 0.01, "rtol": 1e-10, "atol": 1e-12},
    })
    ts = simulate(spec).timeseries
    assert ts.dq_motor_1.iloc[-1] == pytest.approx(2.0, abs=1e-7)


# ------------------------------------------------------------------ sampled loop


def _sampled(t_end, imp, **extra):
    sim = {"t_end": t_end, "dt_out": 1e-3, "rtol": 1e-10, "atol": 1e-12}
    sim.update(extra.pop("sim", {}))
    return simulate(spec_from_dict(spec_dict("dsc", implementation=imp, sim=sim, **extra)))


@pytest.mark.parametrize("disc", ["euler", "exact"])
def test_sampled_loop_matches_independent_model(disc):
    imp = {"rate_hz": 1000, "discretization": disc, "velocity": "sampled"}
    ts = _sampled(0.2, imp).timeseries
    R = ref.run(0.2, 1000, disc, velocity="sampled")
    K = len(R["t"])
    # the loop's own integration error (rtol 1e-10) amplified by the controller gains;
    # measured 5e-10 (euler) and 7e-7 (exact) N m on torques of ~2000 N m
    np.testing.assert_allclose(ts.tau_1.values[:K], R["tau"], rtol=0, atol=1e-5)
    np.testing.assert_allclose(ts.q_link_1.values[:K], R["x"][:, 0], rtol=0, atol=1e-9)
    # on a finer output grid the torque and the measurement are held between samples
    fine = _sampled(0.02, imp, sim={"dt_out": 2.5e-4}).timeseries
    for col in ("tau_1", "q_link_meas_1", "q_motor_meas_1"):
        v = fine[col].values[:-1].reshape(-1, 4)
        np.testing.assert_array_equal(v, v[:, :1].repeat(4, axis=1))
    np.testing.assert_allclose(fine.tau_1.values[:-1:4], R["tau"][:20], rtol=0, atol=1e-5)


def test_sampled_effects_discrete_parts_exact():
    """Quantisation, noise, delay, slew limit, saturation: the measurement and torque
    sequences agree with the independent model to rounding."""
    imp = {"rate_hz": 500, "link_counts": 4096, "motor_counts": 4096, "link_noise": 1e-3,
           "motor_noise": 2e-3, "seed": 7, "delay_samples": 2, "torque_rate_max": 2e5}
    r = _sampled(0.3, imp, plant={"tau_max": 1500.0}, sim={"dt_out": 2e-3})
    ts = r.timeseries
    R = ref.run(0.3, 500, "euler", link_counts=4096, motor_counts=4096, link_noise=1e-3,
                motor_noise=2e-3, seed=7, delay=2, rate_max=2e5, tau_max=1500.0)
    K = len(R["t"])
    assert K == 150
    np.testing.assert_allclose(ts.q_link_meas_1.values[:K], R["q_meas"], rtol=0, atol=1e-14)
    np.testing.assert_allclose(ts.q_motor_meas_1.values[:K], R["qm_meas"], rtol=0, atol=1e-14)
    np.testing.assert_allclose(ts.tau_1.values[:K], R["tau"], rtol=0, atol=1e-6)
    delta = 2 * np.pi / 4096
    steps = ts.q_link_meas_1.values / delta
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-9)  # on the encoder grid
    assert np.all(ts.tau_1.values[:2] == 0.0)  # two samples of delay: initial_torque
    assert np.max(np.abs(np.diff(ts.tau_1.values))) <= 2e5 / 500 * (1 + 1e-12)
    assert r.metrics["peak_torque_rate"] <= 2e5 * (1 + 1e-12)
    assert np.max(np.abs(ts.tau_1.values)) <= 1500.0


def test_noise_same_seed_same_bytes_other_seed_other_draws():
    imp = {"rate_hz": 1000, "link_noise": 1e-3, "seed": 3}
    a = _sampled(0.05, imp).timeseries
    b = _sampled(0.05, imp).timeseries
    c = _sampled(0.05, {**imp, "seed": 4}).timeseries
    assert a.to_numpy().tobytes() == b.to_numpy().tobytes()
    assert not np.array_equal(a.q_link_meas_1.values, c.q_link_meas_1.values)
    # noise-free: the measured positions are the true ones at the samples
    d = _sampled(0.05, {"rate_hz": 1000}).timeseries
    np.testing.assert_array_equal(d.q_link_meas_1.values[:-1], d.q_link_1.values[:-1])
    assert d.q_link_meas_1.values[-1] == d.q_link_1.values[-2]  # t_end: no sample, held


def test_continuous_runs_have_no_measurement_columns_and_empty_table_is_ideal():
    a = simulate(spec_from_dict(spec_dict("dsc", sim={"t_end": 0.2})))
    b = simulate(spec_from_dict(spec_dict("dsc", sim={"t_end": 0.2}, implementation={})))
    assert "q_link_meas_1" not in a.timeseries.columns
    assert a.timeseries.to_numpy().tobytes() == b.timeseries.to_numpy().tobytes()


# measured on main 00231b3 (before this feature): the sha256 of the core columns and the
# ITAE's bits, reproduced on an AMD EPYC. The bits hold on a machine of the same kind;
# across CPUs they need not (a clean CI run on an Intel Xeon gave ITAE 1e-7 and 1e-11
# relative away: code compiled for the host CPU and its math library differ in last bits,
# and the step-size controller amplifies them), so the ITAE is checked to 1e-5 relative
# everywhere and the bytes only where the ITAE's bits match (the same arithmetic). That the
# absent [implementation] is the ideal loop bit for bit in one process: the test above.
GOLDEN = {
    "paper-nominal-proposed": ("b4faeae32abc457ee311efe800ba3f2f", "0x1.52ad43e856b26p-9"),
    "paper-robust-dsc": ("0d1cc0e52c51090b968ed53c451eec0c", "0x1.4901dd1bb61a4p-6"),
}
CORE = ["t", "q_ref_1", "q_link_1", "dq_link_1", "q_motor_1", "dq_motor_1", "tau_1", "e_1"]


@pytest.mark.parametrize("name", sorted(GOLDEN))
def test_absent_implementation_is_bit_identical_to_before(name):
    import hashlib
    from pathlib import Path

    import fjrun
    from fjrun.spec import load_spec

    r = simulate(load_spec(Path(fjrun.__file__).parent / "paper" / f"{name}.toml",
                           ["sim.t_end=1.0"]))
    digest, itae = GOLDEN[name]
    assert r.metrics["itae"] == pytest.approx(float.fromhex(itae), rel=1e-5, abs=0)
    if r.metrics["itae"].hex() == itae:
        got = hashlib.sha256(r.timeseries[CORE].to_numpy().tobytes()).hexdigest()[:32]
        assert got == digest


def test_sampled_loop_independent_of_output_grid_and_solver():
    """The samples, not the output grid, drive the loop: a coarser grid (samples inside
    output intervals), a grid that is not a multiple of the sample period, and rk4
    give the same trajectory at the shared times."""
    imp = {"rate_hz": 1000, "link_counts": 65536, "delay_samples": 1}
    fine = _sampled(0.1, imp).timeseries
    coarse = _sampled(0.1, imp, sim={"dt_out": 1e-2}).timeseries
    odd = _sampled(0.1, imp, sim={"dt_out": 7e-4}).timeseries
    rk = _sampled(0.1, imp, sim={"method": "rk4", "substeps": 4}).timeseries
    for col in ("q_link_1", "tau_1", "q_link_meas_1"):
        np.testing.assert_allclose(coarse[col].values, fine[col].values[::10], rtol=0,
                                   atol=1e-9 if col != "tau_1" else 1e-5)
        np.testing.assert_allclose(rk[col].values, fine[col].values, rtol=0,
                                   atol=1e-7 if col != "tau_1" else 1e-3)
    # at t = 7 ms (output 10 of the odd grid, sample 7) the held values are sample 7's
    assert odd.t.values[10] == pytest.approx(7e-3)
    assert odd.tau_1.values[10] == pytest.approx(fine.tau_1.values[7], abs=1e-5)
    assert odd.tau_1.values[11] == pytest.approx(fine.tau_1.values[7], abs=1e-5)  # 7.7 ms


def test_exact_discretisation_filters_the_held_torque():
    """'exact': between samples the proposed scheme's torque filter sees its own held
    torque u_k, so tau_f(t) = u_k + (tau_f(t_k) - u_k) exp(-(t - t_k) / tau_filter)."""
    spec = spec_from_dict(spec_dict(
        "proposed", implementation={"rate_hz": 1000, "discretization": "exact"},
        sim={"t_end": 0.05, "dt_out": 1e-4, "rtol": 1e-10, "atol": 1e-12}))
    ts = simulate(spec).timeseries
    tf = ts["proposed.tau_f_1"].values
    u = ts["tau_1"].values  # no delay, rate limit or saturation: applied = own torque
    for k in (10, 30, 45):  # samples at 10, 30, 45 ms: output rows 10 k
        j = 10 * k
        s = (ts.t.values[j:j + 10] - ts.t.values[j]) / 1e-3
        want = u[j] + (tf[j] - u[j]) * np.exp(-s)
        np.testing.assert_allclose(tf[j:j + 10], want, rtol=0, atol=1e-6 * abs(tf[j] - u[j]) + 1e-9)
        assert np.all(u[j:j + 10] == u[j])


# run ids of the four paper experiments under fjrun 0.1.0, before the implementation fields
PAPER_IDS = {
    "paper-nominal-dsc": "c02bcd0c6bd0b495",
    "paper-nominal-proposed": "6dee197709465fde",
    "paper-robust-dsc": "93b3537ed62874e5",
    "paper-robust-proposed": "1955c245b10d38ec",
}


@pytest.mark.parametrize("name", sorted(PAPER_IDS))
def test_run_ids_unchanged_by_the_new_fields_at_their_defaults(name, monkeypatch):
    """The hashed payload of the paper files at every later field's default is the one
    of fjrun 0.1 (its ids under the version then; a new version is a new id anyway)."""
    from pathlib import Path

    import fjrun
    import fjrun.spec
    from fjrun.spec import load_spec, run_id

    monkeypatch.setattr(fjrun.spec, "__version__", "0.1.0")

    path = Path(fjrun.__file__).parent / "paper" / f"{name}.toml"
    spec = load_spec(path)
    assert run_id(spec) == PAPER_IDS[name]
    # the same defaults written out: the same id; any other value: another id
    same = load_spec(path, ["plant.B=0.0", "plant.fc=0.0", "plant.v_eps=0.01",
                            "reference.smooth_start=0", f"metrics.error_bound={math.pi!r}"])
    assert run_id(same) == PAPER_IDS[name]
    for over in ("plant.B=0.1", "plant.fc=0.1", "plant.v_eps=0.02", "reference.smooth_start=1",
                 "metrics.error_bound=1.0", "implementation.rate_hz=1000"):
        assert run_id(load_spec(path, [over, "sim.method='dopri5'"])) != run_id(
            load_spec(path, ["sim.method='dopri5'"])), over


def test_sample_instants_snap_to_output_times():
    """1 kHz on a 1 ms grid: every sample instant is an output time exactly (no step of
    one rounding error); on a 0.7 ms grid only the shared instants are moved."""
    from fjrun.build import build
    from fjrun.simulation import output_grid, sample_instants

    spec = spec_from_dict(spec_dict("dsc", sim={"t_end": 1.0, "dt_out": 1e-3},
                                    implementation={"rate_hz": 1000}))
    T = output_grid(1.0, 1e-3)
    TS = sample_instants(build(spec), T)
    assert TS.size == 999 and np.all(np.isin(TS, T))
    spec = spec_from_dict(spec_dict("dsc", sim={"t_end": 0.1, "dt_out": 7e-4},
                                    implementation={"rate_hz": 1000}))
    T = output_grid(0.1, 7e-4)
    TS = sample_instants(build(spec), T)
    assert TS.size == 99
    np.testing.assert_allclose(TS, np.arange(1, 100) / 1000.0, rtol=0, atol=1e-15)
    assert np.isin(TS[6], T)  # 7 ms, output 10
    ideal = spec_from_dict(spec_dict("dsc", sim={"t_end": 0.1}))
    assert sample_instants(build(ideal), output_grid(0.1, 1e-3)).size == 0


def test_sampled_blocks_are_selected_by_the_implementation_table():
    from fjrun.build import build

    ideal = build(spec_from_dict(spec_dict("proposed", sim={"t_end": 0.1})))
    smp = build(spec_from_dict(spec_dict("proposed", sim={"t_end": 0.1},
                                         implementation={"rate_hz": 500})))
    assert (ideal.blocks["sensor"].kind, ideal.blocks["actuator"].kind) == ("ideal", "direct")
    assert (smp.blocks["sensor"].kind, smp.blocks["actuator"].kind) == ("sampled", "held")
    assert not any(s.startswith("hold.") for s in ideal.state_names)
    assert smp.state_names[-1] == "hold.t_k"
    assert "hold.q_link_meas_1" in smp.state_names
    # the ideal loop's initial controller states are the sampled loop's
    k = len(ideal.state_names)
    np.testing.assert_array_equal(smp.x0[:k], ideal.x0)
