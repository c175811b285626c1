"""Parameter studies and provenance: grid ranges and zip, points named
after their values, swept values as report columns (ordered by them), parameter
figures, --timeseries, catalog provenance, the exact paper runs in the comparison,
and the CLI's rough edges. Sweeps here are tiny (DSC, 0.3 s)."""

from __future__ import annotations

import io
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fjrun.cli import main
from fjrun.errors import SpecError
from fjrun.spec import load_spec, run_id
from fjrun.store import Store
from fjrun.sweep import expand, run_sweep

ROOT = Path(__file__).resolve().parents[1]
FJRUN = [sys.executable, "-m", "fjrun"]


def tiny(**sweep) -> dict:
    return {
        "name": "tiny",
        "plant": {"actual": {"m": 2.2, "k": 11.0}},
        "disturbance": {"link": [{"kind": "sine", "amplitude": 5.0, "omega": 8.0}]},
        "controller": {"kind": "dsc"},
        "sim": {"t_end": 0.3, "dt_out": 0.01},
        "sweep": sweep,
    }


def run_cli(capsys, *args):
    with pytest.raises(SystemExit) as exc:
        main(list(args))
    out = capsys.readouterr()
    return exc.value.code, out.out, out.err


# ------------------------------------------------------------------ expansion
def test_linspace_logspace_values():
    _, pts = expand(tiny(grid={"controller.eta1": {"linspace": [1.0, 3.0, 5]},
                               "controller.eta2": {"logspace": [10.0, 1000.0, 3]}}))
    eta1 = sorted({p.spec.controller.eta1 for p in pts})
    eta2 = sorted({p.spec.controller.eta2 for p in pts})
    assert eta1 == [1.0, 1.5, 2.0, 2.5, 3.0]
    assert eta2 == pytest.approx([10.0, 100.0, 1000.0], rel=1e-12)
    assert len(pts) == 15
    # 0.1 + 0.1 steps: tidied to 12 significant digits, so labels read 0.2, not 0.2000...1
    _, pts = expand(tiny(grid={"controller.eta1": {"linspace": [0.1, 0.3, 3]}}))
    assert [p.spec.controller.eta1 for p in pts] == [0.1, 0.2, 0.3]


@pytest.mark.parametrize("grid, needle", [
    ({"controller.eta1": {"linspace": [1.0, 2.0]}}, "linspace"),
    ({"controller.eta1": {"linspace": [1.0, 2.0, 0]}}, "count"),
    ({"controller.eta1": {"linspace": [1.0, 2.0, 2.5]}}, "count"),
    ({"controller.eta1": {"logspace": [0.0, 2.0, 3]}}, "> 0"),
])
def test_bad_ranges_name_the_field(grid, needle):
    with pytest.raises(SpecError, match=needle) as exc:
        expand(tiny(grid=grid))
    assert "controller.eta1" in str(exc.value)


def test_zip_moves_parameters_together_and_names_points():
    kp = [25.0, 100.0, 400.0]
    data = tiny(grid={"controller.eta3": [20.0, 30.0]},
                zip={"controller.eta1": kp, "controller.eta2": [2 * math.sqrt(v) for v in kp]})
    name, pts = expand(data)
    assert name == "tiny" and len(pts) == 6  # 2 grid values x 3 zipped pairs
    for p in pts:
        assert p.spec.controller.eta2 == pytest.approx(2 * math.sqrt(p.spec.controller.eta1))
        assert p.spec.name == "tiny"  # the spec (and so the run id) keeps the base name
    assert pts[0].label == "tiny[eta3=20, eta1=25, eta2=10]"
    assert len({p.label for p in pts}) == 6 and pts[0].zipped == ("controller.eta1",
                                                                   "controller.eta2")


def test_zip_lengths_must_agree():
    with pytest.raises(SpecError, match="zip: lists must have one length"):
        expand(tiny(zip={"controller.eta1": [1.0, 2.0], "controller.eta2": [1.0]}))
    with pytest.raises(SpecError, match="both in grid and zip"):
        expand(tiny(grid={"controller.eta1": [1.0]}, zip={"controller.eta1": [2.0]}))


