"""Store maintenance: orphan temp files, write failures."""

import os
import time

import pytest
from conftest import spec_dict

from fjrun.errors import StoreWriteError
from fjrun.simulation import simulate
from fjrun.spec import spec_from_dict
from fjrun.store import STALE_TEMP_SECONDS, Store


def test_rebuild_removes_only_stale_temp_files(store_dir):
    st = Store(store_dir)
    old = st.runs_dir / ".tmp-abc-123.parquet"
    fresh = st.runs_dir / ".tmp-def-456.parquet"
    old.write_bytes(b"partial")
    fresh.write_bytes(b"in progress")
    past = time.time() - STALE_TEMP_SECONDS - 10
    os.utime(old, (past, past))
    assert [p.name for p in st.stale_temp_files()] == [old.name]
    assert any(old.name in p for p in st.verify())
    st.rebuild()
    assert not old.exists() and fresh.exists()  # a live writer's file is left alone
    assert st.verify() == []


def test_write_failure_is_a_clean_run_error(store_dir, monkeypatch):
    import pyarrow.parquet as pq

    def full_disk(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(pq, "write_table", full_disk)
    spec = spec_from_dict(spec_dict("dsc"), ["sim.t_end=0.2"])
    with pytest.raises(StoreWriteError, match="No space left on device"):
        simulate(spec, store_dir)
    assert list(Store(store_dir).runs_dir.iterdir()) == []
