"""The store's publish, verified directly: a run file (and the catalog) is written
to a hidden temp file in the same folder, fsynced, and renamed onto its name, so a
reader sees either nothing or the complete file, never a partial one."""

import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import spec_dict

from fjrun.errors import StoreWriteError
from fjrun.simulation import simulate
from fjrun.spec import spec_from_dict
from fjrun.store import Store


@pytest.fixture(scope="module")
def result():
    return simulate(spec_from_dict(spec_dict("dsc"), ["sim.t_end=0.2"]))


def _fd_path(fd):
    return os.readlink(f"/proc/self/fd/{fd}")


@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="needs /proc (Linux)")
def test_publish_is_fsync_then_rename_within_the_store_folder(tmp_path, monkeypatch, result):
    import pyarrow.parquet as pq

    store = Store(tmp_path / "st")
    target = store.path_for(result.run_id)
    events = []
    real_replace, real_fsync, real_write = os.replace, os.fsync, pq.write_table

    def write_table(table, where, **kw):
        # while the run's temp file is written, nothing is visible under the run's name
        # (the catalog, written after the run, goes through write_table too)
        is_run = Path(str(where)).parent == store.runs_dir
        if is_run:
            assert not target.exists() and store.run_ids() == []
        real_write(table, where, **kw)
        if is_run:
            assert not target.exists() and store.run_ids() == []

    def fsync(fd):
        events.append(("fsync", _fd_path(fd), os.fstat(fd).st_ino))
        return real_fsync(fd)

    def replace(src, dst):
        src, dst = Path(src), Path(dst)
        events.append(("replace", str(src), str(dst), src.stat().st_ino))
        assert src.parent == dst.parent, (src, dst)  # same folder: an atomic rename
        assert src.name.startswith(".tmp-")  # hidden from run_ids and the catalog rebuild
        if dst == target:
            assert not dst.exists() and store.run_ids() == []
            # the file about to appear is already complete: the whole table reads back
            back = pd.read_parquet(src)
            pd.testing.assert_frame_equal(back, result.timeseries, check_exact=True)
        return real_replace(src, dst)

    def no_rename(*a, **k):
        raise AssertionError("publish must use os.replace")

    monkeypatch.setattr(pq, "write_table", write_table)
    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    monkeypatch.setattr(os, "rename", no_rename)
    open_fds = set(os.listdir("/proc/self/fd"))
    path = store.write(result)
    assert Path(path) == target
    assert set(os.listdir("/proc/self/fd")) <= open_fds  # every descriptor it opened is closed
    umask = os.umask(0o022)
    os.umask(umask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~umask  # what open() would give, not 0600

    reps = [e for e in events if e[0] == "replace"]
    # the run file, the catalog segment with its row, the compacted catalog
    assert [Path(e[2]) for e in reps][0::2] == [target, store.catalog_path]
    assert len(reps) == 3 and Path(reps[1][2]).parent == store.segments_dir
    assert store.segments() == []  # merged, then deleted
    for rep in reps:
        k = events.index(rep)
        tmp, ino = rep[1], rep[3]
        # the temp file's data was fsynced before the rename ...
        assert any(e[0] == "fsync" and e[1] == tmp and e[2] == ino for e in events[:k]), events
        # ... and its folder after it (the rename itself is durable)
        folder = str(Path(rep[2]).parent)
        assert any(e[0] == "fsync" and e[1] == folder for e in events[k + 1 :]), events
    # the file under the final name is the renamed temp file itself (same inode), not a copy
    assert target.stat().st_ino == reps[0][3]
    assert not [p for p in store.root.rglob(".tmp-*")]
    assert store.run_ids() == [result.run_id] and store.verify() == []


def test_failure_mid_write_leaves_nothing(tmp_path, monkeypatch, result):
    import pyarrow.parquet as pq

    store = Store(tmp_path / "st")

    def half_written(table, where, **kw):
        Path(where).write_bytes(b"PAR1 partial")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(pq, "write_table", half_written)
    with pytest.raises(StoreWriteError, match="nothing was stored"):
        store.write(result)
    assert list(store.runs_dir.iterdir()) == []  # no run file, no temp file
    assert not store.catalog_path.exists()


@pytest.mark.parametrize("exc", [KeyboardInterrupt, OSError])
def test_interrupted_overwrite_keeps_the_old_file(tmp_path, monkeypatch, result, exc):
    store = Store(tmp_path / "st")
    store.write(result)
    target = store.path_for(result.run_id)
    before = target.read_bytes()
    ino = target.stat().st_ino
    real_replace = os.replace
    calls = []

    def replace(src, dst):
        calls.append((src, dst))
        # until the rename, the old file is there, complete
        assert Path(dst).read_bytes() == before
        raise exc("interrupted at the rename")

    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises((KeyboardInterrupt, Exception)):
        store.write(result, catalog=False)
    monkeypatch.setattr(os, "replace", real_replace)
    assert len(calls) == 1
    assert target.read_bytes() == before and target.stat().st_ino == ino
    assert sorted(p.name for p in store.runs_dir.iterdir()) == [target.name]  # temp removed
    np.testing.assert_array_equal(store.read_table(result.run_id)["e_1"],
                                  result.timeseries["e_1"])
