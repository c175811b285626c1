"""What a first-time user meets: CLI output, exit codes, names and files that say
what they are. Each test runs the command as the user would (short horizons)."""

import json
import re
import subprocess
from pathlib import Path

import pytest

from fjrun.cli import main

ROOT = Path(__file__).resolve().parents[1]
EXPERIMENTS = ROOT / "experiments"
SHORT = ["--set", "sim.t_end=0.3"]


def cli(capsys, *args):
    with pytest.raises(SystemExit) as exc:
        main([str(a) for a in args])
    out, err = capsys.readouterr()
    return exc.value.code, out, err


# ------------------------------------------------------------ compare: stored status
def test_compare_shows_a_diverged_run_and_exits_1(capsys, tmp_path):
    """A run whose error left metrics.error_bound is 'diverged' in the table, in --json
    and in the exit code, as `fjrun simulate` and `fjrun report` say."""
    store = tmp_path / "st"
    args = ["compare", "dsc", "pd", "--scenario", "nominal", "--store", store, *SHORT,
            "--set", "metrics.error_bound=0.05"]
    code, out, err = cli(capsys, *args, "--json")
    assert code == 1
    rows = {r["controller"]: r for r in json.loads(out)["runs"]}
    assert rows["pd"]["status"] == "diverged"  # pd's error reaches 0.25 rad in 0.3 s
    assert "metrics.error_bound = 0.05 rad" in rows["pd"]["reason"]
    assert rows["pd"]["run_id"] and rows["pd"]["metrics"]["itae"] > 0  # stored, kept
    code, out, err = cli(capsys, *args)
    assert code == 1
    line = next(x for x in out.splitlines() if re.match(r"\s*nominal\s+pd\s", x))
    assert " diverged " in line and " ok " not in line
    assert "nominal pd: diverged: max |e| =" in out
    # reused from the store: the same status; without the bound's override all is well
    for _ in range(2):  # run, then reused from the store
        code, out, _ = cli(capsys, *args[:-2], "--json")
        assert code == 0
        assert {r["status"] for r in json.loads(out)["runs"]} == {"ok"}
    # the stored status is what `fjrun report` shows for the same run
    code, rep, _ = cli(capsys, "report", "--store", store, "--format", "json")
    by_id = {r["run_id"]: r["status"] for r in json.loads(rep)["runs"]}
    assert by_id[rows["pd"]["run_id"]] == "diverged"


def test_paper_compare_exits_1_on_a_diverged_run(capsys, tmp_path):
    code, out, err = cli(capsys, "compare", "proposed-vs-dsc", "--scenario", "nominal",
                         "--store", tmp_path / "st", *SHORT, "--set", "metrics.error_bound=1e-6")
    assert code == 1
    assert re.search(r"nominal\s+dsc\s+\S+\s+diverged", out)
    assert "error: run paper-nominal-dsc diverged: max |e| =" in err
    # again, from the store: still diverged, still exit 1; the runs within the bound: 0
    code, out, err = cli(capsys, "compare", "proposed-vs-dsc", "--scenario", "nominal",
                         "--store", tmp_path / "st", *SHORT, "--set", "metrics.error_bound=1e-6")
    assert code == 1 and "diverged" in err
    code, out, err = cli(capsys, "compare", "proposed-vs-dsc", "--scenario", "nominal",
                         "--store", tmp_path / "st", *SHORT)
    assert code == 0 and "error" not in err
    code, out, err = cli(capsys, "compare", "proposed-vs-dsc", "--scenario", "nominal",
                         "--store", tmp_path / "st", *SHORT)
    assert code == 0 and "cached" in out  # reused, and not taken for a failure


# -------------------------------------------------- compare: the paper table's layout
def test_dsc_ratio_sits_beside_the_itae_and_says_what_it_divides(capsys, tmp_path):
    code, out, _ = cli(capsys, "compare", "proposed-vs-dsc", "--scenario", "nominal",
                       "--store", tmp_path / "st", *SHORT, "--format", "csv")
    assert code == 0
    header = out.splitlines()[0].split(",")
    assert header.index("itae_ratio_dsc_over_this") < header.index("max_abs_error")
    assert header.index("itae_ratio_dsc_over_this") > header.index("itae")
    code, out, _ = cli(capsys, "compare", "proposed-vs-dsc", "--scenario", "nominal",
                       "--store", tmp_path / "st", *SHORT)
    head = next(x for x in out.splitlines() if "scenario" in x and "ctrl" in x)
    assert "ITAE DSC/this" in head
    assert head.index("ITAE DSC/this") < head.index("max|e|")