def test_point_names_do_not_change_run_ids():
    """Point labels and provenance are display and catalog data: a point's run id is
    the run id of the same spec run on its own."""
    _, pts = expand(tiny(grid={"controller.eta1": [5.0]}))
    data = tiny()
    del data["sweep"]
    data["controller"]["eta1"] = 5.0
    (tmp := ROOT / "tests" / ".tmp-one.json").write_text(json.dumps(data))
    try:
        assert pts[0].run_id == run_id(load_spec(tmp))
    finally:
        tmp.unlink()


def test_random_labels_carry_the_sample():
    _, pts = expand(tiny(random={"samples": 3, "seed": 1,
                                 "params": {"plant.actual.m": {"relative_uniform": 0.1}}}))
    assert [p.label for p in pts] == ["tiny#0", "tiny#1", "tiny#2"]
    assert {p.kind for p in pts} == {"random"}


# ---------------------------------------------------------- store and report
@pytest.fixture(scope="module")
def grid_store(tmp_path_factory):
    """A 2 x 3 grid (eta1 x eta2), stored with --timeseries every:5."""
    root = tmp_path_factory.mktemp("grid")
    spec = root / "g.json"
    spec.write_text(json.dumps(tiny(grid={"controller.eta2": [30.0, 60.0],
                                          "controller.eta1": {"logspace": [2.0, 8.0, 3]}})))
    code = subprocess.run([*FJRUN, "sweep", str(spec), "--store", str(root / "st"),
                           "--workers", "2", "--timeseries", "every:5",
                           "--set", "sim.dt_out=0.005"], capture_output=True, text=True)
    assert code.returncode == 0, code.stderr
    return root / "st", spec


def test_catalog_provenance_and_timeseries(grid_store):
    st, spec = grid_store
    cat = pd.read_parquet(st / "catalog.parquet")
    assert len(cat) == 6 and set(cat["timeseries"]) == {"every:5"}
    assert set(cat["source"]) == {str(spec.resolve())}
    assert {tuple(json.loads(o)) for o in cat["overrides"]} == {("sim.dt_out=0.005",)}
    pts = [json.loads(p) for p in cat["point"]]
    assert {(p["controller.eta2"], p["controller.eta1"]) for p in pts} == {
        (a, b) for a in (30.0, 60.0) for b in (2.0, 4.0, 8.0)}
    assert all(lab.startswith("tiny[eta2=") for lab in cat["label"])
    store = Store(st)
    for rid in cat["run_id"]:  # every 5th of 61 samples and the last: 13 rows, t_end kept
        tb = store.read_table(rid)
        assert len(tb) == 13 and tb["t"].iloc[-1] == pytest.approx(0.3)
        assert store.read_meta(rid)["timeseries"] == "every:5"
    assert store.verify() == []
    n = store.rebuild()  # provenance is catalog-only: a rebuild keeps it
    again = store.catalog().set_index("run_id").loc[cat["run_id"]]
    assert n == 6 and list(again["label"]) == list(cat["label"])
    assert list(again["timeseries"]) == ["every:5"] * 6


def test_metrics_come_from_the_full_solution(grid_store, tmp_path):
    """The metrics stored with every:5 equal a full-resolution run's exactly."""
    st, spec = grid_store
    cat = Store(st).catalog()
    code = subprocess.run([*FJRUN, "sweep", str(spec), "--store", str(tmp_path / "full"),
                           "--workers", "1", "--set", "sim.dt_out=0.005"],
                          capture_output=True, text=True)
    assert code.returncode == 0, code.stderr
    full = Store(tmp_path / "full").catalog().set_index("run_id")
    for _, r in cat.iterrows():
        assert full.loc[r["run_id"], "itae"] == r["itae"]
        assert full.loc[r["run_id"], "max_ss_error"] == r["max_ss_error"]
        assert len(Store(tmp_path / "full").read_table(r["run_id"])) == 61


