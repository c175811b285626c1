"""Sweeps: expansion, cache skip, resume, failures, CLI, and a real Dask LocalCluster."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fjrun.errors import SpecError
from fjrun.spec import load_spec, resolved_dict
from fjrun.store import Store
from fjrun.sweep import expand, expand_file, run_sweep, summarise

ROOT = Path(__file__).resolve().parents[1]
FJRUN = [sys.executable, "-m", "fjrun"]


def base(**sweep) -> dict:
    return {
        "name": "tiny",
        "plant": {"actual": {"m": 2.2, "k": 11.0}},
        "disturbance": {"link": [{"kind": "sine", "amplitude": 5.0, "omega": 8.0}]},
        "controller": {"kind": "dsc"},
        "sim": {"t_end": 0.3, "dt_out": 0.01},
        "sweep": sweep,
    }


def write_spec(tmp_path: Path, data: dict, name: str = "s.json") -> Path:
    p = tmp_path / name
    p.write_text(json.dumps(data))
    return p


# ------------------------------------------------------------------ expansion


def test_grid_is_cartesian_product():
    name, pts = expand(base(grid={"controller.eta1": [4.0, 5.0, 6.0],
                                  "plant.actual.k": [9.0, 11.0]}))
    assert name == "tiny" and len(pts) == 6
    assert {(p.spec.controller.eta1, p.spec.plant.actual.k) for p in pts} == {
        (a, b) for a in (4.0, 5.0, 6.0) for b in (9.0, 11.0)}
    assert all(p.spec.sweep is None for p in pts)
    assert len({p.run_id for p in pts}) == 6


def test_identical_points_are_one_run():
    _, pts = expand(base(grid={"controller.eta1": [5.0, 5.0, 6.0]}))
    assert len(pts) == 2


def test_grid_over_whole_controller_tables():
    _, pts = expand(base(grid={"controller": [{"kind": "dsc", "eta1": 3.0},
                                              {"kind": "proposed", "h1": 150.0}]}))
    assert [p.spec.controller.kind for p in pts] == ["dsc", "proposed"]
    assert pts[1].spec.controller.h1 == 150.0
    assert pts[1].overrides == {"controller": "proposed"}


def test_random_reproducible_and_in_range():
    rnd = {"samples": 20, "seed": 7, "params": {
        "plant.actual.m": {"relative_uniform": 0.2},
        "disturbance.link.0.amplitude": {"uniform": [1.0, 3.0]},
        "controller.eta1": {"normal": [5.0, 0.1]}}}
    _, a = expand(base(random=rnd))
    _, b = expand(base(random=rnd))
    assert [p.run_id for p in a] == [p.run_id for p in b]
    assert len(a) == 20
    m = np.array([p.spec.plant.actual.m for p in a])
    amp = np.array([p.spec.disturbance.link[0].amplitude for p in a])
    assert np.all((m >= 2.2 * 0.8) & (m <= 2.2 * 1.2)) and m.std() > 0
    assert np.all((amp >= 1.0) & (amp <= 3.0))
    # the first samples do not depend on the sample count; another seed differs
    _, c = expand(base(random={**rnd, "samples": 5}))
    assert [p.run_id for p in c] == [p.run_id for p in a[:5]]
    _, d = expand(base(random={**rnd, "seed": 8}))
    assert not {p.run_id for p in d} & {p.run_id for p in a}


def test_random_matches_numpy_default_rng():
    rnd = {"samples": 3, "seed": 11, "params": {"plant.actual.k": {"uniform": [8.0, 12.0]}}}
    _, pts = expand(base(random=rnd))
    rng = np.random.default_rng(11)
    want = []
    for _ in range(3):
        want.append(8.0 + 4.0 * rng.random(1)[0])
        rng.standard_normal(1)
    assert [p.spec.plant.actual.k for p in pts] == pytest.approx(want, rel=0, abs=1e-15)


def test_grid_times_random():
    rnd = {"samples": 4, "seed": 1, "params": {"plant.actual.m": {"relative_uniform": 0.1}}}
    _, pts = expand(base(grid={"controller.eta1": [4.0, 6.0], "controller.eta2": [40.0, 45.0,
                                                                                   50.0]},
                         random=rnd))
    assert len(pts) == 2 * 3 * 4
    # every grid point sees the same draws (paired comparison)
    ms = {}
    for p in pts:
        ms.setdefault(p.overrides["sample"], set()).add(p.spec.plant.actual.m)
    assert all(len(v) == 1 for v in ms.values()) and len(ms) == 4


@pytest.mark.parametrize("sweep, needle", [
    ({"grid": {"plant.actual.mm": [1.0]}}, "plant.actual.mm"),
    ({"grid": {"controller.eta1": [-1.0]}}, "controller.eta1"),
    ({"grid": {"controller.eta1": []}}, "sweep.grid.controller.eta1"),
    ({"gird": {"controller.eta1": [1.0]}}, "sweep.gird"),
    ({"random": {"samples": 2, "params": {"plant.actual.l": {"relative_uniform": 0.2}}}},
     "plant.actual.l"),  # unset in the base spec: nothing to be relative to
    ({"random": {"samples": 2, "params": {"plant.m": {"uniform": [2.0, 1.0]}}}},
     "sweep.random.params.plant.m"),
    ({"random": {"samples": 0, "params": {"plant.m": {"uniform": [1.0, 2.0]}}}},
     "sweep.random.samples"),
    ({}, "sweep"),
])
def test_bad_sweeps_are_spec_errors(sweep, needle):
    with pytest.raises(SpecError, match=needle.replace(".", r"\.")):
        expand(base(**sweep))


def test_no_sweep_table_is_an_error():
    data = base()
    del data["sweep"]
    with pytest.raises(SpecError, match="no \\[sweep\\] table"):
        expand(data)


def test_montecarlo_experiment_expands():
    name, pts = expand_file(ROOT / "experiments" / "robust-montecarlo.toml")
    assert name == "robust-montecarlo" and len(pts) == 400
    for kind in ("dsc", "proposed"):
        paper = resolved_dict(load_spec(ROOT / "experiments" / f"paper-robust-{kind}.toml"))
        mine = [p for p in pts if p.spec.controller.kind == kind]
        assert len(mine) == 200
        assert resolved_dict(mine[0].spec)["controller"] == paper["controller"]
        m = np.array([p.spec.plant.actual.m for p in mine])
        amp = np.array([p.spec.disturbance.motor[0].amplitude for p in mine])
        assert m.min() >= 2.2 * 0.8 and m.max() <= 2.2 * 1.2
        assert amp.min() >= 80.0 and amp.max() <= 120.0


# ------------------------------------------------------------------ execution


def _small(samples=3, **grid):
    rnd = {"samples": samples, "seed": 3, "params": {"plant.actual.m": {"relative_uniform": 0.2}}}
    return base(grid=grid or {"controller.eta1": [4.0, 6.0]}, random=rnd)


def test_run_cache_skip_and_resume(tmp_path):
    store = Store(tmp_path / "st")
    # an "interrupted" sweep: only the first 2 samples of each grid point were run
    _, part = expand(_small(samples=2))
    rep = run_sweep(part, store, name="tiny", workers=2)
    assert rep.counts == {"ok": 4, "cached": 0, "failed": 0, "diverged": 0}
    assert store.segments() == []  # the sweep's catalog segments compacted when it ended
    mtimes = {rid: store.path_for(rid).stat().st_mtime_ns for rid in store.run_ids()}
    # the full sweep finishes the rest
    _, full = expand(_small(samples=3))
    rep = run_sweep(full, store, name="tiny", workers=2)
    assert rep.counts == {"ok": 2, "cached": 4, "failed": 0, "diverged": 0}
    assert {r["run_id"] for r in rep.runs if r["status"] == "cached"} == set(mtimes)
    # a rerun does nothing and rewrites nothing
    before = {rid: store.path_for(rid).stat().st_mtime_ns for rid in store.run_ids()}
    cat_before = store.catalog_path.stat().st_mtime_ns
    rep = run_sweep(full, store, name="tiny", workers=2)
    assert rep.counts == {"ok": 0, "cached": 6, "failed": 0, "diverged": 0}
    assert before == {rid: store.path_for(rid).stat().st_mtime_ns for rid in store.run_ids()}
    assert store.catalog_path.stat().st_mtime_ns == cat_before
    cat = store.catalog()
    assert sorted(cat["run_id"]) == sorted(p.run_id for p in full)
    assert set(cat["sweep"]) == {"tiny"} and set(cat["status"]) == {"ok"}
    # cached metrics equal the stored ones
    ok = {r["run_id"]: r["metrics"]["itae"] for r in rep.runs}
    assert ok == pytest.approx(dict(zip(cat["run_id"], cat["itae"], strict=True)))
    # run files present but the catalog lost (killed before recording): rows come back
    store.catalog_path.unlink()
    rep = run_sweep(full, store, name="tiny", workers=2)
    assert rep.counts["cached"] == 6
    assert sorted(store.catalog()["run_id"]) == sorted(p.run_id for p in full)
    assert store.verify() == []
    s = summarise(store.catalog())
    assert list(s["controller"].unique()) == ["dsc"]
    assert set(s["metric"]) == {"itae", "max_ss_error", "peak_torque"}
    row = s[s["metric"] == "itae"].iloc[0]
    assert row["n"] == 6 and row["p5"] <= row["p50"] <= row["p95"] <= row["worst"]
    assert row["worst"] == pytest.approx(cat["itae"].max())


def test_cli_json_failures_and_exit_codes(tmp_path):
    # one grid value makes the closed loop "diverge" at once (tiny state bound)
    data = base(grid={"sim.max_abs_state": [1e8, 1e-9], "controller.eta1": [5.0]})
    spec = write_spec(tmp_path, data)
    st = tmp_path / "st"
    out = subprocess.run([*FJRUN, "sweep", str(spec), "--store", str(st), "--workers", "2",
                          "--json"], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 1, out.stderr
    js = json.loads(out.stdout)
    assert js["counts"]["failed"] == 1 and js["skipped"] == 0 and len(js["runs"]) == 2
    assert [f["point"] for f in js["failed"]] == [1]
    assert js["failed"][0]["overrides"]["sim.max_abs_state"] == 1e-9
    assert [r["status"] for r in js["runs"]] == ["ok", "failed"]
    assert js["runs"][1]["reason"] and js["runs"][0]["metrics"]["itae"] > 0
    assert "failed: point 1" in out.stderr
    cat = Store(st).catalog()
    assert sorted(cat["status"]) == ["failed", "ok"]
    assert not Store(st).has(js["runs"][1]["run_id"])
    # rerun: the ok point is cached, the failed one is tried again
    out = subprocess.run([*FJRUN, "sweep", str(spec), "--store", str(st), "--set",
                          "sweep.grid.sim.max_abs_state=[1e8]"],
                         capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "nothing to do" in out.stdout and "\x1b[" not in out.stdout  # no progress bar
    # bad input: exit 2, one line naming the field, store untouched
    before = sorted(os.listdir(st / "runs"))
    bad = write_spec(tmp_path, base(grid={"controller.eta9": [1.0]}), "bad.json")
    out = subprocess.run([*FJRUN, "sweep", str(bad), "--store", str(st)],
                         capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 2
    assert "controller.eta9" in out.stderr and "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
    assert sorted(os.listdir(st / "runs")) == before


def test_dask_localcluster_same_run_ids(tmp_path):
    distributed = pytest.importorskip("distributed")
    _, pts = expand(_small(samples=2))
    local = run_sweep(pts, Store(tmp_path / "local"), name="tiny", workers=2)
    # processes=False with a host needs protocol="tcp://" (else inproc:// refuses the host)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  protocol="tcp://", host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        rep = run_sweep(pts, Store(tmp_path / "dask"), name="tiny",
                        scheduler=cluster.scheduler_address)
    assert rep.backend.startswith("dask tcp://127.0.0.1:")
    assert rep.counts == {"ok": 4, "cached": 0, "failed": 0, "diverged": 0}
    assert [r["run_id"] for r in rep.runs] == [r["run_id"] for r in local.runs]
    for a, b in zip(rep.runs, local.runs, strict=True):
        assert a["metrics"] == b["metrics"]
    assert Store(tmp_path / "dask").run_ids() == Store(tmp_path / "local").run_ids()


def test_toml_dotted_keys_equal_quoted_paths(tmp_path):
    body = """