def test_paper_values_are_claimed_only_where_there_are_some():
    from fjrun.tables import compare_title

    paper_rows = [{"paper": {"itae": 0.0093}, "overrides": []}, {"paper": {}, "overrides": []}]
    assert "paper values beside" in compare_title(paper_rows, "paper")
    panda_rows = [{"paper": {}, "overrides": []}] * 2
    title = compare_title(panda_rows, "panda")
    assert "paper values beside" not in title and title.startswith("panda")
    two = compare_title([{"paper": {}, "overrides": ["sim.t_end=1"]}], "two-link")
    assert "paper values" not in two and "sim.t_end=1" in two


def test_two_link_paper_compare_has_no_paper_columns(capsys, tmp_path):
    code, out, _ = cli(capsys, "compare", "proposed-vs-dsc", "--benchmark", "two-link",
                       "--scenario", "nominal", "--store", tmp_path / "st", *SHORT,
                       "--format", "csv")
    assert code == 0
    assert not [c for c in out.splitlines()[0].split(",") if c.startswith("paper")]


# -------------------------------------------------------- names of overridden runs
def test_a_run_whose_overrides_change_the_controller_is_named_after_it(capsys, tmp_path):
    from fjrun.spec import load_spec

    path = EXPERIMENTS / "paper-robust-dsc.toml"
    assert load_spec(path, ['controller={kind="pd"}']).name == "paper-robust-pd"
    assert load_spec(path, ["controller.eta1=5"]).name == "paper-robust-dsc"  # a value only
    assert load_spec(path, ['controller={kind="pd"}', 'name="mine"']).name == "mine"
    two = load_spec(path, ['plant={kind="planar", m=[1.0, 1.0], l=[0.3, 0.3], '
                           'lc=[0.15, 0.15], I=[0.01, 0.01], k=[10.0, 10.0], J=[0.1, 0.1]}',
                           "disturbance={}", "reference.terms=[]"])
    assert two.name == "paper-robust-dsc-planar"
    code, out, _ = cli(capsys, "simulate", path, "--set", 'controller={kind="pd"}', *SHORT,
                       "--store", tmp_path / "st", "--json")
    assert code == 0
    assert json.loads(out)["runs"][0]["name"] == "paper-robust-pd"


def test_figures_of_an_overridden_run_say_what_was_overridden(capsys, tmp_path):
    store = tmp_path / "st"
    path = EXPERIMENTS / "paper-nominal-dsc.toml"
    assert cli(capsys, "simulate", path, *SHORT, "--store", store)[0] == 0
    assert cli(capsys, "simulate", path, *SHORT, "--set", "controller.eta1=5",
               "--store", store)[0] == 0
    from fjrun.figures import _labels, _others_suffix, _pick_runs
    from fjrun.store import Store

    cat = Store(store).catalog()
    rows = _pick_runs(cat[cat["overrides"].astype(str).str.contains("eta1")])
    assert _others_suffix(rows) == "set-sim.t_end_0.3_controller.eta1_5"
    assert "--set sim.t_end=0.3 controller.eta1=5" in _labels(rows)[0]["label"]
    # the figures as `fjrun report` writes them: the run without --set eta1 is not the
    # paper's (t_end), so both are 'other' runs, told apart by their legends
    code, _, _ = cli(capsys, "report", "--store", store, "--figures", tmp_path / "f",
                     "--figure-width", "3.5", "--dpi", "40")
    assert code == 0
    names = sorted(p.name for p in (tmp_path / "f").iterdir())
    assert "tracking_error_nominal.png" in names


def test_a_lone_overridden_run_lists_its_overrides_in_the_legend():
    from fjrun.figures import _labels

    row = {"controller": "dsc", "reading": "full-state", "name": "paper-robust-dsc",
           "overrides": json.dumps(["controller.eta1=5"])}
    (style,) = _labels([row])
    assert style["label"].endswith("(--set controller.eta1=5)")
    (plain,) = _labels([{**row, "overrides": "[]"}])
    assert "--set" not in plain["label"]


# ---------------------------------------------------------------- sweep: a table
SWEEP = """
name = "tiny"
[controller]
kind = "dsc"
[sim]
t_end = 0.3
dt_out = 0.01
[sweep.grid]
"controller.eta1" = [4.0, 6.0]
"""


