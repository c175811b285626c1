"""Reliability with a real Dask cluster: a `dask scheduler` and `dask worker`
processes on loopback, started by the test; a worker or the scheduler is killed
with SIGKILL mid-sweep (a machine that goes away), and nothing is lost."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fjrun.store import Store
from fjrun.sweep import expand

ROOT = Path(__file__).resolve().parents[1]
FJRUN = [sys.executable, "-m", "fjrun"]
DASK = shutil.which("dask", path=os.pathsep.join([str(Path(sys.executable).parent),
                                                   os.environ.get("PATH", "")]))
pytestmark = pytest.mark.skipif(DASK is None, reason="the `dask` command (dask.distributed's "
                                "CLI) is not installed: pip install 'fjrun[dask]'")

N_POINTS = 30


def sweep_spec(tmp_path: Path) -> tuple[Path, dict]:
    data = {
        "name": "dask-faults",
        "plant": {"actual": {"m": 2.2, "k": 11.0}},
        "controller": {"kind": "dsc"},
        "sim": {"t_end": 0.1, "dt_out": 0.01},
        "sweep": {"random": {"samples": N_POINTS, "seed": 5,
                             "params": {"plant.actual.m": {"relative_uniform": 0.2}}}},
    }
    p = tmp_path / "sweep.json"
    p.write_text(json.dumps(data))
    return p, data


class Cluster:
    """`dask scheduler` + `dask worker --no-nanny` processes (each its own session,
    so a SIGKILL takes that process only), addresses on 127.0.0.1."""

    def __init__(self, tmp_path: Path, tag: str):
        self.dir = tmp_path / f"cluster-{tag}"
        self.dir.mkdir()
        self.file = self.dir / "scheduler.json"
        self.procs: list[subprocess.Popen] = []
        self.env = {**os.environ, "PYTHONPATH": str(ROOT)}

    def _start(self, args: list[str], log: str) -> subprocess.Popen:
        p = subprocess.Popen([DASK, *args], cwd=self.dir, env=self.env, start_new_session=True,
                             stdout=subprocess.DEVNULL, stderr=open(self.dir / log, "wb"))
        self.procs.append(p)
        return p

    def scheduler(self) -> subprocess.Popen:
        p = self._start(["scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                         "--scheduler-file", str(self.file)], "scheduler.log")
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:  # the file appears before its contents
                self._address = json.loads(self.file.read_text())["address"]
                return p
            except (OSError, ValueError, KeyError):
                time.sleep(0.1)
        raise AssertionError((self.dir / "scheduler.log").read_text())

    @property
    def address(self) -> str:
        return self._address

    def worker(self, i: int) -> subprocess.Popen:
        return self._start(["worker", "--scheduler-file", str(self.file), "--nthreads", "1",
                            "--no-nanny", "--host", "127.0.0.1", "--no-dashboard",
                            "--name", f"w{i}"], f"worker{i}.log")

    def wait_workers(self, n: int) -> None:
        from distributed import Client

        with Client(self.address, timeout="30s") as c:
            c.wait_for_workers(n, timeout=60)

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.kill()
            p.wait(10)


@pytest.fixture
def clusters(tmp_path):
    made: list[Cluster] = []

    def make(tag: str) -> Cluster:
        made.append(Cluster(tmp_path, tag))
        return made[-1]

    yield make
    for c in made:
        c.close()


def n_files(st: Path) -> int:
    return len(list((st / "runs").glob("*.parquet"))) if (st / "runs").is_dir() else 0


def wait_files(proc: subprocess.Popen, st: Path, n: int, timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None and n_files(st) < n:
        time.sleep(0.05)


def check_complete(st: Path, data: dict) -> None:
    """Every point stored once: one intact file and one ok catalog row per point."""
    _, pts = expand(data)
    store = Store(st)
    cat = store.catalog()
    assert len(cat) == len(pts) == N_POINTS
    assert cat["run_id"].is_unique and set(cat["status"]) == {"ok"}
    assert sorted(cat["run_id"]) == sorted(p.run_id for p in pts) == store.run_ids()
    assert store.verify() == []


def test_killed_worker_loses_nothing(tmp_path, clusters):
    spec, data = sweep_spec(tmp_path)
    st = tmp_path / "st"
    c = clusters("a")
    c.scheduler()
    w0, _ = c.worker(0), c.worker(1)
    c.wait_workers(2)
    proc = subprocess.Popen([*FJRUN, "sweep", str(spec), "--store", str(st), "--scheduler",
                             c.address, "--json"], cwd=ROOT, env=c.env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    wait_files(proc, st, 3)
    assert proc.poll() is None, "the sweep ended before a worker could be killed"
    os.kill(w0.pid, signal.SIGKILL)  # fault: a worker machine goes away mid-sweep
    killed_at = n_files(st)
    out, err = proc.communicate(timeout=180)
    assert proc.returncode == 0, err
    js = json.loads(out)
    assert js["counts"] == {"ok": N_POINTS, "cached": 0, "failed": 0, "diverged": 0}
    assert killed_at < N_POINTS  # the kill happened mid-sweep
    check_complete(st, data)


def test_killed_scheduler_one_line_error_and_rerun_completes(tmp_path, clusters):
    spec, data = sweep_spec(tmp_path)
    st = tmp_path / "st"
    c = clusters("a")
    sched = c.scheduler()
    c.worker(0)
    c.wait_workers(1)
    proc = subprocess.Popen([*FJRUN, "sweep", str(spec), "--store", str(st), "--scheduler",
                             c.address], cwd=ROOT, env=c.env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    wait_files(proc, st, 3)
    assert proc.poll() is None, "the sweep ended before the scheduler could be killed"
    os.kill(sched.pid, signal.SIGKILL)  # fault: the scheduler goes away mid-sweep
    t_kill = time.monotonic()
    out, err = proc.communicate(timeout=180)
    noticed = time.monotonic() - t_kill
    assert proc.returncode == 1, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "lost the scheduler" in lines[0] and "rerun" in lines[0], err
    assert "Traceback" not in err
    c.close()  # the orphaned worker too
    stored = n_files(st)
    assert 3 <= stored < N_POINTS
    store = Store(st)
    for rid in store.run_ids():
        assert store.intact(rid)  # no partial file
    # a new cluster; the rerun skips what is stored and runs the rest
    c2 = clusters("b")
    c2.scheduler()
    c2.worker(0)
    c2.wait_workers(1)
    out = subprocess.run([*FJRUN, "sweep", str(spec), "--store", str(st), "--scheduler",
                          c2.address, "--json"], cwd=ROOT, env=c2.env, text=True,
                         capture_output=True, timeout=180)
    assert out.returncode == 0, out.stderr
    js = json.loads(out.stdout)
    assert js["counts"] == {"ok": N_POINTS - stored, "cached": stored, "failed": 0, "diverged": 0}
    check_complete(st, data)
    assert noticed < 60