name = "tiny"
[controller]
kind = "dsc"
[sim]
t_end = 0.3
dt_out = 0.01
[sweep.grid]
controller.eta1 = [4.0, 6.0]
"plant.actual.k" = [9.0]
[sweep.random]
samples = 2
[sweep.random.params]
plant.actual.m = { uniform = [1.9, 2.1] }
"""
    p = tmp_path / "s.toml"
    p.write_text(body)
    _, pts = expand_file(p)
    assert len(pts) == 4
    assert {p.spec.controller.eta1 for p in pts} == {4.0, 6.0}
    assert all(1.9 <= p.spec.plant.actual.m <= 2.1 and p.spec.plant.actual.k == 9.0
               for p in pts)
    # --set can reach into the sweep table
    _, more = expand_file(p, ["sweep.random.samples=3", "sweep.grid.controller.eta1=[5.0]"])
    assert len(more) == 3


def test_worker_refuses_a_run_id_it_does_not_compute(tmp_path):
    from fjrun.sweep import run_point

    _, pts = expand(_small(samples=1))
    out = run_point(resolved_dict(pts[0].spec), str(tmp_path), expected="0" * 16)
    assert out["status"] == "failed" and "other fjrun code" in out["reason"]
    # nothing stored anywhere under the store folder (no run file, no catalog)
    assert not list(tmp_path.rglob("*.parquet"))


def test_kill_9_leaves_readable_runs_and_no_orphans(tmp_path):
    import signal
    import time

    psutil = pytest.importorskip("psutil")
    spec = write_spec(tmp_path, _small(samples=40, **{"controller.eta1": [4.0, 6.0]}))
    st = tmp_path / "st"
    proc = subprocess.Popen([*FJRUN, "sweep", str(spec), "--store", str(st), "--workers", "2"],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    children = []
    while time.monotonic() < deadline and proc.poll() is None:
        children = psutil.Process(proc.pid).children(recursive=True) or children
        if len(list((st / "runs").glob("*.parquet")) if (st / "runs").is_dir() else []) >= 3:
            break
        time.sleep(0.05)
    if proc.poll() is None:
        children = psutil.Process(proc.pid).children(recursive=True) or children
        os.kill(proc.pid, signal.SIGKILL)
    proc.wait(10)
    # the pool's workers notice the driver is gone and exit
    gone, alive = psutil.wait_procs(children, timeout=10)
    assert not alive, [p.cmdline() for p in alive]
    store = Store(st)
    assert not [p for p in (st / "runs").iterdir() if p.name.startswith(".tmp")]
    for rid in store.run_ids():
        store.read_table(rid)  # every present run is complete and readable
    # the rerun completes the rest and records the runs the killed driver had not
    _, pts = expand(_small(samples=40, **{"controller.eta1": [4.0, 6.0]}))
    rep = run_sweep(pts, store, name="tiny", workers=2)
    assert rep.counts["failed"] == 0 and rep.counts["ok"] + rep.counts["cached"] == 80
    assert sorted(store.catalog()["run_id"]) == sorted(p.run_id for p in pts)
    assert store.verify() == []