def test_sweep_prints_a_table_of_its_points(capsys, tmp_path):
    spec = tmp_path / "tiny.toml"
    spec.write_text(SWEEP)
    code, out, _ = cli(capsys, "sweep", spec, "--store", tmp_path / "st", "--workers", "1")
    assert code == 0
    assert "sweep tiny: 2 point(s)" in out
    head = next(x for x in out.splitlines() if "point" in x and "eta1" in x)
    for col in ("controller", "status", "eta1", "ITAE", "max|e|", "ss|e|", "peak|τ|"):
        assert col in head
    lines = [x.split() for x in out.splitlines() if re.match(r"\s*[01]\s+dsc\s", x)]
    assert [x[3] for x in lines] == ["4", "6"] and all(x[2] == "ok" for x in lines)
    # again: every point already stored, still listed
    code, out, _ = cli(capsys, "sweep", spec, "--store", tmp_path / "st", "--workers", "1")
    assert code == 0 and "nothing to do" in out
    assert len([x for x in out.splitlines() if re.match(r"\s*[01]\s+dsc\s+stored\s", x)]) == 2
    # --json is unchanged: the report object
    code, out, _ = cli(capsys, "sweep", spec, "--store", tmp_path / "st", "--json")
    doc = json.loads(out)
    assert set(doc) == {"runs", "counts", "skipped", "failed", "diverged"}
    assert doc["skipped"] == 2


# ----------------------------------------------------- suggestions that ignore case
@pytest.mark.parametrize(("over", "hint"), [
    ("sim.method=rk45", "sim.method: must be 'dopri5'"),
    ("sim.method=rk45", "(got 'rk45'; did you mean 'RK45'?)"),
    ("sim.method=radau", "did you mean 'Radau'?"),
    ("controller.kind=DSC", "unknown kind 'DSC' (did you mean 'dsc'?)"),
])
def test_suggestions_ignore_case(capsys, over, hint):
    code, _, err = cli(capsys, "validate", EXPERIMENTS / "paper-nominal-dsc.toml", "--set", over)
    assert code == 2 and hint in err


def test_compare_suggests_a_kind_whatever_its_case(capsys, tmp_path):
    code, _, err = cli(capsys, "compare", "PD", "--store", tmp_path / "st")
    assert code == 2 and "did you mean 'pd'?" in err


# ---------------------------------------------------------------- .gitignore
@pytest.mark.parametrize("path", [
    "examples/plugin-controller/build/lib/fjrun_my_pd/__init__.py",
    "examples/plugin-controller/src/fjrun_my_pd.egg-info/PKG-INFO",
    "build/lib/fjrun/cli.py", "dist/fjrun-0.1.0.tar.gz", "some/where/dist/x.whl",
])
def test_build_outputs_are_ignored_anywhere(path):
    if not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    r = subprocess.run(["git", "check-ignore", "--no-index", "-q", path], cwd=ROOT)
    assert r.returncode == 0, f"{path} is not ignored"


def test_sources_are_not_ignored():
    if not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    for path in ("examples/plugin-controller/src/fjrun_my_pd/__init__.py", "fjrun/build.py",
                 "docs/extending.md"):
        r = subprocess.run(["git", "check-ignore", "--no-index", "-q", path], cwd=ROOT)
        assert r.returncode == 1, f"{path} is ignored"


# ------------------------------------------------------------------- extends
def test_extends_resolves_next_to_the_file_and_the_file_wins(tmp_path, monkeypatch):
    from fjrun.spec import load_spec

    (tmp_path / "base").mkdir()
    (tmp_path / "base" / "base.toml").write_text(
        'name = "base"\n[controller]\nkind = "dsc"\neta1 = 7.0\n[sim]\nt_end = 4.0\n'
        'dt_out = 0.01\n')
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "run.toml").write_text(
        'extends = "../base/base.toml"\nname = "mine"\n[sim]\nt_end = 2.0\n')
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)  # relative to the file, not to the working directory
    spec = load_spec(tmp_path / "mine" / "run.toml")
    assert (spec.name, spec.sim.t_end, spec.sim.dt_out) == ("mine", 2.0, 0.01)
    assert spec.controller.eta1 == 7.0  # tables merge key by key
    # another kind replaces the base's table whole (dsc's eta1 means nothing to pd)
    (tmp_path / "mine" / "pd.toml").write_text(
        'extends = "../base/base.toml"\n[controller]\nkind = "pd"\n')
    assert load_spec(tmp_path / "mine" / "pd.toml").controller.kind == "pd"
    packaged = tmp_path / "mine" / "paper.toml"
    packaged.write_text('extends = "fjrun:paper-robust-dsc.toml"\n[controller]\nkind = "pd"\n')
    assert load_spec(packaged).controller.kind == "pd"


def test_the_readme_documents_extends():
    text = " ".join((ROOT / "README.md").read_text().split())
    assert 'extends = "' in text and "relative to the folder of the file" in text
    assert "The extending file wins" in text
