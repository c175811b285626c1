"""The results store's catalog: one row per run, appended as segments in
``catalog.d/`` and read with ``catalog.parquet`` (fjrun.store)."""

from __future__ import annotations

import datetime as _dt
import json
import os
from pathlib import Path
from typing import Any

from fjrun._version import __version__
from fjrun.errors import StoreError
from fjrun.store_files import (
    STORED,
    _atomic_write,
    _fsync_dir,
    _stored_status,
    check_provenance,
    git_commit,
    reading_of,
)

CATALOG_BASE = (
    "run_id", "name", "scenario", "controller", "reading", "status", "reason", "path",
    "fjrun_version", "git_commit", "created", "wall_time", "method", "nfev", "sweep",
    "label", "source", "overrides", "point", "timeseries",
)


# catalog segments (see Store.record): compact once this many are waiting, or this
# many rows; a compaction writes row groups of COMPACT_ROWS rows (fjrun.store_maintenance)
CATALOG_SEQ_KEY = b"fjrun.catalog_seq"
MAX_SEGMENTS = 64
MAX_SEGMENT_ROWS = 2000


def _column_order(names) -> list[str]:
    """Catalog column order: CATALOG_BASE, the others sorted, spec_json last."""
    names = list(names)
    cols = [c for c in CATALOG_BASE if c in names]
    rest = sorted(c for c in names if c not in cols and c != "spec_json")
    return cols + rest + (["spec_json"] if "spec_json" in names else [])


def _ordered_frame(df):
    """``df`` in catalog order: columns by _column_order, rows by run id."""
    df = df[_column_order(df.columns)]
    return df.sort_values("run_id", kind="stable").reset_index(drop=True)


def _unified(schemas):
    """One schema for catalog parts whose columns differ (a column missing from a
    part, or null-typed there because every value was None, takes the other
    parts' type; int and float merge to float); pandas metadata dropped."""
    import pyarrow as pa

    return pa.unify_schemas([s.remove_metadata() for s in schemas],
                            promote_options="permissive")


def _ordered_schema(schema):
    import pyarrow as pa

    return pa.schema([schema.field(n) for n in _column_order(schema.names)])


def _conform(table, schema):
    """``table`` with ``schema``'s columns, in its order: cast, or all null when absent."""
    import pyarrow as pa

    n = table.num_rows
    cols = [table.column(f.name).cast(f.type) if f.name in table.column_names
            else pa.nulls(n, f.type) for f in schema]
    return pa.Table.from_arrays(cols, schema=schema)


def rows_table(rows: list[dict[str, Any]]):
    """Catalog rows as one Arrow table, as pandas would make it, without importing it:
    the last row of each run id, in run id order; columns in order of first
    appearance; a value a row lacks, None and a float NaN are null; text is
    ``large_string``, whole numbers int64 (float64 where a row has a float or none),
    and a column of nulls only is of null type."""
    import math

    import pyarrow as pa

    from fjrun.arrow import from_values

    last = {row["run_id"]: row for row in rows}
    ordered = [last[k] for k in sorted(last)]
    names = list(dict.fromkeys(k for row in rows for k in row))
    columns = []
    for name in names:
        values = [row.get(name) for row in ordered]
        values = [None if isinstance(v, float) and math.isnan(v) else v for v in values]
        kinds = {type(v) for v in values if v is not None}
        if kinds and kinds <= {int, float} and (float in kinds or None in values):
            values = [None if v is None else float(v) for v in values]
            kinds = {float}
        if len(kinds) == 1 and next(iter(kinds)) in (str, int, float, bool):
            columns.append(from_values(values, kinds.pop()))
        elif not kinds:
            columns.append(from_values(values, None))
        else:  # mixed or other kinds: Arrow's own inference
            columns.append(pa.array(values))
    return pa.Table.from_arrays(columns, names=names)


