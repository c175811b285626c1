"""Specs, the store and the CLI contract."""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import EXPERIMENTS, spec_dict

from fjrun.cli import main
from fjrun.errors import SpecError
from fjrun.spec import load_spec, run_id, spec_from_dict
from fjrun.store import Store


def cli(args, capsys):
    with pytest.raises(SystemExit) as exc:
        main([str(a) for a in args])
    out = capsys.readouterr()
    return exc.value.code, out.out, out.err


def test_typo_key_fails_with_suggestion():
    d = spec_dict("dsc")
    d["controller"]["eta11"] = 3.0
    with pytest.raises(SpecError, match=r"controller\.eta11: unknown key \(did you mean 'eta1'\?\)"):
        spec_from_dict(d)
    with pytest.raises(SpecError, match="plant.mass: unknown key"):
        spec_from_dict(spec_dict("dsc"), ["plant.mass=3"])


def test_set_overrides_apply_before_validation():
    with pytest.raises(SpecError, match="reference.terms is not set"):
        spec_from_dict(spec_dict("proposed"), ["reference.terms.0.amplitude=1"])
    spec = load_spec(EXPERIMENTS / "paper-nominal-proposed.toml", [
        "controller.kp=50", "controller.rbf.nodes=3", "controller.rbf.span=2.5",
        "controller.kd=[12.0]", "controller.rbf.width=4", "reference.terms.0.amplitude=0.5"])
    assert spec.controller.kp == 50 and spec.controller.kd == [12.0]
    assert spec.controller.rbf.nodes == 3 and spec.controller.rbf.span == 2.5
    assert spec.reference.terms[0].amplitude == 0.5
    with pytest.raises(SpecError, match="controller.kpp"):
        spec_from_dict(spec_dict("proposed"), ["controller.kpp=50"])
    with pytest.raises(SpecError, match="expected dotted.path=value"):
        spec_from_dict(spec_dict("proposed"), ["controller.kp"])
    with pytest.raises(SpecError, match="index 3 out of range"):
        load_spec(EXPERIMENTS / "paper-nominal-proposed.toml", ["reference.terms.3.amplitude=1"])


def test_rbf_span_override_changes_centres():
    from fjrun.blocks.controllers.proposed import centres
    from fjrun.build import build

    def nets(problem):
        block = problem.blocks["controller"]
        return centres(problem.params("controller"), block.packed.ints, problem.n)

    a_cl, a_cr = nets(build(spec_from_dict(spec_dict("proposed"))))
    b_cl, _ = nets(build(spec_from_dict(spec_dict("proposed"), ["controller.rbf.span=2.5"])))
    assert np.allclose(np.abs(b_cl).max(axis=0), 2.5)
    assert np.allclose(np.abs(a_cl).max(axis=0), [1.5, 3.0, 10.0])
    assert np.allclose(np.abs(a_cr).max(axis=0), [1.5, 10.0, 200.0, 500.0])


@pytest.mark.parametrize("path", sorted(EXPERIMENTS.glob("*.toml")), ids=lambda p: p.name)
def test_every_experiment_validates_and_runs_short(path, tmp_path):
    spec = load_spec(path, ["sim.t_end=0.3", "metrics.steady_state_from=0.1"])
    from fjrun.simulation import simulate

    if spec.sweep is not None:
        pytest.skip("sweep specs are run by the sweep tests")
    r = simulate(spec)
    assert np.isfinite(r.metrics["itae"]) and len(r.timeseries) == 301


def test_store_round_trip_and_metadata(store_dir):
    from fjrun.simulation import simulate

    spec = spec_from_dict(spec_dict("dsc"), ["sim.t_end=1.0"])
    r = simulate(spec, store_dir)
    st = Store(store_dir)
    assert st.has(r.run_id) and Path(r.path).name == f"{r.run_id}.parquet"
    back = st.read_table(r.run_id)
    pd.testing.assert_frame_equal(back, r.timeseries)
    meta = st.read_meta(r.run_id)
    assert meta["run_id"] == r.run_id and meta["metrics"] == pytest.approx(r.metrics)
    assert meta["spec"]["name"] == spec.name and meta["solver_stats"]["method"] == "dopri5"
    cat = pd.read_parquet(store_dir / "catalog.parquet")  # readable without fjrun
    row = cat.set_index("run_id").loc[r.run_id]
    assert row["status"] == "ok" and row["itae"] == pytest.approx(r.metrics["itae"])
    # a second simulate reuses the stored run
    again = simulate(spec, store_dir)
    assert again.status == "cached" and again.metrics == pytest.approx(r.metrics)
    # metrics recomputed from the Parquet file equal the stored ones
    from fjrun.metrics import compute_metrics

    assert compute_metrics(back, spec.steady_state_from) == pytest.approx(meta["metrics"])


