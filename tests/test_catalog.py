"""The append-only catalog: segments in catalog.d/, upserts by run id, compaction.

Rows here are hand-made catalog rows (no simulation), so every test is fast."""

import json
import random

import pandas as pd
import pyarrow.parquet as pq
import pytest

import fjrun.store_catalog as catalog_mod
import fjrun.store_maintenance as maintenance_mod
from fjrun.errors import StoreError
from fjrun.store import Store


def row(i: int, status: str = "ok", **extra) -> dict:
    r = {"run_id": f"{i:016x}", "name": f"p{i}", "scenario": "s1", "controller": "dsc",
         "status": status, "reason": "" if status == "ok" else "boom",
         "path": f"runs/{i:016x}.parquet" if status == "ok" else "", "wall_time": 0.1,
         "method": "dopri5", "nfev": 10 + i, "sweep": "t", "source": "", "overrides": "",
         "point": "", "label": f"p{i}", "spec_json": json.dumps({"i": i, "pad": "x" * 200})}
    if status == "ok":
        r["itae"] = 1.0 + i
    r.update(extra)
    return r


def test_later_row_wins_across_segments_and_main(tmp_path):
    st = Store(tmp_path)
    st.record([row(1, "failed"), row(2)])  # compacted: catalog.parquet
    assert st.segments() == [] and len(pd.read_parquet(st.catalog_path)) == 2
    st.record([row(1)], compact=False)  # the failed row replaced by an ok row
    st.record([row(2, itae=7.5), row(3)], compact=False)
    assert len(st.segments()) == 2
    cat = st.catalog()
    assert list(cat["run_id"]) == [f"{i:016x}" for i in (1, 2, 3)]  # sorted, one row each
    assert list(cat["status"]) == ["ok"] * 3 and list(cat["itae"]) == [2.0, 7.5, 4.0]
    assert list(cat.columns[:3]) == ["run_id", "name", "scenario"]
    assert cat.columns[-1] == "spec_json"
    assert st.catalog_status() == dict(zip(cat["run_id"], cat["status"], strict=True))
    assert st.compact() == 2 and st.segments() == []
    pd.testing.assert_frame_equal(st.catalog(), cat)
    # readers without fjrun see the same rows in catalog.parquet alone
    disk = pd.read_parquet(st.catalog_path)
    assert list(disk["run_id"]) == list(cat["run_id"]) and list(disk["itae"]) == [2.0, 7.5, 4.0]


def test_annotate_after_compaction_and_a_later_record(tmp_path):
    st = Store(tmp_path)
    st.record([row(1), row(2)])
    st.annotate(f"{1:016x}", source="a.toml", overrides='["x=1"]')
    st.annotate("nope", source="b.toml")  # an unknown run id: nothing recorded
    cat = st.catalog().set_index("run_id")
    assert cat.loc[f"{1:016x}", "source"] == "a.toml" and cat.loc[f"{2:016x}", "source"] == ""
    assert cat.loc[f"{1:016x}", "itae"] == 2.0 and len(cat) == 2  # the rest of the row kept
    assert st.segments() == []  # annotate compacts, like record
    st.record([row(1, itae=9.0)], compact=False)  # a new row replaces the whole row
    assert st.catalog().set_index("run_id").loc[f"{1:016x}", "source"] == ""


def test_crash_between_replace_and_delete_duplicates_nothing(tmp_path, monkeypatch):
    st = Store(tmp_path)
    st.record([row(1), row(2)])
    st.record([row(1, itae=5.0)], compact=False)
    st.record([row(1, itae=6.0), row(3)], compact=False)
    kept = {p.name: p.read_bytes() for _, p in st.segments()}
    # the compaction is killed after catalog.parquet was replaced, before any delete
    monkeypatch.setattr(Store, "_delete_segments", lambda self, paths: None)
    st.compact()
    monkeypatch.undo()
    assert {p.name for _, p in st.segments()} == set(kept)
    cat = st.catalog()
    assert len(cat) == 3 and cat["run_id"].is_unique
    assert cat.set_index("run_id").loc[f"{1:016x}", "itae"] == 6.0
    # only the older one left (as if deleted out of order): catalog.parquet records
    # the sequence it merged up to, so the stale row must not win either
    oldest = sorted(kept)[0]
    for _, p in st.segments():
        if p.name != oldest:
            p.unlink()
    assert st.catalog().set_index("run_id").loc[f"{1:016x}", "itae"] == 6.0
    # a new segment sorts after the stale ones and wins; the next compaction deletes them
    st.record([row(1, itae=8.0)], compact=False)
    assert st.catalog().set_index("run_id").loc[f"{1:016x}", "itae"] == 8.0
    st.compact()
    assert st.segments() == [] and len(pd.read_parquet(st.catalog_path)) == 3
    assert pd.read_parquet(st.catalog_path).set_index("run_id").loc[f"{1:016x}", "itae"] == 8.0


def test_schema_unification_null_typed_and_missing_columns(tmp_path):
    st = Store(tmp_path)
    st.record([row(1)])  # method: str, nfev: int, itae: float
    # a failed-only batch: no metric columns, method None (null-typed in its segment)
    st.record([row(2, "failed", method=None), row(3, "failed", method=None)], compact=False)
    st.record([row(4, nfev=2.5, extra_metric=0.25)], compact=False)  # nfev float here
    seg_schema = pq.read_schema(st.segments()[0][1])
    assert str(seg_schema.field("method").type) == "null" and "itae" not in seg_schema.names
    cat = st.catalog()
    assert cat["itae"].isna().tolist() == [False, True, True, False]
    assert cat["method"].tolist()[0] == "dopri5" and cat["method"].isna().tolist()[1:3] == [True] * 2
    assert cat["nfev"].tolist() == [11.0, 12.0, 13.0, 2.5]
    st.compact()
    schema = pq.read_schema(st.catalog_path)
    assert "string" in str(schema.field("method").type) and "extra_metric" in schema.names
    assert schema.names[-1] == "spec_json"
    pd.testing.assert_frame_equal(st.catalog(), cat)