def test_grid_report_has_swept_columns_in_order(grid_store, capsys):
    st, _ = grid_store
    code, out, _ = run_cli(capsys, "report", "--store", str(st), "--format", "csv",
                           "--sweep", "tiny")
    assert code == 0
    df = pd.read_csv(io.StringIO(out))
    assert ["controller.eta2", "controller.eta1"] == [c for c in df.columns
                                                      if c.startswith("controller.")]
    keys = list(zip(df["controller.eta2"], df["controller.eta1"], strict=True))
    assert keys == sorted(keys) and len(keys) == 6
    code, out, _ = run_cli(capsys, "report", "--store", str(st), "--format", "json")
    doc = json.loads(out)
    assert "sweep_summary" not in doc  # a deterministic grid has no distribution
    pts = doc["sweep_points"]
    assert [(p["controller.eta2"], p["controller.eta1"]) for p in pts] == sorted(keys)
    for fmt in ("markdown", "latex"):
        code, out, _ = run_cli(capsys, "report", "--store", str(st), "--format", fmt)
        assert "controller.eta1" in out and "Monte Carlo" not in out
    code, out, _ = run_cli(capsys, "report", "--store", str(st), "--sweep", "tiny")
    assert "tiny[eta2=30,eta1=2]" in "".join(out.split())  # (rich may fold the cell)


def test_parameter_figures(grid_store, tmp_path, capsys):
    st, _ = grid_store
    code, _, err = run_cli(capsys, "report", "--store", str(st), "--format", "json",
                           "--figures", str(tmp_path / "f"), "--figure-width", "single",
                           "--dpi", "200")
    assert code == 0
    names = sorted(p.name for p in (tmp_path / "f").iterdir())
    assert "itae_map_tiny.png" in names and "max_ss_error_map_tiny.png" in names
    assert not any(n.startswith("itae_histogram") for n in names)
    from PIL import Image

    with Image.open(tmp_path / "f" / "itae_map_tiny.png") as im:
        assert im.info["dpi"] == pytest.approx((200, 200), abs=0.5)
        assert im.size[0] == pytest.approx(3.5 * 200, abs=2)


def test_one_parameter_line_figure(tmp_path, capsys):
    spec = tmp_path / "one.json"
    spec.write_text(json.dumps(tiny(grid={"controller.eta1": {"linspace": [2.0, 6.0, 3]}})))
    name, pts = expand(json.loads(spec.read_text()))
    run_sweep(pts, Store(tmp_path / "st"), name=name, workers=1, timeseries="none",
              source=str(spec))
    code, _, _ = run_cli(capsys, "report", "--store", str(tmp_path / "st"), "--format", "json",
                         "--figures", str(tmp_path / "f"))
    assert code == 0
    names = sorted(p.name for p in (tmp_path / "f").iterdir())
    assert names == ["itae_vs_controller.eta1_tiny.png", "max_ss_error_vs_controller.eta1_tiny.png"]
    tb = Store(tmp_path / "st").read_table(pts[0].run_id)
    assert len(tb) == 0 and list(tb.columns) == ["t"]  # none: metadata and an empty t
    assert Store(tmp_path / "st").damage(pts[0].run_id) is None  # its checksum holds
    assert Store(tmp_path / "st").read_meta(pts[0].run_id)["metrics"]["itae"] > 0


def test_timeseries_none_is_rerun_when_full_is_asked(tmp_path):
    _, pts = expand(tiny(grid={"controller.eta1": [3.0]}))
    st = Store(tmp_path)
    rep = run_sweep(pts, st, name="tiny", workers=1, timeseries="none")
    assert rep.counts["ok"] == 1
    rep = run_sweep(pts, st, name="tiny", workers=1, timeseries="every:2")
    assert rep.counts["ok"] == 1  # none kept fewer samples than asked: run again
    rep = run_sweep(pts, st, name="tiny", workers=1, timeseries="every:4")
    assert rep.counts["cached"] == 1  # every:2 holds every 4th sample
    assert st.catalog()["timeseries"].tolist() == ["every:2"]


