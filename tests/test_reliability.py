"""Reliability at sweep scale, without a cluster: a bad point fails
alone, damaged run files are found by every reader and rerun, a local worker
process killed mid-sweep loses nothing. Each test injects faults and counts the
runs lost (always zero)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fjrun.cli import main
from fjrun.store import Store
from fjrun.sweep import expand

ROOT = Path(__file__).resolve().parents[1]
FJRUN = [sys.executable, "-m", "fjrun"]


def cli(args, capsys):
    with pytest.raises(SystemExit) as exc:
        main([str(a) for a in args])
    out = capsys.readouterr()
    return exc.value.code, out.out, out.err


def base(**sweep) -> dict:
    return {
        "name": "rel",
        "plant": {"actual": {"m": 2.2, "k": 11.0}},
        "controller": {"kind": "dsc"},
        "sim": {"t_end": 0.1, "dt_out": 0.01},
        "sweep": sweep,
    }


def write(tmp_path: Path, data: dict, name: str = "s.json") -> Path:
    p = tmp_path / name
    p.write_text(json.dumps(data))
    return p


# a normal draw of the link mass wide enough that some samples are negative
NEG_MASS = {"samples": 12, "seed": 2, "params": {"plant.actual.m": {"normal": [1.0, 2.0]}}}


# ------------------------------------------------------------ bad points


def test_invalid_random_draw_fails_alone(tmp_path, capsys):
    spec = write(tmp_path, base(random=NEG_MASS))
    _, pts = expand(json.loads(spec.read_text()))
    bad = {p.index for p in pts if p.overrides["plant.actual.m"] <= 0}
    assert 0 < len(bad) < len(pts)  # the fault: some draws are not physical
    st = tmp_path / "st"
    code, out, err = cli(["sweep", spec, "--store", st, "--workers", "2", "--json"], capsys)
    assert code == 1, err
    js = json.loads(out)
    assert js["counts"] == {"ok": len(pts) - len(bad), "cached": 0, "failed": len(bad), "diverged": 0}
    assert {f["point"] for f in js["failed"]} == bad
    for f in js["failed"]:
        assert f["overrides"]["plant.actual.m"] <= 0 and "plant.actual.m" in f["reason"]
        assert f["overrides"]["sample"] == f["point"]
    assert len([ln for ln in err.splitlines() if ln.startswith("failed: point")]) == len(bad)
    store = Store(st)
    cat = store.catalog()
    assert len(cat) == len(pts) and cat["run_id"].is_unique
    failed = cat[cat["status"] == "failed"]
    assert len(failed) == len(bad) and failed["reason"].str.contains("plant.actual.m").all()
    assert set(failed["sweep"]) == {"rel"}
    assert len(store.run_ids()) == len(pts) - len(bad)  # no file for a failed point
    # a rerun: the good points are skipped, the bad ones fail again (same draws)
    code, out, _ = cli(["sweep", spec, "--store", st, "--json"], capsys)
    assert code == 1
    assert json.loads(out)["counts"] == {"ok": 0, "cached": len(pts) - len(bad),
                                         "failed": len(bad), "diverged": 0}
    assert len(store.catalog()) == len(pts)  # still one row per point


@pytest.mark.parametrize("sweep, needle", [
    ({"random": {"samples": 3, "params": {"controller.eta9": {"normal": [1.0, 0.1]}}}},
     "controller.eta9"),
    ({"grid": {"plant.actual.m": [2.0, -1.0]}}, "plant.actual.m"),
    ({"grid": {"sim.t_end": [0.1, "long"]}}, "sim.t_end"),
    ({"random": {"samples": 0, "params": {"plant.actual.m": {"normal": [1.0, 0.1]}}}},
     "samples"),
])
def test_bad_sweep_tables_refused_at_once(tmp_path, capsys, sweep, needle):
    st = tmp_path / "st"
    code, _, err = cli(["sweep", write(tmp_path, base(**sweep)), "--store", st], capsys)
    assert code == 2 and needle in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert not st.exists()  # nothing run, nothing written


def test_bad_base_spec_refused_at_once(tmp_path, capsys):
    data = base(random=NEG_MASS)
    data["sim"]["t_end"] = -1.0
    st = tmp_path / "st"
    code, _, err = cli(["sweep", write(tmp_path, data), "--store", st], capsys)
    assert code == 2 and "sim.t_end" in err and not st.exists()


# ------------------------------------------------------------ damaged files


def _alter(path: Path) -> None:
    """Change one value and rewrite a valid Parquet file with the same metadata:
    damage that no Parquet reader notices (only the checksum does)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    t = pq.read_table(path)
    col = t.column_names.index("e_1")
    v = t.column(col).to_numpy().copy()
    v[len(v) // 2] += 1e-6
    t = t.set_column(col, "e_1", pa.array(v)).replace_schema_metadata(t.schema.metadata)
    pq.write_table(t, path)


def test_damaged_files_found_skipped_and_rerun(tmp_path, capsys):
    spec = write(tmp_path, base(random={"samples": 5, "seed": 1, "params": {
        "plant.actual.m": {"relative_uniform": 0.2}}}))
    st = tmp_path / "st"
    code, _, err = cli(["sweep", spec, "--store", st, "--workers", "2"], capsys)
    assert code == 0, err
    store = Store(st)
    ids = store.run_ids()
    assert len(ids) == 5 and all(store.intact(r) for r in ids)
    original = {r: store.path_for(r).read_bytes() for r in ids}
    trunc, alt, gone, flip = ids[:4]
    # the faults: truncated, altered (still valid Parquet), deleted, bits flipped
    store.path_for(trunc).write_bytes(original[trunc][: len(original[trunc]) // 2])
    _alter(store.path_for(alt))
    store.path_for(gone).unlink()
    data = bytearray(original[flip])
    # in the middle of the last column's data (a fixed fraction of the file can land in
    # the Parquet footer's statistics, which hold no value a reader gets back)
    import pyarrow.parquet as pq

    meta = pq.ParquetFile(store.path_for(flip)).metadata
    chunk = meta.row_group(0).column(meta.num_columns - 1)
    data[chunk.data_page_offset + chunk.total_compressed_size // 2] ^= 0xFF
    store.path_for(flip).write_bytes(bytes(data))

    code, out, _ = cli(["store", "verify", "--store", st], capsys)
    assert code == 1
    assert f"{trunc}: unreadable run file" in out
    assert f"{alt}: altered run file" in out
    assert f"{gone}: in the catalog but its run file is missing" in out
    assert f"{flip}:" in out  # unreadable or altered, never passed over
    assert ids[4] not in out

    # report and figures: one warning line per damaged run, the rest reported
    figs = tmp_path / "figs"
    code, out, err = cli(["report", "--store", st, "--sweep", "rel", "--format", "json",
                          "--figures", figs], capsys)
    assert code == 0, err
    warnings = [ln for ln in err.splitlines() if ln.startswith("warning:")]
    assert len(warnings) == 4
    for rid in (trunc, alt, gone, flip):
        assert sum(rid in ln for ln in warnings) == 1
    listed = {r["run_id"] for r in json.loads(out)["runs"]}
    assert listed == {ids[4]}
    assert list(figs.iterdir())  # the sweep figures, from the intact run

    # rebuild keeps every intact run with its sweep, drops none
    code, _, _ = cli(["store", "rebuild", "--store", st], capsys)
    assert code == 0
    cat = store.catalog()
    assert list(cat["run_id"]) == [ids[4]] and list(cat["sweep"]) == ["rel"]

    # the skip-if-done check reruns the damaged points: files as first written
    code, out, err = cli(["sweep", spec, "--store", st, "--json"], capsys)
    assert code == 0, err
    assert json.loads(out)["counts"] == {"ok": 4, "cached": 1, "failed": 0, "diverged": 0}
    assert {r: store.path_for(r).read_bytes() for r in store.run_ids()} == original
    code, out, _ = cli(["store", "verify", "--store", st], capsys)
    assert code == 0 and out.strip() == "store ok"
    assert len(store.catalog()) == 5 and set(store.catalog()["sweep"]) == {"rel"}


def test_simulate_reruns_a_damaged_file(tmp_path, capsys):
    spec = tmp_path / "one.json"
    data = base(random=NEG_MASS)
    del data["sweep"]
    spec.write_text(json.dumps(data))
    st = tmp_path / "st"
    assert cli(["simulate", spec, "--store", st], capsys)[0] in (0, None)
    (rid,) = Store(st).run_ids()
    good = Store(st).path_for(rid).read_bytes()
    _alter(Store(st).path_for(rid))
    code, out, _ = cli(["simulate", spec, "--store", st, "--json"], capsys)
    assert code in (0, None) and json.loads(out)["runs"][0]["status"] == "ok"  # not 'cached'
    assert Store(st).path_for(rid).read_bytes() == good


def test_bit_flips_never_pass_unnoticed(tmp_path):
    """Flip one bit at 300 random places of a run file: each damaged file is
    either reported by damage() or reads back exactly as written."""
    import pyarrow.parquet as pq

    from fjrun.simulation import simulate
    from fjrun.spec import spec_from_dict

    data = base()
    del data["sweep"]
    store = Store(tmp_path / "st")
    r = simulate(spec_from_dict(data), store)
    path = store.path_for(r.run_id)
    clean = path.read_bytes()
    want = pq.read_table(path)
    rng = np.random.default_rng(0)
    found = silent_same = 0
    for pos in rng.integers(0, len(clean), 300):
        buf = bytearray(clean)
        buf[pos] ^= 1 << int(rng.integers(0, 8))
        path.write_bytes(bytes(buf))
        if store.damage(r.run_id) is not None:
            found += 1
            continue
        got = pq.read_table(path)  # reported intact: it must read back unchanged
        assert got.equals(want) and got.schema.metadata == want.schema.metadata, pos
        silent_same += 1
    assert found + silent_same == 300 and found > 150  # most bytes are content
    path.write_bytes(clean)
    assert store.intact(r.run_id)


def test_checksum_is_deterministic_and_covers_metadata(tmp_path):
    import pyarrow.parquet as pq

    from fjrun.simulation import simulate
    from fjrun.spec import spec_from_dict

    data = base()
    del data["sweep"]
    a, b = Store(tmp_path / "a"), Store(tmp_path / "b")
    ra = simulate(spec_from_dict(data), a)
    simulate(spec_from_dict(data), b)
    assert a.read_meta(ra.run_id)["checksum"] == b.read_meta(ra.run_id)["checksum"]
    assert a.read_meta(ra.run_id)["checksum"].startswith("blake2b:")
    path = a.path_for(ra.run_id)
    t = pq.read_table(path)
    kv = dict(t.schema.metadata)
    # a file of an earlier version (SHA-256 checksum) is verified with its own algorithm
    from fjrun.store import CHECKSUM_KEY, META_PREFIX, content_checksum

    cols = [(c, t.column(c).to_numpy()) for c in t.column_names]
    key = f"{META_PREFIX}{CHECKSUM_KEY}".encode()
    old = {**kv, key: json.dumps(content_checksum(cols, kv, "sha256")).encode()}
    assert json.loads(old[key]).startswith("sha256:")
    pq.write_table(t.replace_schema_metadata(old), path)
    assert a.damage(ra.run_id) is None
    cols[1] = (cols[1][0], cols[1][1] + 1e-9)
    bad = {**old, key: json.dumps(content_checksum(cols, kv, "sha256")).encode()}
    pq.write_table(t.replace_schema_metadata(bad), path)
    assert a.damage(ra.run_id).startswith("altered")
    unknown = {**kv, key: json.dumps("crc32:00000000").encode()}
    pq.write_table(t.replace_schema_metadata(unknown), path)
    assert a.damage(ra.run_id) == "altered: unknown checksum 'crc32:00000000'"
    # a metric changed in the metadata (the table untouched) is an alteration
    m = json.loads(kv[b"fjrun.metrics"])
    m["itae"] *= 0.5
    kv[b"fjrun.metrics"] = json.dumps(m, sort_keys=True).encode()
    pq.write_table(t.replace_schema_metadata(kv), path)
    assert a.damage(ra.run_id).startswith("altered")


# ------------------------------------------------------------ lost local workers


def test_killed_local_worker_loses_nothing(tmp_path):
    """kill -9 of one pool worker process mid-sweep (the OS killing it, say):
    the pool is replaced and every point is stored once."""
    psutil = pytest.importorskip("psutil")
    n = 24
    spec = write(tmp_path, base(random={"samples": n, "seed": 2, "params": {
        "plant.actual.m": {"relative_uniform": 0.2}}}))
    st = tmp_path / "st"
    proc = subprocess.Popen([*FJRUN, "sweep", str(spec), "--store", str(st), "--workers", "2",
                             "--json"], cwd=ROOT, text=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    killed = None
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None and killed is None:
        files = list((st / "runs").glob("*.parquet")) if (st / "runs").is_dir() else []
        if len(files) >= 2:
            workers = [c for c in psutil.Process(proc.pid).children(recursive=True)
                       if c.ppid() != proc.pid]  # children of the forkserver
            if workers:
                killed = workers[0].pid
                os.kill(killed, signal.SIGKILL)  # the fault
                break
        time.sleep(0.05)
    out, err = proc.communicate(timeout=240)
    assert killed is not None, "the sweep ended before a worker could be killed"
    assert proc.returncode == 0, err
    js = json.loads(out)
    assert js["counts"] == {"ok": n, "cached": 0, "failed": 0, "diverged": 0}
    store = Store(st)
    cat = store.catalog()
    _, pts = expand(json.loads(spec.read_text()))
    assert sorted(cat["run_id"]) == sorted(p.run_id for p in pts) == store.run_ids()
    assert cat["run_id"].is_unique and store.verify() == []
