"""``fjrun report``: every format parses, numbers are the stored ones, figures are
valid images, empty stores and bad options behave. Stores are built once per
session from short (1 s) runs of the paper's four experiments."""

from __future__ import annotations

import io
import json
import math
import re
from pathlib import Path

import pandas as pd
import pytest

from fjrun.cli import main
from fjrun.compare import PAPER_VALUES, paper_spec_paths
from fjrun.simulation import simulate
from fjrun.spec import load_spec
from fjrun.store import Store

SHORT = ["sim.t_end=1.0", "metrics.steady_state_from=0.5"]
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
FIVE = ("link_position", "tracking_error", "link_velocity_observer_error",
        "motor_velocity_observer_error", "control_torque")


@pytest.fixture(scope="session")
def paper_store(tmp_path_factory):
    # the paper experiments as packaged (full 10 s runs, well under a second each once
    # compiled): the comparison shows exactly these runs, never an overridden one
    root = tmp_path_factory.mktemp("paperstore")
    store = Store(root)
    for _s, _c, path in paper_spec_paths():
        r = simulate(load_spec(path), store)
        # the provenance `fjrun compare` records (so that no test depends on another
        # having run `compare` into this store first)
        store.annotate(r.run_id, source=f"fjrun.paper:{Path(str(path)).name}", overrides="[]")
    return root


@pytest.fixture(scope="session")
def sweep_store(tmp_path_factory, paper_store):
    """Two 'sweep' points per controller (robust, disturbance amplitude varied),
    marked in the catalog as sweep 'mc-test', beside one ordinary run."""
    root = tmp_path_factory.mktemp("sweepstore")
    store = Store(root)
    paths = {c: p for s, c, p in paper_spec_paths(("robust",))}
    ids = []
    for path in paths.values():
        for amp in (40.0, 60.0):
            r = simulate(load_spec(path, [*SHORT, f"disturbance.link.0.amplitude={amp}"]), store)
            ids.append(r.run_id)
    simulate(load_spec(paths["dsc"]), store)
    cat = store.catalog()
    rows = cat[cat["run_id"].isin(ids)].to_dict("records")
    for r in rows:
        r["sweep"] = "mc-test"
    store.record(rows)
    return root


def run_cli(capsys, *args):
    with pytest.raises(SystemExit) as exc:
        main(list(args))
    out = capsys.readouterr()
    return exc.value.code, out.out, out.err


def stored(root):
    cat = Store(root).catalog()
    return {r["run_id"]: r for r in cat.to_dict("records")}


# ------------------------------------------------------------------ formats
def test_csv_parses_and_numbers_equal_catalog(paper_store, capsys):
    code, out, _ = run_cli(capsys, "report", "--store", str(paper_store), "--format", "csv")
    assert code == 0
    df = pd.read_csv(io.StringIO(out))
    assert len(df) == 4
    assert set(df["name"]) == {f"paper-{s}-{c}" for s in ("nominal", "robust")
                               for c in ("proposed", "dsc")}
    cat = stored(paper_store)
    for _, row in df.iterrows():
        ref = cat[row["run_id"]]
        meta = Store(paper_store).read_meta(row["run_id"])
        for m in ("itae", "iae", "max_abs_error", "max_ss_error", "rms_ss_error",
                  "peak_torque"):
            assert row[m] == ref[m] == meta["metrics"][m]  # exact: full precision
        assert row["reading"] == ref["reading"]


def test_json_parses_with_runs_compare_and_numbers(paper_store, capsys):
    code, out, _ = run_cli(capsys, "report", "--store", str(paper_store), "--format", "json")
    assert code == 0
    doc = json.loads(out)
    assert len(doc["runs"]) == 4
    cat = stored(paper_store)
    for r in doc["runs"]:
        assert r["itae"] == cat[r["run_id"]]["itae"]
        assert r["max_ss_error"] == cat[r["run_id"]]["max_ss_error"]
    comp = {(r["scenario"], r["controller"]): r for r in doc["compare"]}
    assert set(comp) == {(s, c) for s in ("nominal", "robust") for c in ("proposed", "dsc")}
    for (s, c), r in comp.items():
        assert r["itae"] == cat[r["run_id"]]["itae"]
        assert r["paper_itae"] == PAPER_VALUES.get((s, c), {}).get("itae")
    ratio = comp[("nominal", "dsc")]["itae"] / comp[("nominal", "proposed")]["itae"]
    assert comp[("nominal", "proposed")]["itae_ratio_dsc_over_this"] == pytest.approx(ratio)
    assert comp[("nominal", "dsc")]["itae_ratio_dsc_over_this"] is None
    assert "sweep_summary" not in doc