def test_bad_timeseries_is_exit_2(tmp_path):
    spec = tmp_path / "s.json"
    spec.write_text(json.dumps(tiny(grid={"controller.eta1": [3.0]})))
    out = subprocess.run([*FJRUN, "sweep", str(spec), "--store", str(tmp_path / "st"),
                          "--timeseries", "every:0"], capture_output=True, text=True)
    assert out.returncode == 2 and "--timeseries" in out.stderr
    assert "Traceback" not in out.stderr and not (tmp_path / "st" / "catalog.parquet").exists()


def test_catalog_reads_without_fjrun(grid_store):
    """DuckDB and polars read the catalog with no fjrun code involved."""
    duckdb = pytest.importorskip("duckdb")
    pl = pytest.importorskip("polars")
    st, _ = grid_store
    path = str(st / "catalog.parquet")
    n, itae = duckdb.sql(f"SELECT count(*), max(itae) FROM '{path}' "
                         "WHERE timeseries = 'every:5'").fetchall()[0]
    df = pl.read_parquet(path)
    assert n == 6 == df.height
    assert itae == pytest.approx(df["itae"].max(), rel=0, abs=0)
    eta1 = duckdb.sql(f"SELECT DISTINCT CAST(json_extract(point, '$.\"controller.eta1\"') AS "
                      f"DOUBLE) AS v FROM '{path}' ORDER BY v").fetchall()
    assert [v for (v,) in eta1] == [2.0, 4.0, 8.0]


# ----------------------------------------------------------- provenance, CLI
def test_version_and_help():
    from fjrun._version import __version__

    out = subprocess.run([*FJRUN, "--version"], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip() == f"fjrun {__version__}"
    out = subprocess.run([*FJRUN, "sweep", "--help"], capture_output=True, text=True,
                         env={**__import__("os").environ, "COLUMNS": "200"})
    assert "[sweep] tables" in out.stdout and "--timeseries" in out.stdout
    assert "<bool>" not in out.stdout and "<path>" in out.stdout


def test_numba_cache_outside_the_package():
    """numba's cache root is a user folder, never inside the installed package (cache
    files left in site-packages broke 'pip install -e .' after 'pip install .')."""
    code = ("import os, fjrun._jit as j; d = j.cache_dir(); import fjrun, pathlib; "
            "pkg = pathlib.Path(fjrun.__file__).parent.resolve(); "
            "print(os.environ['NUMBA_CACHE_DIR'] == str(d), pkg in d.resolve().parents)")
    env = {k: v for k, v in __import__("os").environ.items() if k != "NUMBA_CACHE_DIR"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         cwd=ROOT)
    assert out.stdout.split() == ["True", "False"], out.stderr


@pytest.mark.parametrize("width", ["single", "double"])
def test_envelope_legend_fits_with_three_controllers(width):
    """The legend of the Monte Carlo envelope figure lies inside the figure (it was
    cut off at both edges with three controllers)."""
    from fjrun import figures as F

    F._FIG.update(width=F.parse_width(width), dpi=100)
    fig, (a, b) = F._new_figure(2, height=2.3)
    t = np.linspace(0, 1, 50)
    for c, color in (("proposed", "C0"), ("dsc", "C1"), ("open-loop", "C2")):
        a.fill_between(t, t, 2 * t, color=color, alpha=0.25, lw=0)
        a.plot(t, 1.5 * t, color=color, label=f"{F.SHORT_LABEL.get(c, c)} (n = 200)")
    F._envelope_legend(fig, a)
    fig.canvas.draw()
    box = fig.legends[0].get_window_extent()
    W, H = fig.bbox.width, fig.bbox.height
    assert box.x0 >= 0 and box.x1 <= W and box.y0 >= 0 and box.y1 <= H
    assert len(fig.legends[0].get_texts()) == 6
    assert not fig._suptitle  # no title inside the figure