class Catalog:
    """Store methods of the catalog (mixed into :class:`fjrun.store.Store`)."""

    def catalog_row(self, result, status: str | None = None, reason: str = "") -> dict[str, Any]:
        """The catalog row of a run (spec fields, metrics, status, provenance), not recorded."""
        from fjrun.spec import resolved_dict

        if status is None:  # a diverged run keeps its file and its status
            status = _stored_status(result)
        return self._row(
            resolved_dict(result.spec), result.run_id, status, reason,
            metrics=result.metrics, stats=result.stats, wall_time=result.wall_time,
        )

    def _row(self, spec_dict, rid, status, reason, metrics=None, stats=None, wall_time=None):
        row: dict[str, Any] = {
            "run_id": rid,
            "name": spec_dict.get("name"),
            "scenario": spec_dict.get("scenario"),
            "controller": spec_dict.get("controller", {}).get("kind"),
            "reading": reading_of(spec_dict),
            "status": status,
            "reason": reason,
            "path": str(Path("runs") / f"{rid}.parquet") if status in STORED else "",
            "fjrun_version": __version__,
            "git_commit": git_commit() or "",
            "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "wall_time": float(wall_time) if wall_time is not None else float("nan"),
            "method": (stats or {}).get("method", spec_dict.get("sim", {}).get("method")),
            "nfev": int((stats or {}).get("nfev", -1)),
            "sweep": spec_dict.get("_sweep", ""),
            "label": spec_dict.get("name"),
            "source": "",
            "overrides": "",
            "point": "",
            "timeseries": "full" if status == "ok" else "",
            "spec_json": json.dumps(spec_dict, sort_keys=True),
        }
        for key, value in (metrics or {}).items():
            row[key] = float(value)
        return row

    # ----------------------------------------------------------- catalog
    # The catalog is catalog.parquet plus the segments in catalog.d/, one small
    # Parquet file per record() call, named <sequence>-<pid>-<random>.parquet. A
    # later row for a run id supersedes an earlier one: catalog.parquet first, then
    # the segments by sequence. catalog.parquet records (fjrun.catalog_seq) the
    # highest sequence merged into it; a segment at or below it is already merged
    # (left by a compaction killed between its rename and its deletes) and is
    # ignored by readers and deleted by the next compaction.
    @property
    def segments_dir(self) -> Path:
        """The folder of the catalog segments not yet compacted, ``<root>/catalog.d``."""
        return self.root / "catalog.d"

    def segments(self) -> list[tuple[int, Path]]:
        """The catalog segments present, as (sequence, path), oldest first."""
        if not self.segments_dir.is_dir():
            return []
        found = []
        for p in self.segments_dir.glob("*.parquet"):
            head = p.name.split("-", 1)[0]
            if not p.name.startswith(".") and head.isdigit():
                found.append((int(head), p))
        return sorted(found)

    def _merged_seq(self) -> int:
        """The highest segment sequence merged into catalog.parquet (0: none)."""
        import pyarrow.parquet as pq

        try:
            meta = pq.read_schema(self.catalog_path).metadata or {}
        except FileNotFoundError:
            return 0
        except Exception:  # noqa: BLE001 - an unreadable catalog: readers report it
            return 0
        try:
            return int(meta.get(CATALOG_SEQ_KEY, b"0"))
        except ValueError:
            return 0

    def _live_segments(self) -> list[tuple[int, Path]]:
        """The segments not yet merged into catalog.parquet, oldest first."""
        merged = self._merged_seq()
        return [(q, p) for q, p in self.segments() if q > merged]

    def annotate(self, run_id: str, **columns: Any) -> None:
        """Set provenance columns (``source``: spec file; ``overrides``: the --set
        strings as a JSON list; ``point``: a sweep point's values as JSON; ``label``)
        of one catalog row. Provenance lives in the catalog, not in the run id: the
        same resolved spec is the same run whichever file or --set produced it (the
        latest provenance recorded wins). The row is recorded again with the new
        values (a segment superseding the old row), then the catalog compacted."""
        check_provenance(columns)
        with self._lock():
            row = self._current_row(run_id)
            if row is None:
                return
            row.update(columns)
            self._append([row])
            self._compact_locked()

    def _current_row(self, run_id: str) -> dict[str, Any] | None:
        """The catalog's row for ``run_id`` (the latest recorded), read from the
        newest part that holds it (row groups skipped by their statistics)."""
        import pyarrow.parquet as pq

        from fjrun.arrow import strings

        parts = [p for _, p in reversed(self._live_segments())]
        if self.catalog_path.is_file():
            parts.append(self.catalog_path)
        for path in parts:
            try:
                with pq.ParquetFile(path) as pf:
                    col = pf.schema_arrow.get_field_index("run_id")
                    for g in reversed(range(pf.num_row_groups)):
                        st = pf.metadata.row_group(g).column(col).statistics
                        if st is not None and st.has_min_max and not (
                                st.min <= run_id <= st.max):
                            continue  # not in this row group
                        t = pf.read_row_group(g, use_threads=False)
                        ids = strings(t.column("run_id"))
                        if run_id in ids:
                            k = len(ids) - 1 - ids[::-1].index(run_id)
                            return {name: t.column(name)[k].as_py() for name in t.column_names}
            except Exception as exc:  # noqa: BLE001 - corrupt part
                raise self._unreadable(path, exc) from exc
        return None

    def record_failure(self, spec, run_id: str, reason: str) -> None:
        """Record a catalog row with status ``failed`` and ``reason`` for a run with no file."""
        from fjrun.spec import resolved_dict

        self.record([self._row(resolved_dict(spec), run_id, "failed", reason)])

    def record(self, rows: list[dict[str, Any]], *, compact: bool = True) -> None:
        """Upsert catalog rows by run id, under the store lock: the rows are written
        as one new segment (atomic; the catalog is not read), and then, with
        ``compact`` (the default) or once the segments pass MAX_SEGMENTS or
        MAX_SEGMENT_ROWS, merged into catalog.parquet (:meth:`compact`). A sweep
        records with ``compact=False`` and compacts when it ends."""
        if not rows:
            return
        with self._lock():
            self._append(rows)
            if compact or self._segments_full():
                self._compact_locked()

    def _append(self, rows: list[dict[str, Any]]) -> Path:
        """Write ``rows`` as the next segment (call under the store lock)."""
        import secrets

        import pyarrow.parquet as pq

        table = rows_table(rows)
        seq = max([self._merged_seq(), *(q for q, _ in self.segments())]) + 1
        if not self.segments_dir.is_dir():
            self.segments_dir.mkdir(exist_ok=True)
            _fsync_dir(self.root)
        path = self.segments_dir / f"{seq:012d}-{os.getpid()}-{secrets.token_hex(4)}.parquet"
        _atomic_write(path, lambda tmp: pq.write_table(table, tmp, compression="zstd"))
        return path

    def _segments_full(self) -> bool:
        import pyarrow.parquet as pq

        live = [p for _, p in self._live_segments()]
        if len(live) >= MAX_SEGMENTS:
            return True
        rows = 0
        for p in live:
            try:
                rows += pq.read_metadata(p).num_rows
            except Exception:  # noqa: BLE001 - a corrupt segment: compaction reports it
                return True
        return rows >= MAX_SEGMENT_ROWS

    def _delete_segments(self, paths: list[Path]) -> None:
        for p in paths:
            p.unlink(missing_ok=True)
        if paths:
            _fsync_dir(self.segments_dir)

    def _unreadable(self, path: Path, exc: BaseException) -> StoreError:
        name = path.relative_to(self.root).as_posix()
        return StoreError(
            f"--store {self.root}: {name} is unreadable ({type(exc).__name__}); "
            "run 'fjrun store rebuild' (the run files are intact)")

    def _write_catalog(self, df, seq: int = 0) -> None:
        """Replace catalog.parquet by ``df`` (columns and rows ordered as every
        catalog is), recording ``seq`` as the highest segment merged into it."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        df = _ordered_frame(df)
        table = pa.Table.from_pandas(df, preserve_index=False)
        table = table.replace_schema_metadata(
            {**(table.schema.metadata or {}), CATALOG_SEQ_KEY: str(seq).encode()})
        _atomic_write(self.catalog_path, lambda tmp: pq.write_table(table, tmp))

    # ----------------------------------------------------------- reading
    def _read_parts(self, columns=None, bad: list | None = None) -> tuple[list, bool]:
        """The catalog's parts as Arrow tables, oldest first (catalog.parquet, then
        the live segments), read as one consistent snapshot without the lock (a
        compaction meanwhile: read again); and whether catalog.parquet is among
        them. ``columns``: only these (those a part has). A segment that cannot
        be read is appended to ``bad`` as (path, reason) and skipped, or, without
        ``bad``, raises :class:`StoreError` naming it."""
        import pyarrow.parquet as pq

        def read(path):
            if columns is None:
                return pq.read_table(path)
            have = set(pq.read_schema(path).names)
            return pq.read_table(path, columns=[c for c in columns if c in have])

        def stamp():
            try:
                st = self.catalog_path.stat()
            except FileNotFoundError:
                return None
            return (st.st_ino, st.st_mtime_ns, st.st_size)

        for _ in range(50):
            before = stamp()
            tables, skipped, vanished = [], [], False
            if before is not None:
                try:
                    tables.append(read(self.catalog_path))
                except FileNotFoundError:
                    continue
                except Exception as exc:  # noqa: BLE001 - corrupt or foreign file
                    raise self._unreadable(self.catalog_path, exc) from exc
            merged = self._merged_seq() if before is not None else 0
            for q, path in self.segments():
                if q <= merged:
                    continue
                try:
                    tables.append(read(path))
                except FileNotFoundError:
                    vanished = True
                    break
                except Exception as exc:  # noqa: BLE001 - a damaged segment
                    if bad is None:
                        raise self._unreadable(path, exc) from exc
                    why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                    skipped.append((path, why[:120]))
            if not vanished and stamp() == before:
                if bad is not None:
                    bad.extend(skipped)
                return tables, before is not None
        raise StoreError(f"--store {self.root}: the catalog kept changing while read; "
                         "try again")

    def catalog(self, bad: list | None = None):
        """The catalog as a DataFrame (empty if there is none yet): catalog.parquet
        and the segments not yet compacted into it, the latest row of each run id,
        sorted by run id. ``bad``: see :meth:`_read_parts`."""
        import pandas as pd
        import pyarrow as pa

        tables, with_main = self._read_parts(bad=bad)
        if not tables:
            return pd.DataFrame(columns=list(CATALOG_BASE))
        if len(tables) == 1 and with_main:
            return tables[0].to_pandas()  # compacted: the file as pandas reads it
        schema = _unified([t.schema for t in tables])
        df = pa.concat_tables([_conform(t, schema) for t in tables]).to_pandas()
        return _ordered_frame(df.drop_duplicates("run_id", keep="last"))

    def catalog_status(self) -> dict[str, str]:
        """run id -> status of every catalog row, reading only those two columns
        (what a sweep needs to know which runs are listed)."""
        tables, _ = self._read_parts(columns=["run_id", "status"])
        out: dict[str, str] = {}
        for t in tables:
            if "run_id" not in t.column_names:
                continue
            ids = t.column("run_id").to_pylist()
            status = (t.column("status").to_pylist() if "status" in t.column_names
                      else [None] * len(ids))
            out.update(zip(ids, status, strict=True))
        return out