def test_compare_rows_match_fjrun_compare(paper_store, capsys):
    """The report's comparison (from the catalog) equals ``fjrun compare``'s
    (from the reused stored runs) column by column."""
    code, out, _ = run_cli(capsys, "report", "--store", str(paper_store), "--format", "csv",
                           "--table", "compare")
    assert code == 0
    ours = pd.read_csv(io.StringIO(out))
    code, out, _ = run_cli(capsys, "compare", "proposed-vs-dsc", "--store", str(paper_store),
                           "--format", "csv")
    assert code == 0
    theirs = pd.read_csv(io.StringIO(out))
    assert list(ours.columns) == list(theirs.columns)
    pd.testing.assert_frame_equal(ours.drop(columns="status"), theirs.drop(columns="status"))


def test_latex_has_tabulars(paper_store, capsys):
    code, out, _ = run_cli(capsys, "report", "--store", str(paper_store), "--format", "latex")
    assert code == 0
    assert out.count(r"\begin{tabular}") == 2  # runs and comparison
    assert out.count(r"\end{tabular}") == 2
    # booktabs rules, readable headers with units, no run id column
    assert out.count(r"\toprule") == 2 and out.count(r"\bottomrule") == 2
    assert r"\hline" not in out and r"max\_ss\_error" not in out
    assert r"max ss $|e|$ [rad]" in out and r"ITAE [rad\,s$^2$]" in out
    assert not re.search(r"[0-9a-f]{16}", out)
    body = [ln for ln in out.splitlines() if re.match(r"^paper-", ln)]
    assert len(body) == 4
    assert all(ln.endswith(r"\\") and ln.count("&") == body[0].count("&") for ln in body)


def test_markdown_header_and_rounded_numbers(paper_store, capsys):
    code, out, _ = run_cli(capsys, "report", "--store", str(paper_store), "--format",
                           "markdown", "--metrics", "itae,max_ss_error")
    assert code == 0
    lines = out.splitlines()
    header = "| run_id | name | scenario | controller | reading | status | itae | max_ss_error |"
    assert header in lines
    cat = stored(paper_store)
    rows = [ln for ln in lines if ln.startswith("| ") and re.match(r"^\| [0-9a-f]{16} ", ln)]
    assert len(rows) == 4
    for ln in rows:
        cells = [c.strip() for c in ln.strip("|").split("|")]
        ref = cat[cells[0]]
        assert float(cells[6]) == pytest.approx(ref["itae"], rel=1e-3)  # 4 significant digits
        assert float(cells[7]) == pytest.approx(ref["max_ss_error"], rel=1e-3)
    assert "### Jia (2023)" in out


def test_rich_table(paper_store, capsys):
    code, out, _ = run_cli(capsys, "report", "--store", str(paper_store))
    assert code == 0
    assert "ITAE" in out and "surrogate" in out


def test_filters_repeat_and_patterns(paper_store, capsys):
    code, out, _ = run_cli(capsys, "report", "--store", str(paper_store), "--format", "csv",
                           "--scenario", "robust", "--controller", "dsc",
                           "--controller", "proposed")
    assert code == 0
    df = pd.read_csv(io.StringIO(out))
    assert sorted(df["name"]) == ["paper-robust-dsc", "paper-robust-proposed"]
    code, out, _ = run_cli(capsys, "report", "--store", str(paper_store), "--format", "json",
                           "--name", "paper-*-dsc")
    doc = json.loads(out)
    assert {r["name"] for r in doc["runs"]} == {"paper-nominal-dsc", "paper-robust-dsc"}
    code, out, _ = run_cli(capsys, "report", "--store", str(paper_store), "--name", "nothing")
    assert code == 0 and "no runs match" in out


# ------------------------------------------------------------- bad input
@pytest.mark.parametrize("args, option", [
    (["--metrics", "itae,bogus"], "--metrics"),
    (["--format", "xml"], "--format"),
    (["--figure-format", "gif", "--figures", "x"], "--figure-format"),
    (["--table", "nope"], "--table"),
])
def test_bad_options_exit_2(paper_store, capsys, args, option):
    code, out, err = run_cli(capsys, "report", "--store", str(paper_store), *args)
    assert code == 2
    assert err.count("\n") == 1 and err.startswith(f"error: {option}:")
    if option == "--metrics":
        assert "'bogus'" in err and "max_ss_error" in err
    assert out == ""


def test_empty_store(tmp_path, capsys):
    empty = tmp_path / "empty"
    code, out, _ = run_cli(capsys, "report", "--store", str(empty))
    assert code == 0
    assert out.strip() == f"store {empty} is empty: no runs"
    Store(empty)  # an existing folder without a catalog
    code, out, _ = run_cli(capsys, "report", "--store", str(empty), "--format", "json")
    assert code == 0 and "is empty: no runs" in out


