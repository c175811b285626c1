"""fjrun tune: bad input refused, seeding, failed trials, constraints, plant sets,
Pareto fronts, the store, and a study killed with kill -9 then resumed."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import EXPERIMENTS

from fjrun.cli import main

SPEC = EXPERIMENTS / "paper-robust-dsc.toml"
SHORT = ["--set", "sim.t_end=0.3"]
GAINS = ["--param", "controller.eta1=log:0.5..50", "--param", "controller.eta2=log:4.5..450"]


def cli(args, capsys):
    with pytest.raises(SystemExit) as exc:
        main([str(a) for a in args])
    out = capsys.readouterr()
    return exc.value.code, out.out, out.err


def tune(store, *extra, capsys, trials=6):
    return cli(["tune", SPEC, *GAINS, *SHORT, "--store", store, "--trials", trials, *extra],
               capsys)


def study_of(store):
    from fjrun.store import Store
    from fjrun.tune import load_study

    st = Store(store)
    (path,) = (st.root / "studies").glob("*.journal")
    return load_study(st, path.stem)


@pytest.mark.parametrize("args, words", [
    (["--param", "controller.etaa=1..2"], "no such field"),
    (["--param", "controller.eta1=10..1"], "empty range"),
    (["--param", "controller.eta1=5..5"], "empty range"),
    (["--param", "controller.eta1=log:0..10"], "log range must lie above 0"),
    (["--param", "controller.eta1=log:-1..10"], "log range must lie above 0"),
    (["--param", "controller.eta1=-5..5"], "greater than 0"),
    (["--param", "controller.eta1=int:1.5..4"], "integer ends"),
    (["--param", "controller.eta1=fast"], "expected a..b"),
    (["--param", "controller.eta1"], "expected PATH=RANGE"),
    (["--param", "controller=1..2"], "is a table"),
    (["--param", "controller.eta1=1..2", "--param", "controller.eta1=3..4"], "named twice"),
    (["--param", "controller.eta1=1..2", "--constraint", "peak_torq <= 200"],
     "unknown metric 'peak_torq'"),
    (["--param", "controller.eta1=1..2", "--constraint", "peak_torque = 200"], "expected"),
    (["--param", "controller.eta1=1..2", "--objective", "itea"], "unknown metric"),
    (["--param", "controller.eta1=1..2", "--objective", "itae*2"], "expected metric"),
    (["--param", "controller.eta1=1..2", "--sampler", "bayes"], "not one of"),
    (["--param", "controller.eta1=1..2", "--aggregate", "median"], "not one of"),
    (["--param", "controller.eta1=1..2", "--trials", "0"], "--trials"),
    (["--param", "controller.eta1=1..2", "--plants", SPEC], "no [sweep.random]"),
    (["--param", "plant.actual.m=1..2", "--plants",
      EXPERIMENTS / "robust-montecarlo.toml:3"], "both drawn and tuned"),
])
def test_bad_input_one_line_exit_2_nothing_written(tmp_path, capsys, args, words):
    store = tmp_path / "store"
    code, out, err = cli(["tune", SPEC, *args, "--store", store], capsys)
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith("error: ") and "Traceback" not in err
    assert words in err
    assert not store.exists()


def test_same_seed_same_study_and_runs_are_stored(tmp_path, capsys):
    runs = []
    for name in ("a", "b"):
        code, out, err = tune(tmp_path / name, "--json", capsys=capsys)
        assert code == 0, err
        rep = json.loads(out)
        assert rep["counts"]["finished"] == 6 and rep["new_trials"] == 6
        runs.append([(t["params"], t["values"]) for t in rep["trials"]])
    assert runs[0] == runs[1]  # bit for bit: floats compared exactly
    code, out, _ = tune(tmp_path / "c", "--json", "--seed", "1", capsys=capsys)
    assert [t["params"] for t in json.loads(out)["trials"]] != [p for p, _ in runs[0]]
    # every trial's run is an ordinary stored run in the catalog, under the study's name
    from fjrun.store import Store

    st = Store(tmp_path / "a")
    cat = st.catalog()
    study = study_of(tmp_path / "a")
    mine = cat[cat["sweep"] == study.study_name]
    rids = {r for t in study.trials for r in t.user_attrs["run_ids"]}
    assert rids <= set(mine["run_id"]) and len(rids) == 6
    for t in study.trials:
        if t.values:
            (rid,) = t.user_attrs["run_ids"]
            assert st.read_meta(rid)["metrics"]["itae"] == t.values[0]


def test_rerun_resumes_and_extends(tmp_path, capsys):
    store = tmp_path / "s"
    assert tune(store, capsys=capsys, trials=4)[0] == 0
    code, out, _ = tune(store, "--json", capsys=capsys, trials=4)
    assert json.loads(out)["new_trials"] == 0
    code, out, _ = tune(store, "--json", capsys=capsys, trials=7)
    rep = json.loads(out)
    assert rep["new_trials"] == 3 and rep["counts"]["finished"] == 7


def test_diverged_runs_are_failed_trials(tmp_path, capsys):
    code, out, err = tune(tmp_path / "s", "--set", "metrics.error_bound=1e-9", capsys=capsys,
                          trials=3)
    assert code == 1 and "no feasible complete trial" in err
    study = study_of(tmp_path / "s")
    assert [t.state.name for t in study.trials] == ["FAIL"] * 3
    assert all("diverged" in t.user_attrs["reason"] for t in study.trials)


def test_constraint_best_is_feasible(tmp_path, capsys):
    code, out, err = tune(tmp_path / "s", "--constraint", "peak_torque <= 150", "--json",
                          capsys=capsys, trials=8)
    rep = json.loads(out)
    study = study_of(tmp_path / "s")
    from fjrun.store import Store

    st = Store(tmp_path / "s")
    for t in study.trials:
        if t.values:
            (rid,) = t.user_attrs["run_ids"]
            peak = st.read_meta(rid)["metrics"]["peak_torque"]
            assert t.user_attrs["constraints"] == [pytest.approx(peak - 150, abs=0)]
    feasible = [t for t in study.trials if t.values and t.user_attrs["constraints"][0] <= 0]
    if feasible:
        best = min(feasible, key=lambda t: t.values[0])
        assert rep["best"][0]["trial"] == best.number
    else:
        assert code == 1 and rep["best"] == []


@pytest.mark.parametrize("how", ["mean", "p90", "worst"])
def test_plant_set_aggregates(tmp_path, capsys, how):
    store = tmp_path / "s"
    code, out, err = tune(store, "--plants", f"{EXPERIMENTS / 'robust-montecarlo.toml'}:3",
                          "--aggregate", how, "--json", capsys=capsys, trials=2)
    assert code == 0, err
    from fjrun.store import Store

    st = Store(store)
    study = study_of(store)
    for t in study.trials:
        if not t.values:
            continue
        rids = t.user_attrs["run_ids"]
        assert len(set(rids)) == 3
        itae = [st.read_meta(r)["metrics"]["itae"] for r in rids]
        want = {"mean": np.mean(itae), "p90": np.percentile(itae, 90), "worst": max(itae)}[how]
        assert t.values[0] == pytest.approx(want, rel=1e-12)
        # the drawn plants are the Monte Carlo file's first draws, on this trial's gains
        m = [st.read_meta(r)["spec"]["plant"]["actual"]["m"] for r in rids]
        assert all(abs(x / 2.2 - 1) <= 0.2 for x in m) and len(set(m)) == 3


def test_pareto_front_and_figures(tmp_path, capsys):
    store = tmp_path / "s"
    code, out, err = tune(store, "--objective", "itae", "--objective",
                          "control_effort", "--figures", tmp_path / "f", "--json",
                          capsys=capsys, trials=8)
    assert code == 0, err
    rep = json.loads(out)
    assert rep["definition"]["sampler"] == "nsga2"
    vals = [t["values"] for t in rep["trials"] if t["values"]]
    front = [b["values"] for b in rep["best"]]
    for f in front:  # nobody dominates a front member
        assert not any(all(a <= b for a, b in zip(v, f, strict=True)) and v != f for v in vals)
    for v in vals:  # every trial off the front is dominated by a member
        if v not in front:
            assert any(all(a <= b for a, b in zip(f, v, strict=True)) for f in front)
    assert any(p.endswith("-pareto.png") for p in rep["figures"])
    assert all(os.path.getsize(p) > 1000 for p in rep["figures"])


def test_weighted_objective(tmp_path, capsys):
    code, out, err = tune(tmp_path / "s", "--objective", "itae + 1e-3*peak_torque", "--json",
                          capsys=capsys, trials=3)
    from fjrun.store import Store

    st = Store(tmp_path / "s")
    for t in study_of(tmp_path / "s").trials:
        if t.values:
            m = st.read_meta(t.user_attrs["run_ids"][0])["metrics"]
            assert t.values[0] == pytest.approx(m["itae"] + 1e-3 * m["peak_torque"], rel=1e-12)


def test_cmaes_and_int_and_choice(tmp_path, capsys):
    code, out, err = cli(["tune", SPEC, *SHORT, "--store", tmp_path / "a", "--trials", 4,
                          "--param", "controller.eta1=log:1..20", "--param",
                          "controller.eta2=int:10..100", "--sampler", "cmaes", "--json"],
                         capsys)
    assert code == 0, err
    assert all(isinstance(t["params"]["controller.eta2"], int)
               for t in json.loads(out)["trials"])
    code, out, err = cli(["tune", SPEC, *SHORT, "--store", tmp_path / "b", "--trials", 3,
                          "--param", "controller.filter_init=choice:input,zero", "--json"],
                         capsys)
    assert code == 0, err
    assert {t["params"]["controller.filter_init"] for t in json.loads(out)["trials"]} <= {
        "input", "zero"}


def test_local_pool(tmp_path, capsys):
    code, out, err = tune(tmp_path / "s", "--workers", "2", "--json", capsys=capsys, trials=5)
    assert code == 0, err
    rep = json.loads(out)
    assert rep["counts"]["finished"] == 5 and rep["backend"] == "2 local process(es)"


def test_kill_9_then_resume_loses_no_trial_and_counts_none_twice(tmp_path):
    """A driver killed with SIGKILL mid-study, then the same command: the budget is
    met exactly; an interrupted trial is not counted, its values are run once more."""
    store = tmp_path / "s"
    budget = 40
    args = [sys.executable, "-m", "fjrun", "tune", str(SPEC), *GAINS, *SHORT, "--store",
            str(store), "--trials", str(budget), "--json"]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    journal = None
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline:  # kill once a few trials are told
            found = list((store / "studies").glob("*.journal")) if store.exists() else []
            if found and found[0].read_text().count('"state":1') >= 8:
                journal = found[0]
                break
            time.sleep(0.02)
        assert journal is not None and proc.poll() is None, "the study never got going"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    from fjrun.tune import counted

    before = study_of(store).trials
    done_before = {t.number for t in before if counted(t)}
    assert len(done_before) < budget
    res = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    rep = json.loads(res.stdout)
    trials = study_of(store).trials
    assert sum(counted(t) for t in trials) == budget == rep["counts"]["finished"]
    # finished trials are kept as they were (none run again)
    after = {t.number: t for t in trials}
    for t in before:
        if counted(t):
            assert after[t.number].state == t.state and after[t.number].values == t.values
    # an interrupted trial: failed, not counted, and its complete values queued once
    interrupted = [t for t in trials if t.user_attrs.get("interrupted")]
    retries = [t.user_attrs["retry_of"] for t in trials if "retry_of" in t.user_attrs]
    assert len(retries) == len(set(retries))
    for t in interrupted:
        assert not counted(t)
        if t.user_attrs.get("complete_params"):
            (r,) = [x for x in trials if x.user_attrs.get("retry_of") == t.number]
            assert r.params == t.params and counted(r)
    assert not any(t.state.name in ("RUNNING", "WAITING") for t in trials)


# ------------------------------------------------------------------- stress

BOX = ["--box", "plant.actual.m=-20%..+20%", "--box", "disturbance.link.0.amplitude=0..80"]


@pytest.mark.parametrize("args, words", [
    (["--box", "plant.actual.mm=-20%..+20%"], "no such field"),
    (["--box", "plant.actual.m=20%..-20%"], "empty range"),
    (["--box", "plant.actual.m=log:-1..3"], "log range must lie above 0"),
    (["--box", "controller.filter_init=choice:input,zero"], "float range"),
    ([], "give at least one"),
    (BOX + ["--metric", "itea"], "unknown metric"),
    (BOX + ["--method", "pso"], "not one of"),
    (["--box-from", SPEC], "no [sweep.random]"),
])
def test_stress_bad_input(tmp_path, capsys, args, words):
    store = tmp_path / "store"
    code, out, err = cli(["stress", SPEC, *args, "--store", store], capsys)
    assert code == 2, err
    assert err.count("\n") == 1 and words in err
    assert not store.exists()


@pytest.mark.parametrize("method", ["cmaes", "de"])
def test_stress_worst_is_stored_and_beside_the_p95(tmp_path, capsys, method):
    store = tmp_path / "s"
    code, out, err = cli(["stress", SPEC, *SHORT, *BOX, "--method", method, "--budget", 20,
                          "--mc", 15, "--store", store, "--json"], capsys)
    assert code == 0, err
    rep = json.loads(out)
    from fjrun.store import Store

    st = Store(store)
    w = rep["worst"]
    meta = st.read_meta(w["run_id"])
    assert meta["metrics"]["itae"] == w["value"]
    assert meta.get("timeseries", "full") == "full"  # kept in full, for figures
    assert meta["spec"]["plant"]["actual"]["m"] == pytest.approx(w["values"]["plant.actual.m"])
    assert 0.8 * 2.2 - 1e-12 <= w["values"]["plant.actual.m"] <= 1.2 * 2.2 + 1e-12
    cat = st.catalog()
    mine = cat[cat["sweep"] == rep["name"]]
    assert len(mine) >= 15 and (mine["label"] == f"{rep['name']} worst").sum() == 1
    mc = mine[mine["label"].str.contains(" mc#")]
    assert rep["monte_carlo"]["p95"] == pytest.approx(np.percentile(mc["itae"], 95))
    assert w["worse_than_p95"] == (w["value"] > rep["monte_carlo"]["p95"])
    assert rep["searched"] >= 15  # DE: whole generations


def test_stress_box_from_file_reuses_its_draws(tmp_path, capsys):
    """--box-from with the file's seed: the Monte Carlo reference is the file's own draws."""
    mcfile = EXPERIMENTS / "robust-montecarlo.toml"
    code, out, err = cli(["stress", SPEC, *SHORT, "--box-from", mcfile, "--budget", 4, "--mc",
                          3, "--store", tmp_path / "s", "--json"], capsys)
    assert code == 0, err
    from fjrun.search import base_mapping, parse_plants
    from fjrun.spec import resolved_dict
    from fjrun.store import Store

    raw, spec = base_mapping(SPEC, SHORT[1:])
    plants = parse_plants(f"{mcfile}:3")
    want = [plants.values(resolved_dict(spec), s) for s in range(3)]
    cat = Store(tmp_path / "s").catalog()
    mc = cat[cat["label"].fillna("").str.contains(" mc#")].sort_values("label")
    got = [json.loads(p) for p in mc["point"]]
    for g, w in zip(got, want, strict=True):
        for k, v in w.items():
            assert g[k] == pytest.approx(v, rel=1e-12)


# ------------------------------------------------------------ compare --tune


def test_compare_tune_same_budget_and_rule(tmp_path, capsys):
    code, out, err = cli(["compare", "pd", "dsc", "--scenario", "robust", "--tune", 4,
                          "--set", "sim.t_end=0.3", "--store", tmp_path / "s", "--json"],
                         capsys)
    rows = json.loads(out)["rows"]
    assert {(r["controller"], r["version"]) for r in rows} == {
        ("pd", "untuned"), ("pd", "tuned"), ("dsc", "untuned"), ("dsc", "tuned")}
    from fjrun.store import Store
    from fjrun.tune import counted, load_study

    st = Store(tmp_path / "s")
    for r in rows:
        study = load_study(st, r["study"])
        assert sum(counted(t) for t in study.trials) == 4  # the same budget for each
        d = study.user_attrs["definition"]
        kind = r["controller"]
        assert len(d["params"]) == {"pd": 2, "dsc": 4}[kind]
        assert all("=log:" in p for p in d["params"])
        if r["version"] == "tuned" and r["status"] == "ok":
            assert r["objective"] == r["study_value"]  # the tuned run is the best trial's
    code, out, err = cli(["compare", "open-loop", "--tune", 3, "--store", tmp_path / "t"],
                         capsys)
    assert code == 2 and "no gains known" in err and not (tmp_path / "t").exists()