def test_same_spec_identical_data_and_id(tmp_path):
    from fjrun.simulation import simulate

    spec = spec_from_dict(spec_dict("proposed", "robust"), ["sim.t_end=0.5"])
    a, b = simulate(spec, tmp_path / "a"), simulate(spec, tmp_path / "b")
    assert a.run_id == b.run_id == run_id(spec)
    assert Path(a.path).read_bytes() == Path(b.path).read_bytes()
    other = spec_from_dict(spec_dict("proposed", "robust"), ["sim.t_end=0.5", "controller.kp=90"])
    assert run_id(other) != a.run_id


def test_simulate_json_contract(store_dir, capsys):
    code, out, err = cli(["simulate", EXPERIMENTS / "paper-nominal-dsc.toml", "--store",
                          store_dir, "--set", "sim.t_end=1.0", "--json"], capsys)
    assert code == 0, err
    runs = json.loads(out)["runs"]
    assert len(runs) == 1
    run = runs[0]
    assert set(run) >= {"run_id", "name", "scenario", "controller", "status", "path", "metrics"}
    assert run["status"] == "ok" and run["controller"] == "dsc" and run["scenario"] == "nominal"
    table = pd.read_parquet(run["path"])
    from fjrun.metrics import compute_metrics

    assert compute_metrics(table, 0.5)["itae"] == pytest.approx(run["metrics"]["itae"], rel=1e-12)
    code, out, _ = cli(["simulate", EXPERIMENTS / "paper-nominal-dsc.toml", "--store",
                        store_dir, "--set", "sim.t_end=1.0", "--json"], capsys)
    assert json.loads(out)["runs"][0]["status"] == "cached"


def test_bad_input_exit_2_nothing_written(store_dir, capsys):
    code, out, err = cli(["simulate", EXPERIMENTS / "paper-nominal-dsc.toml", "--store",
                          store_dir, "--set", "controler.eta1=3"], capsys)
    assert code == 2 and "controler" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert not store_dir.exists()


def test_failed_run_exit_1_no_parquet(store_dir, capsys):
    code, out, err = cli(["simulate", EXPERIMENTS / "paper-nominal-proposed.toml", "--store",
                          store_dir, "--set", "sim.max_abs_state=5", "--set", "sim.t_end=0.5",
                          "--json"], capsys)
    assert code == 1
    run = json.loads(out)["runs"][0]
    assert run["status"] == "failed" and "max_abs_state" in run["reason"]
    assert list((store_dir / "runs").glob("*")) == []
    cat = Store(store_dir).catalog()
    assert cat.loc[cat.run_id == run["run_id"], "status"].item() == "failed"


def test_compare_numbers_equal_stored(store_dir, capsys):
    code, out, err = cli(["compare", "proposed-vs-dsc", "--store", store_dir, "--set",
                          "sim.t_end=1.0", "--set", "metrics.steady_state_from=0.5", "--json"],
                         capsys)
    assert code == 0, err
    rows = json.loads(out)["runs"]
    assert {(r["scenario"], r["controller"]) for r in rows} == {
        ("nominal", "proposed"), ("nominal", "dsc"), ("robust", "proposed"), ("robust", "dsc")}
    st = Store(store_dir)
    for r in rows:
        assert r["metrics"] == st.read_meta(r["run_id"])["metrics"]
    nominal = {r["controller"]: r for r in rows if r["scenario"] == "nominal"}
    # overridden runs are other experiments: never shown under the paper's values
    assert nominal["proposed"]["paper"] == {} and nominal["proposed"]["overrides"] == [
        "sim.t_end=1.0", "metrics.steady_state_from=0.5"]
    assert nominal["proposed"]["itae_ratio_dsc_over_this"] == pytest.approx(
        nominal["dsc"]["metrics"]["itae"] / nominal["proposed"]["metrics"]["itae"])