def test_report_never_simulates(paper_store, capsys, monkeypatch):
    import fjrun.simulation

    def boom(*a, **k):
        raise AssertionError("report must not simulate")

    monkeypatch.setattr(fjrun.simulation, "simulate", boom)
    monkeypatch.setattr(fjrun.simulation, "_integrate", boom)
    code, _, _ = run_cli(capsys, "report", "--store", str(paper_store), "--format", "json")
    assert code == 0


# ------------------------------------------------------------------ figures
def test_figures_png(paper_store, tmp_path, capsys):
    import matplotlib.image

    out_dir = tmp_path / "figs"
    code, out, err = run_cli(capsys, "report", "--store", str(paper_store), "--format", "csv",
                             "--figures", str(out_dir))
    assert code == 0
    pd.read_csv(io.StringIO(out))  # stdout stays a clean CSV; file list goes to stderr
    assert "wrote 10 figure(s)" in err
    for scen in ("nominal", "robust"):
        for fig in FIVE:
            path = out_dir / f"{fig}_{scen}.png"
            assert path.is_file(), path
            assert path.read_bytes()[:8] == PNG_SIGNATURE
            img = matplotlib.image.imread(path)
            assert img.ndim == 3 and img.shape[0] > 300 and img.shape[1] > 600
            assert img.std() > 0.01  # not blank


@pytest.mark.parametrize("fmt, magic", [("svg", b"<?xml"), ("pdf", b"%PDF")])
def test_figures_svg_pdf(paper_store, tmp_path, capsys, fmt, magic):
    out_dir = tmp_path / fmt
    code, _, _ = run_cli(capsys, "report", "--store", str(paper_store), "--format", "json",
                         "--scenario", "nominal", "--figures", str(out_dir),
                         "--figure-format", fmt)
    assert code == 0
    files = sorted(out_dir.iterdir())
    assert [f.name for f in files] == sorted(f"{n}_nominal.{fmt}" for n in FIVE)
    assert all(f.read_bytes()[:5].startswith(magic) for f in files)


