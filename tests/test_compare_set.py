"""``fjrun compare <controllers...> --benchmark B --scenario S``."""

import json

import pytest

from fjrun.cli import main


def cli(capsys, *args):
    with pytest.raises(SystemExit) as exc:
        main(list(args))
    out, err = capsys.readouterr()
    return exc.value.code, out, err


@pytest.mark.parametrize(("args", "message"), [
    (["backsteping"], "unknown kind (did you mean 'backstepping'?)"),
    (["pd", "--benchmark", "moon"], "--benchmark: 'moon' is not one of"),
    (["pd", "--scenario", "windy"], "--scenario: 'windy' is not one of nominal, robust, all"),
    (["pd:kpp=3"], "controller.kpp: unknown key (did you mean 'kp'?)"),
    (["pd", "pd"], "named twice"),
    (["pd:kp=true"], "controller.kp: must be a number"),
    (["proposed-vs-dsc", "--benchmark", "moon"], "--benchmark: 'moon' is not one of paper"),
    (["proposed-vs-dsc", "--benchmark", "panda", "--scenario", "robust"], "has only nominal"),
])
def test_bad_input_is_refused_before_anything_runs(capsys, tmp_path, args, message):
    store = tmp_path / "store"
    code, out, err = cli(capsys, "compare", *args, "--store", str(store))
    assert code == 2
    assert message in err and "Traceback" not in err
    assert not store.exists()


def test_any_set_on_the_paper_benchmark(capsys, tmp_path):
    store = str(tmp_path / "store")
    code, out, _ = cli(capsys, "compare", "dsc", "pd", "backstepping:c1=5", "--scenario",
                       "nominal", "--store", store, "--set", "sim.t_end=1.0", "--json")
    assert code == 0
    doc = json.loads(out)
    assert doc["benchmark"] == "paper"  # (--benchmark single-link is an alias)
    rows = {r["controller"]: r for r in doc["runs"]}
    assert list(rows) == ["dsc", "pd", "backstepping:c1=5"]
    assert rows["pd"]["measures"] == "q_r, dq_r"
    assert rows["dsc"]["measures"] == "q_l, dq_l, q_r, dq_r"
    assert rows["dsc"]["name"] == "paper-nominal-dsc"  # the paper's own file
    assert rows["backstepping:c1=5"]["name"] == "paper-nominal-backstepping-c1=5"
    best = min(r["metrics"]["itae"] for r in rows.values())
    for r in rows.values():
        assert r["itae_ratio_to_best"] == pytest.approx(r["metrics"]["itae"] / best)
    # the same dsc run as the paper preset (reused from the store, not rerun)
    code, out, _ = cli(capsys, "compare", "proposed-vs-dsc", "--scenario", "nominal",
                       "--store", store, "--set", "sim.t_end=1.0", "--json")
    assert code == 0
    paper = {r["controller"]: r for r in json.loads(out)["runs"]}
    assert paper["dsc"]["run_id"] == rows["dsc"]["run_id"]
    # the table form names what each controller measures
    code, out, _ = cli(capsys, "compare", "pd", "dsc", "--scenario", "nominal", "--store",
                       store, "--set", "sim.t_end=1.0", "--format", "markdown")
    assert code == 0
    assert "| nominal | pd | q_r, dq_r | ok |" in out
