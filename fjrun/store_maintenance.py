"""The results store's maintenance: compaction of the catalog segments, checks
of the run files (damage, verify) and the catalog's rebuild (fjrun.store)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from fjrun.store_catalog import (
    CATALOG_BASE,
    CATALOG_SEQ_KEY,
    _conform,
    _ordered_schema,
    _unified,
)
from fjrun.store_files import (
    CHECKSUM_ALGORITHMS,
    CHECKSUM_KEY,
    META_PREFIX,
    PROVENANCE,
    STALE_TEMP_SECONDS,
    STORED,
    _atomic_write,
    content_checksum,
)

COMPACT_ROWS = 1000  # rows per row group of a compaction (fjrun.store_catalog's limits)


# columns a run file does not hold: a rebuild takes them from the old catalog row
CATALOG_ONLY = ("sweep", "created", "wall_time")


def _keep_catalog_only_columns(rows: list[dict[str, Any]], old) -> list[dict[str, Any]]:
    """``rows`` (rebuilt from run files) with the old catalog's ok row values for
    the catalog-only columns and for any column the rebuilt row lacks."""
    if not len(old) or "run_id" not in old:
        return rows
    prev = old[old["status"] == "ok"].drop_duplicates("run_id", keep="last").set_index("run_id")
    out = []
    for row in rows:
        if row["run_id"] in prev.index:
            before = prev.loc[row["run_id"]].to_dict()
            row = {**row, **{k: v for k, v in before.items()
                             if k in CATALOG_ONLY or k not in row}}
        out.append(row)
    return out


class Maintenance:
    """Store methods of maintenance (mixed into :class:`fjrun.store.Store`)."""

    def compact(self) -> int:
        """Merge the catalog segments into catalog.parquet, under the store lock;
        returns the number of segments merged. Streams: only the run_id columns are
        read whole (to find each run id's latest row); the rows themselves go
        through in row groups of COMPACT_ROWS, so memory does not grow with the
        catalog (see docs/reliability.md). catalog.parquet is replaced atomically,
        then the merged segments are deleted."""
        with self._lock():
            return self._compact_locked()

    def _compact_locked(self) -> int:
        """:meth:`compact` under the lock held. Longer than 80 lines on purpose: the
        open Parquet files, the row-group cache and the atomic replace share one
        ``try``/``finally`` that closes every file, clearer in one place than split."""
        import numpy as np
        import pyarrow as pa
        import pyarrow.parquet as pq

        from fjrun.arrow import from_numpy, last_of_each

        merged = self._merged_seq()
        segs = self.segments()
        live = [(q, p) for q, p in segs if q > merged]
        if not live:
            self._delete_segments([p for _, p in segs])
            return 0
        parts = ([self.catalog_path] if self.catalog_path.is_file() else []) + [
            p for _, p in live]
        files, id_cols = [], []
        try:
            for path in parts:
                try:
                    files.append(pq.ParquetFile(path))
                    ids = files[-1].read(columns=["run_id"], use_threads=False)
                    id_cols.append(ids.column("run_id"))
                except Exception as exc:  # noqa: BLE001 - corrupt part
                    raise self._unreadable(path, exc) from exc
            offsets = np.cumsum([0] + [len(c) for c in id_cols])
            # each run id's last row (parts in order, rows in order), in run id order;
            # in Arrow: about 50 bytes a row, no Python object per row
            ids = pa.concat_arrays([chunk for c in id_cols
                                    for chunk in c.cast(pa.large_string()).chunks])
            del id_cols
            win = last_of_each(ids)
            del ids
            part_of = np.searchsorted(offsets, win, side="right") - 1
            row_of = win - offsets[part_of]
            del win
            schema = _ordered_schema(_unified([f.schema_arrow for f in files]))
            schema = schema.with_metadata({CATALOG_SEQ_KEY: str(live[-1][0]).encode()})
            main = 0 if self.catalog_path in parts else None
            seg_tables: dict[int, Any] = {}
            starts = None
            if main is not None:
                md = files[0].metadata
                starts = np.cumsum([0] + [md.row_group(i).num_rows
                                          for i in range(md.num_row_groups)])

            # single-threaded reads: reader threads each keep a malloc arena, which
            # grew the driver's peak RSS by about 25 MiB more over 30 000 rows (measured)
            def write(tmp) -> None:
                cache: dict[int, Any] = {}
                with pq.ParquetWriter(tmp, schema, compression="zstd") as writer:
                    for c in range(0, len(part_of), COMPACT_ROWS):
                        pk, rk = part_of[c:c + COMPACT_ROWS], row_of[c:c + COMPACT_ROWS]
                        pieces, pos = [], []
                        for k in np.unique(pk):
                            at = np.nonzero(pk == k)[0]
                            rows = rk[at]
                            if k == main:
                                rg = np.searchsorted(starts, rows, side="right") - 1
                                need = set(np.unique(rg).tolist())
                                for g in list(cache):
                                    if g not in need:
                                        del cache[g]
                                for g in sorted(need):
                                    if g not in cache:
                                        cache[g] = _conform(
                                            files[0].read_row_group(g, use_threads=False), schema)
                                    m = rg == g
                                    pieces.append(cache[g].take(from_numpy(rows[m] - starts[g])))
                                    pos.append(at[m])
                            else:
                                if k not in seg_tables:
                                    seg_tables[k] = _conform(files[k].read(use_threads=False), schema)
                                pieces.append(seg_tables[k].take(from_numpy(rows)))
                                pos.append(at)
                        chunk = pa.concat_tables(pieces)
                        order = np.argsort(np.concatenate(pos), kind="stable")
                        writer.write_table(chunk.take(from_numpy(order)),
                                           row_group_size=COMPACT_ROWS)

            _atomic_write(self.catalog_path, write)
        finally:
            for f in files:
                f.close()
        # a crash here leaves merged segments at or below fjrun.catalog_seq: ignored
        self._delete_segments([p for _, p in segs])
        return len(live)

    def damage(self, run_id: str) -> str | None:
        """Why the run file of ``run_id`` cannot be trusted, or None when it is intact:
        'missing', 'unreadable: truncated or corrupt (...)' or 'altered: ...'.
        Reads the whole file. A file written before fjrun stored checksums (no
        ``fjrun.checksum``) counts as intact when it reads."""
        import pyarrow.parquet as pq

        from fjrun.arrow import to_numpy

        path = self.path_for(run_id)
        if not path.is_file():
            return "missing"
        try:
            table = pq.read_table(path)
            kv = table.schema.metadata or {}
            stored = kv.get(f"{META_PREFIX}{CHECKSUM_KEY}".encode())
            if stored is None:
                return None
            foreign = [k for k in kv if not k.startswith(META_PREFIX.encode())]
            if foreign:  # fjrun writes only fjrun.* keys (pyarrow's own schema key is not kept)
                return f"altered: metadata key {foreign[0][:40]!r} that fjrun does not write"
            stored = json.loads(stored)
            algorithm = stored.split(":", 1)[0] if isinstance(stored, str) else ""
            if algorithm not in CHECKSUM_ALGORITHMS:
                return f"altered: unknown checksum {str(stored)[:40]!r}"
            columns = [(name, to_numpy(table.column(name))) for name in table.column_names]
            again = content_checksum(columns, kv, algorithm)
        except Exception as exc:  # noqa: BLE001 - any read failure is damage
            why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            return f"unreadable: truncated or corrupt ({why[:120]})"
        if stored != again:
            return "altered: contents do not match the checksum stored with them"
        return None

    def intact(self, run_id: str) -> bool:
        """True when the run file is present, reads, and its checksum matches: the
        skip-if-done test (a damaged file is run again and replaced)."""
        return self.damage(run_id) is None

    def drop_damaged(self, cat, warn=None):
        """``cat`` without its ok rows whose run file is missing or damaged; calls
        ``warn(line)`` once per such run (default: a line on stderr)."""
        import sys

        if not len(cat) or "status" not in cat:
            return cat
        if warn is None:
            def warn(line: str) -> None:
                print(line, file=sys.stderr)
        bad = []
        for rid in cat.loc[cat["status"] == "ok", "run_id"]:
            why = self.damage(rid)
            if why is not None:
                bad.append(rid)
                warn(f"warning: run {rid}: run file {why}; skipped (rerun its spec or "
                     "sweep to replace it, see 'fjrun store verify')")
        return cat[~cat["run_id"].isin(bad)] if bad else cat

    # ------------------------------------------------------ maintenance
    def stale_temp_files(self, older_than: float = STALE_TEMP_SECONDS) -> list[Path]:
        """Temp files left by a writer killed mid-write (never counted as runs)."""
        import time

        now = time.time()
        found = []
        for folder in (self.root, self.runs_dir, self.segments_dir):
            if folder.is_dir():
                for p in folder.glob(".tmp-*"):
                    try:
                        if now - p.stat().st_mtime > older_than:
                            found.append(p)
                    except OSError:
                        continue
        return sorted(found)

    def rebuild(self) -> int:
        """Rebuild the catalog from the run files and remove temp files older than
        STALE_TEMP_SECONDS left by killed writers. Returns the runs listed.

        Every intact run file (see :meth:`damage`) gets a row from its metadata;
        the columns a file does not hold (``sweep``, ``created``, ``wall_time`` and
        any other catalog-only column) are kept from the old catalog's row when
        it can be read, so a rebuild loses neither a readable run nor its sweep.
        Failed rows are kept; damaged files are left for ``fjrun store verify``
        to report (not listed as ok)."""
        import pandas as pd

        for p in self.stale_temp_files():
            p.unlink(missing_ok=True)
        rows = []
        for rid in self.run_ids():
            if self.damage(rid) is not None:
                continue  # verify reports it; a rerun of its point replaces it
            try:
                meta = self.read_meta(rid)
                row = self._row(meta["spec"], rid, meta.get("status", "ok"), "",
                                metrics=meta["metrics"],
                                stats=meta["solver_stats"])
                row["timeseries"] = meta.get("timeseries", "full")
            except Exception:  # noqa: BLE001 - metadata that is not fjrun's: verify reports it
                continue
            rows.append(row)
        with self._lock():
            segs = self.segments()
            try:
                old = self.catalog(bad=[])  # a damaged segment is skipped, then deleted
            except Exception:  # noqa: BLE001 - a broken catalog is what rebuild replaces
                old = pd.DataFrame(columns=list(CATALOG_BASE))
            rows = _keep_catalog_only_columns(rows, old)
            failed = old[(old["status"] == "failed") & ~old["run_id"].isin(
                [r["run_id"] for r in rows])] if len(old) else old
            df = pd.DataFrame(rows)
            if len(old) and len(df):  # provenance is catalog-only: keep what was recorded
                keep = [c for c in (*PROVENANCE, "sweep") if c in old.columns]
                prev = old.drop_duplicates("run_id", keep="last").set_index("run_id")[keep]
                for c in keep:
                    known = df["run_id"].map(prev[c])
                    df[c] = known.where(known.notna(), df[c] if c in df else "")
            if len(failed):
                df = pd.concat([df, failed], ignore_index=True) if len(df) else failed
            if len(df):
                self._write_catalog(df, seq=max([0, *(q for q, _ in segs)]))
            elif self.catalog_path.exists():
                self.catalog_path.unlink()
            self._delete_segments([p for _, p in segs])  # all merged (or damaged)
        return len(rows)

    def verify(self) -> list[str]:
        """Problems found, one line each naming the run id: missing files,
        truncated or unreadable files, altered files (checksum mismatch),
        metadata that disagrees with the catalog, metrics that disagree with the
        stored table, temp files left by killed writers."""
        import math

        import pandas as pd

        from fjrun.metrics import metrics_of
        from fjrun.spec import Experiment

        problems = [f"{p.name}: temp file left by a killed writer (removed by "
                    "'fjrun store rebuild')" for p in self.stale_temp_files()]
        bad: list = []
        try:
            cat = self.catalog(bad=bad)
        except Exception as exc:  # noqa: BLE001 - a broken catalog is a finding
            why = type(exc.__cause__ or exc).__name__
            problems.append(f"catalog.parquet: unreadable ({why}); run 'fjrun store rebuild'")
            cat = pd.DataFrame(columns=list(CATALOG_BASE))
        for path, why in bad:
            problems.append(f"{path.relative_to(self.root).as_posix()}: unreadable catalog "
                            f"segment ({why}); run 'fjrun store rebuild'")
        ok = cat[cat["status"].isin(STORED)] if len(cat) else cat
        listed = set(ok["run_id"]) if len(ok) else set()
        for rid in sorted(listed - set(self.run_ids())):
            problems.append(f"{rid}: in the catalog but its run file is missing")
        for rid in self.run_ids():
            why = self.damage(rid)
            if why is not None:
                kind, _, detail = why.partition(": ")
                problems.append(f"{rid}: {kind} run file ({detail}); rerun its point to "
                                "replace it")
                continue
            try:
                meta = self.read_meta(rid)
                table = self.read_table(rid)
            except Exception as exc:  # noqa: BLE001 - any unreadable file is a finding
                problems.append(f"{rid}: unreadable run file ({exc})")
                continue
            if rid not in listed:
                problems.append(f"{rid}: run file not in the catalog (run 'fjrun store rebuild')")
            if meta.get("run_id") != rid:
                problems.append(f"{rid}: file metadata names run {meta.get('run_id')}")
            if meta.get("timeseries", "full") != "full":
                continue  # metrics came from the full solution; the file keeps fewer rows
            try:
                spec = Experiment.model_validate(meta["spec"])
                again = metrics_of(table, spec)
            except Exception as exc:  # noqa: BLE001 - metadata that does not check out
                problems.append(f"{rid}: spec or metrics in the file do not check out ({exc})")
                continue
            for key, value in meta["metrics"].items():
                if not math.isclose(again.get(key, math.nan), value, rel_tol=1e-9, abs_tol=1e-15):
                    problems.append(f"{rid}: metric {key} {value} != {again.get(key)} from table")
                    break
            if rid in listed:
                row = ok[ok["run_id"] == rid].iloc[0]
                if "itae" in row and not math.isclose(row["itae"], meta["metrics"]["itae"],
                                                      rel_tol=1e-12):
                    problems.append(f"{rid}: catalog itae disagrees with the file")
        return problems