def test_corrupt_segment_found_by_verify_and_dropped_by_rebuild(tmp_path):
    st = Store(tmp_path)
    st.record([row(1, "failed")])
    st.record([row(2, "failed")], compact=False)
    seg = st.segments()[0][1]
    seg.write_bytes(b"PAR1 not a parquet file")
    name = f"catalog.d/{seg.name}"
    with pytest.raises(StoreError, match=f"{name} is unreadable.*fjrun store rebuild"):
        st.catalog()
    problems = st.verify()
    assert [p for p in problems if name in p] == [p for p in problems if "catalog" in p]
    assert len([p for p in problems if name in p]) == 1
    assert "unreadable catalog segment" in problems[0]
    st.rebuild()  # the readable rows kept, the damaged segment gone
    assert st.segments() == [] and list(st.catalog()["run_id"]) == [f"{1:016x}"]
    assert st.verify() == []


def test_compaction_streams_row_groups_and_matches_a_model(tmp_path, monkeypatch):
    """Random upserts, with and without compaction, against a dict that keeps the
    last row of each run id; the compaction writes row groups of COMPACT_ROWS."""
    monkeypatch.setattr(maintenance_mod, "COMPACT_ROWS", 7)
    monkeypatch.setattr(catalog_mod, "MAX_SEGMENTS", 5)
    rng = random.Random(5)
    st = Store(tmp_path)
    model: dict[str, dict] = {}
    for step in range(25):
        batch = [row(rng.randrange(60), rng.choice(["ok", "ok", "failed"]),
                     itae=float(step)) for _ in range(rng.randrange(1, 6))]
        for r in batch:
            model[r["run_id"]] = r
        st.record(batch, compact=rng.random() < 0.2)
        assert len(st.segments()) < 5  # compacted once MAX_SEGMENTS wait
        cat = st.catalog()
        assert list(cat["run_id"]) == sorted(model)
        assert list(cat["status"]) == [model[k]["status"] for k in sorted(model)]
        assert list(cat["itae"]) == [model[k]["itae"] for k in sorted(model)]
    st.compact()
    f = pq.ParquetFile(st.catalog_path)
    assert f.metadata.num_row_groups == -(-len(model) // 7)
    assert list(pd.read_parquet(st.catalog_path)["run_id"]) == sorted(model)


def test_segments_threshold_by_rows(tmp_path, monkeypatch):
    monkeypatch.setattr(catalog_mod, "MAX_SEGMENT_ROWS", 10)
    st = Store(tmp_path)
    st.record([row(i) for i in range(6)], compact=False)
    assert len(st.segments()) == 1
    st.record([row(i) for i in range(6, 12)], compact=False)  # 12 rows waiting: merged
    assert st.segments() == [] and len(pd.read_parquet(st.catalog_path)) == 12


def test_external_readers_of_a_catalog_with_segments(tmp_path):
    """The pandas and DuckDB queries docs/reliability.md gives for a running sweep."""
    import glob

    duckdb = pytest.importorskip("duckdb")
    st = Store(tmp_path)
    st.record([row(1), row(2, "failed")])
    st.record([row(2), row(3)], compact=False)
    st.record([row(3, itae=0.5)], compact=False)
    want = st.catalog()
    S = str(tmp_path)
    parts = [f"{S}/catalog.parquet", *sorted(glob.glob(f"{S}/catalog.d/*.parquet"))]
    df = pd.concat([pd.read_parquet(p) for p in parts]).drop_duplicates("run_id", keep="last")
    df = df.sort_values("run_id")
    assert list(df["run_id"]) == list(want["run_id"]) and list(df["itae"]) == list(want["itae"])
    got = duckdb.sql(
        f"SELECT * EXCLUDE (filename) FROM read_parquet(['{S}/catalog.parquet', "
        f"'{S}/catalog.d/*.parquet'], union_by_name = true, filename = true) "
        "QUALIFY row_number() OVER (PARTITION BY run_id ORDER BY "
        "filename LIKE '%catalog.d%' DESC, filename DESC) = 1 ORDER BY run_id").df()
    assert list(got["run_id"]) == list(want["run_id"])
    assert list(got["itae"]) == list(want["itae"]) and list(got["status"]) == ["ok"] * 3


def test_store_compact_command(tmp_path, capsys):
    from fjrun.cli import main

    def cli(*args):
        with pytest.raises(SystemExit) as exc:
            main([str(a) for a in args])
        out = capsys.readouterr()
        return exc.value.code, out.out, out.err

    st = Store(tmp_path / "st")
    st.record([row(1)], compact=False)
    st.record([row(2)], compact=False)
    code, out, _ = cli("store", "compact", "--store", st.root)
    assert code == 0 and "2 segment(s) merged" in out
    assert st.segments() == [] and len(pd.read_parquet(st.catalog_path)) == 2
    code, out, _ = cli("store", "compact", "--store", st.root)
    assert code == 0 and "0 segment(s) merged" in out
    code, _, err = cli("store", "compact", "--store", tmp_path / "nope")
    assert code == 2 and "no such store folder" in err and "Traceback" not in err