def test_matplotlib_not_imported_at_module_import():
    import subprocess
    import sys

    code = ("import sys, fjrun.report, fjrun.figures, fjrun.cli; "
            "print('matplotlib' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False"


# ------------------------------------------------------------------- sweeps
def test_sweep_summary(sweep_store, capsys):
    code, out, _ = run_cli(capsys, "report", "--store", str(sweep_store), "--format", "json",
                           "--metrics", "itae,peak_torque")
    assert code == 0
    doc = json.loads(out)
    assert len(doc["runs"]) == 1  # sweep points are summarised, not listed
    summ = doc["sweep_summary"]
    assert {(r["sweep"], r["controller"], r["metric"]) for r in summ} == {
        ("mc-test", c, m) for c in ("proposed", "dsc") for m in ("itae", "peak_torque")}
    cat = Store(sweep_store).catalog()
    pts = cat[cat["sweep"] == "mc-test"]
    for r in summ:
        v = pts[pts["controller"] == r["controller"]][r["metric"]].to_numpy()
        assert r["n"] == 2 and r["failed"] == 0
        assert r["mean"] == pytest.approx(v.mean())
        assert r["worst"] == pytest.approx(v.max())
        assert r["p50"] == pytest.approx(float(pd.Series(v).median()))
        assert r["std"] == pytest.approx(v.std(ddof=1))
    code, out, _ = run_cli(capsys, "report", "--store", str(sweep_store), "--format", "json",
                           "--sweep", "mc-test")
    assert len(json.loads(out)["runs"]) == 4
    code, out, _ = run_cli(capsys, "report", "--store", str(sweep_store), "--format", "csv",
                           "--table", "sweep")
    df = pd.read_csv(io.StringIO(out))
    assert list(df.columns[:3]) == ["sweep", "controller", "metric"] and len(df) > 0
    code, out, _ = run_cli(capsys, "report", "--store", str(sweep_store), "--format", "latex")
    # runs, comparison (the one paper run, paper-robust-dsc) and sweep summary
    assert out.count(r"\begin{tabular}") == 3
    assert "% Sweep summary (per sweep, controller and metric)" in out


def test_sweep_figures(sweep_store, tmp_path, capsys):
    import matplotlib.image

    out_dir = tmp_path / "figs"
    code, _, _ = run_cli(capsys, "report", "--store", str(sweep_store), "--format", "json",
                         "--figures", str(out_dir))
    assert code == 0
    for name in ("error_envelope_mc-test.png", "itae_histogram_mc-test.png",
                 "tracking_error_robust.png"):
        path = out_dir / name
        assert path.read_bytes()[:8] == PNG_SIGNATURE
        assert matplotlib.image.imread(path).std() > 0.01


def test_summarise_matches_direct_computation(sweep_store):
    import numpy as np

    from fjrun.report import summarise

    cat = Store(sweep_store).catalog()
    table = summarise(cat, sweep="mc-test", metrics=("itae",))
    for _, row in table.iterrows():
        v = cat[(cat["sweep"] == "mc-test") & (cat["controller"] == row["controller"])
                & (cat["status"] == "ok")]["itae"].to_numpy(dtype=float)
        assert row["n"] == len(v)
        assert math.isclose(row["mean"], v.mean()) and math.isclose(row["worst"], v.max())
        assert math.isclose(row["std"], v.std(ddof=1))
        for q in (5, 50, 95):
            assert math.isclose(row[f"p{q}"], np.percentile(v, q))


# --------------------------------------------------------------- provenance
def test_overridden_paper_runs_never_pass_for_the_papers(paper_store, tmp_path, capsys):
    """fjrun compare --set ...: the comparison it prints leaves the paper values out;
    the report's comparison and figures keep showing the paper's own runs; the two
    runs of one name are told apart by their overrides."""
    import shutil

    root = tmp_path / "st"
    shutil.copytree(paper_store, root)
    before = json.loads(run_cli(capsys, "report", "--store", str(root), "--format",
                                "json")[1])["compare"]
    code, out, _ = run_cli(capsys, "compare", "proposed-vs-dsc", "--scenario", "nominal",
                           "--store", str(root), "--set", "plant.tau_max=200", "--format", "csv")
    assert code == 1  # the proposed run diverges under tau_max = 200 N m: stored, exit 1
    df = pd.read_csv(io.StringIO(out))
    assert not [c for c in df.columns if c.startswith("paper")]
    assert set(df["overrides"]) == {"plant.tau_max=200"}
    code, out, _ = run_cli(capsys, "compare", "proposed-vs-dsc", "--scenario", "nominal",
                           "--store", str(root), "--set", "plant.tau_max=200")
    assert "NOT the paper's experiments" in out and "paper values beside" not in out
    doc = json.loads(run_cli(capsys, "report", "--store", str(root), "--format", "json")[1])
    assert doc["compare"] == before  # the same four paper runs, same numbers
    named = [r for r in doc["runs"] if r["name"] == "paper-nominal-dsc"]
    assert sorted(r["overrides"] for r in named) == ["", "plant.tau_max=200"]
    assert len({r["run_id"] for r in named}) == 2
    cat = Store(root).catalog()
    src = cat[cat["name"] == "paper-nominal-dsc"]["source"]
    assert set(src) == {"fjrun.paper:paper-nominal-dsc.toml"}
    code, out, _ = run_cli(capsys, "report", "--store", str(root), "--table", "runs")
    assert out.count("plant.tau_max=200") == 2  # the terminal table shows the overrides
    code, _, err = run_cli(capsys, "report", "--store", str(root), "--format", "json",
                           "--figures", str(tmp_path / "f"), "--scenario", "nominal")
    names = sorted(p.name for p in (tmp_path / "f").iterdir())
    # the overridden runs' figures are named after their overrides
    assert "tracking_error_nominal.png" in names
    assert "tracking_error_nominal-set-plant.tau_max_200.png" in names


def test_figure_png_has_dpi_and_width(paper_store, tmp_path, capsys):
    from PIL import Image

    code, _, _ = run_cli(capsys, "report", "--store", str(paper_store), "--format", "json",
                         "--figures", str(tmp_path), "--scenario", "nominal",
                         "--figure-width", "4", "--dpi", "150")
    assert code == 0
    with Image.open(tmp_path / "tracking_error_nominal.png") as im:
        assert im.info["dpi"] == pytest.approx((150, 150), abs=0.5)
        assert im.size[0] == pytest.approx(600, abs=2)
    code, _, _ = run_cli(capsys, "report", "--store", str(paper_store), "--format", "json",
                         "--figures", str(tmp_path / "svg"), "--scenario", "nominal",
                         "--figure-format", "svg")
    svg = (tmp_path / "svg" / "tracking_error_nominal.svg").read_text()
    assert "Tracking error" not in svg  # no title inside: the caption says what it is
    code, _, err = run_cli(capsys, "report", "--store", str(paper_store), "--figures",
                           str(tmp_path), "--figure-width", "wide")
    assert code == 2 and "--figure-width" in err
