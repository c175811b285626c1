"""The results store: one Parquet file per run and a catalog readable without fjrun.

Layout::

    STORE/runs/<run_id>.parquet   time series; key-value metadata under b"fjrun.*"
    STORE/catalog.parquet         one row per run (ok or failed), metrics flattened
    STORE/catalog.d/*.parquet     catalog rows recorded since the last compaction
    STORE/.lock                   file lock serialising catalog updates

A run file is written to a temporary file in the same folder, fsynced and
renamed, so a run counts as present only when complete. The data file holds
no timestamps (the same spec gives byte-identical files); creation time and
wall time live in the catalog only.

Recording catalog rows appends: each batch is one small segment in
``catalog.d/`` (the catalog is never read to record), and a compaction merges
the segments into ``catalog.parquet`` in bounded memory (at the end of every
command that records, and whenever MAX_SEGMENTS or MAX_SEGMENT_ROWS are
waiting). After a command, ``pandas.read_parquet("STORE/catalog.parquet")`` and
DuckDB's ``SELECT * FROM 'STORE/catalog.parquet'`` read the whole catalog; while
a sweep runs its newest rows are in ``catalog.d/`` (:meth:`Store.catalog` reads
both, the latest row of each run id winning; docs/reliability.md has the DuckDB
query).
"""

from __future__ import annotations

import datetime as _dt
import functools
import json
import os
import subprocess
import tempfile
from pathlib import Path
from typing import Any

from fjrun._version import __version__
from fjrun.errors import StoreError, StoreWriteError

__all__ = ["Store", "default_store_path", "META_PREFIX"]

META_PREFIX = "fjrun."
STORED = ("ok", "diverged")  # statuses with a run file (diverged: the error left its bound)
CATALOG_BASE = (
    "run_id", "name", "scenario", "controller", "reading", "status", "reason", "path",
    "fjrun_version", "git_commit", "created", "wall_time", "method", "nfev", "sweep",
    "label", "source", "overrides", "point", "timeseries",
)
# provenance: catalog columns only, never hashed into the run id (see Store.annotate)
PROVENANCE = ("label", "source", "overrides", "point")
TIMESERIES_HELP = "full (every output sample), none (metrics only) or every:N (every N-th sample)"


def parse_timeseries(text: str | None) -> str:
    """Check a ``--timeseries`` value: 'full', 'none' or 'every:N' (N >= 1 integer)."""
    text = "full" if text is None else str(text).strip()
    if text in ("full", "none"):
        return text
    if text.startswith("every:"):
        n = text[len("every:"):]
        if n.isdigit() and int(n) >= 1:
            return "full" if int(n) == 1 else f"every:{int(n)}"
    raise StoreError(f"--timeseries: {text!r} is not one of full, none, every:N (N >= 1)")


def thin(df, mode: str):
    """The rows kept by a --timeseries mode: all, none (the columns, no rows), or
    every N-th sample and always the last one (so the stored run ends at t_end).
    (A none file keeps only an empty t column: see _write_metadata_only.)"""
    if mode == "full":
        return df
    if mode == "none":
        return df.iloc[:0]
    n = int(mode.split(":", 1)[1])
    keep = list(range(0, len(df), n))
    if keep and keep[-1] != len(df) - 1:
        keep.append(len(df) - 1)
    return df.iloc[keep]


def default_store_path() -> Path:
    return Path(os.environ.get("FJRUN_STORE", "results"))


@functools.cache
def git_commit() -> str | None:
    """The commit of the fjrun checkout in use, when it is a git checkout."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5
        )
    except (OSError, subprocess.SubprocessError):
        return None
    commit = out.stdout.strip()
    return commit if out.returncode == 0 and len(commit) == 40 else None


def reading_of(spec_dict: dict[str, Any]) -> str:
    """What the run's controller measures, as every table and figure labels it (the
    controller's block module says: fjrun.blocks.registry.reading_of)."""
    from fjrun.blocks.registry import reading_of as reading

    return reading(spec_dict)


def _stored_status(result) -> str:
    """'diverged' for a result flagged so by simulate, else 'ok'."""
    return "diverged" if getattr(result, "status", "ok") == "diverged" else "ok"


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_FILE_MODE = 0o666 & ~_umask()  # what open() would give; mkstemp alone gives 0600


def _atomic_write(path: Path, write) -> None:
    """Write via ``write(tmp_path)`` to a temp file in the same folder, fsync, rename.

    On any exception (KeyboardInterrupt included) the temp file is removed and
    ``path`` is left as it was."""
    fd, tmp = tempfile.mkstemp(prefix=f".tmp-{path.stem}-", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        os.chmod(tmp, _FILE_MODE)
        write(tmp)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    _fsync_dir(path.parent)


# Float time series do not repeat: dictionary encoding only costs time (27 -> 9 ms a
# run, measured); byte-stream split lets zstd find the shared exponent bytes (-17 %).
PARQUET_OPTIONS = {"compression": "zstd", "use_dictionary": False, "use_byte_stream_split": True}

def _write_metadata_only(table, kv: dict[bytes, bytes], tmp) -> None:
    """A --timeseries none run file: the fjrun.* metadata and an empty ``t`` column,
    without pyarrow's copy of the schema (which repeats the metadata, base64): 2.4 kB
    instead of 9.8 kB for a robust proposed run (measured, bench/store_sizes.py)."""
    import pyarrow.parquet as pq

    empty = table.select(["t"]).slice(0, 0)
    with pq.ParquetWriter(tmp, empty.schema, compression="zstd", store_schema=False) as w:
        w.write_table(empty)
        w.add_key_value_metadata(kv)


# catalog segments (see Store.record): compact once this many are waiting, or this
# many rows; a compaction writes row groups of COMPACT_ROWS rows
CATALOG_SEQ_KEY = b"fjrun.catalog_seq"
MAX_SEGMENTS = 64
MAX_SEGMENT_ROWS = 2000
COMPACT_ROWS = 1000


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


# a writer holds its temp file for well under a second; an hour-old one is an orphan
STALE_TEMP_SECONDS = 3600.0

CHECKSUM_KEY = "checksum"  # fjrun.checksum: "<algorithm>:<hex>" of the file's contents
# new files: BLAKE2b (256-bit digest); files of earlier fjrun versions carry SHA-256 and
# are still verified with it. BLAKE2b hashes a robust run's 4 MB of columns in 18 ms
# where SHA-256 takes 30 ms on a CPU without SHA instructions (2 GHz Xeon): a tenth of
# a sweep point (bench/sweep_instr.py)
CHECKSUM_ALGORITHM = "blake2b"
CHECKSUM_ALGORITHMS = ("blake2b", "sha256")


def content_checksum(columns, meta_kv: dict[bytes, bytes],
                     algorithm: str = CHECKSUM_ALGORITHM) -> str:
    """``"<algorithm>:<hex>"`` digest of a run file's contents: every column (name,
    dtype, values, in order) and every ``fjrun.*`` metadata value except the
    checksum itself; ``algorithm`` one of CHECKSUM_ALGORITHMS.

    ``columns`` is a sequence of (name, numpy array). It hashes what a reader
    gets back, not the Parquet bytes, so it is the same before writing and
    after reading, and any change to a value, a column or the metadata shows.
    """
    import hashlib

    import numpy as np

    h = hashlib.blake2b(digest_size=32) if algorithm == "blake2b" else hashlib.new(algorithm)
    for name, arr in columns:
        a = np.ascontiguousarray(arr)
        h.update(f"{name}\0{a.dtype.str}\0{a.size}\0".encode())
        h.update(a.tobytes())
    skip = f"{META_PREFIX}{CHECKSUM_KEY}".encode()
    for key in sorted(k for k in meta_kv if k.startswith(META_PREFIX.encode()) and k != skip):
        h.update(key + b"\0" + meta_kv[key] + b"\0")
    return f"{algorithm}:" + h.hexdigest()


class Store:
    """A results folder. Creating it validates the path (a file or an unwritable
    folder is a :class:`StoreError`) and creates the folder if needed."""

    def __init__(self, root: str | os.PathLike | None = None, *, create: bool = True):
        self.root = Path(root) if root is not None else default_store_path()
        if self.root.exists() and not self.root.is_dir():
            raise StoreError(f"--store {self.root}: is a file, not a folder")
        if create:
            try:
                self.runs_dir.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise StoreError(
                    f"--store {self.root}: cannot create the store folder ({exc.strerror})"
                ) from None
            if not os.access(self.runs_dir, os.W_OK | os.X_OK):
                raise StoreError(f"--store {self.root}: not writable")

    # ------------------------------------------------------------ paths
    @property
    def runs_dir(self) -> Path:
        """The folder of the run files, ``<root>/runs``."""
        return self.root / "runs"

    @property
    def catalog_path(self) -> Path:
        """The compacted catalog, ``<root>/catalog.parquet``."""
        return self.root / "catalog.parquet"

    def path_for(self, run_id: str) -> Path:
        """The run file of ``run_id``, ``<root>/runs/<run_id>.parquet`` (present or not)."""
        return self.runs_dir / f"{run_id}.parquet"

    def has(self, run_id: str) -> bool:
        """True when a run file of ``run_id`` exists (see :meth:`intact` for a checked one)."""
        return self.path_for(run_id).is_file()

    def run_ids(self) -> list[str]:
        """The run ids of every run file present, sorted (hidden temp files excluded)."""
        if not self.runs_dir.is_dir():
            return []
        return sorted(p.stem for p in self.runs_dir.glob("*.parquet") if not p.name.startswith("."))

    def _lock(self):
        from filelock import FileLock

        return FileLock(str(self.root / ".lock"), timeout=120)

    # ----------------------------------------------------------- writing
    def write(self, result, *, catalog: bool = True, timeseries: str = "full") -> Path:
        """Write one run file atomically and (by default) record it in the catalog.

        ``timeseries`` ('full', 'none', 'every:N') chooses the rows kept; the
        metrics were computed from the full-resolution solution before thinning,
        and the mode is kept in the file (``fjrun.timeseries``) and the catalog."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        from fjrun.spec import resolved_dict

        spec_dict = resolved_dict(result.spec)
        meta = {
            "run_id": result.run_id,
            "version": __version__,
            "git_commit": git_commit(),
            "spec": spec_dict,
            "solver_stats": result.stats,
            "metrics": result.metrics,
            "status": _stored_status(result),
        }
        timeseries = parse_timeseries(timeseries)
        if timeseries != "full":  # absent when full: files of earlier versions stay identical
            meta["timeseries"] = timeseries
        df = thin(result.timeseries, timeseries)
        # straight from the float64 columns (4x cheaper than from_pandas)
        arrays = [(str(c), df[c].to_numpy()) for c in df.columns]
        table = pa.Table.from_arrays([pa.array(a) for _, a in arrays],
                                     names=[n for n, _ in arrays])
        kv = {f"{META_PREFIX}{k}".encode(): json.dumps(v, sort_keys=True).encode()
              for k, v in meta.items()}
        # the checksum covers the columns the file holds: a 'none' file keeps only an empty t
        kept = [a for a in arrays if a[0] == "t"] if timeseries == "none" else arrays
        kv[f"{META_PREFIX}{CHECKSUM_KEY}".encode()] = json.dumps(
            content_checksum(kept, kv)).encode()
        table = table.replace_schema_metadata(kv)
        path = self.path_for(result.run_id)
        try:
            if timeseries == "none":
                _atomic_write(path, lambda tmp: _write_metadata_only(table, kv, tmp))
            else:
                _atomic_write(path, lambda tmp: pq.write_table(table, tmp, **PARQUET_OPTIONS))
        except OSError as exc:  # disk full, quota, permissions changed mid-run
            raise StoreWriteError(
                f"store {self.root}: cannot write run {result.run_id} "
                f"({exc.strerror or exc}); nothing was stored"
            ) from None
        if catalog:
            row = self.catalog_row(result)
            row["timeseries"] = timeseries
            self.record([row])
        return path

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
        bad = set(columns) - set(PROVENANCE)
        if bad:
            raise ValueError(f"not provenance columns: {sorted(bad)}")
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

        parts = [p for _, p in reversed(self._live_segments())]
        if self.catalog_path.is_file():
            parts.append(self.catalog_path)
        for path in parts:
            try:
                t = pq.read_table(path, filters=[("run_id", "==", run_id)])
            except Exception as exc:  # noqa: BLE001 - corrupt part
                raise self._unreadable(path, exc) from exc
            if t.num_rows:
                return t.slice(t.num_rows - 1).to_pylist()[0]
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

        import pandas as pd
        import pyarrow as pa
        import pyarrow.parquet as pq

        df = pd.DataFrame(rows).drop_duplicates("run_id", keep="last")
        df = df.sort_values("run_id", kind="stable")
        table = pa.Table.from_pandas(df, preserve_index=False).replace_schema_metadata(None)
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
        import numpy as np
        import pyarrow as pa
        import pyarrow.compute as pc
        import pyarrow.parquet as pq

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
            ids = pa.chunked_array([c.cast(pa.large_string()) for c in id_cols],
                                   type=pa.large_string())
            del id_cols
            last = pa.table({"id": ids, "g": pa.array(np.arange(len(ids)))}).group_by(
                "id", use_threads=False).aggregate([("g", "max")])
            del ids
            last = last.take(pc.sort_indices(last, sort_keys=[("id", "ascending")]))
            win = last.column("g_max").to_numpy()
            del last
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
                                    pieces.append(cache[g].take(pa.array(rows[m] - starts[g])))
                                    pos.append(at[m])
                            else:
                                if k not in seg_tables:
                                    seg_tables[k] = _conform(files[k].read(use_threads=False), schema)
                                pieces.append(seg_tables[k].take(pa.array(rows)))
                                pos.append(at)
                        chunk = pa.concat_tables(pieces)
                        order = np.argsort(np.concatenate(pos), kind="stable")
                        writer.write_table(chunk.take(pa.array(order)),
                                           row_group_size=COMPACT_ROWS)

            _atomic_write(self.catalog_path, write)
        finally:
            for f in files:
                f.close()
        # a crash here leaves merged segments at or below fjrun.catalog_seq: ignored
        self._delete_segments([p for _, p in segs])
        return len(live)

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

    def read_meta(self, run_id: str) -> dict[str, Any]:
        """The metadata of a run file (``run_id``, ``version``, ``git_commit``, the resolved
        ``spec``, ``solver_stats``, ``metrics``, ``status``), read from its Parquet schema
        without reading the table."""
        import pyarrow.parquet as pq

        raw = pq.read_schema(self.path_for(run_id)).metadata or {}
        return {k.decode()[len(META_PREFIX):]: json.loads(v) for k, v in raw.items()
                if k.decode().startswith(META_PREFIX)}

    def read_table(self, run_id: str):
        """The time-series table of a run file, as a pandas DataFrame."""
        import pandas as pd

        return pd.read_parquet(self.path_for(run_id))

    def damage(self, run_id: str) -> str | None:
        """Why the run file of ``run_id`` cannot be trusted, or None when it is intact:
        'missing', 'unreadable: truncated or corrupt (...)' or 'altered: ...'.
        Reads the whole file. A file written before fjrun stored checksums (no
        ``fjrun.checksum``) counts as intact when it reads."""
        import pyarrow.parquet as pq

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
            columns = [(name, table.column(name).to_numpy()) for name in table.column_names]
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

    def load_result(self, run_id: str):
        """A stored run as a :class:`fjrun.result.SimResult` with status 'cached' (its
        kernel problem is built only if asked for)."""
        from fjrun.result import SimResult
        from fjrun.spec import Experiment

        meta = self.read_meta(run_id)
        spec = Experiment.model_validate(meta["spec"])
        return SimResult(
            spec=spec, run_id=run_id, timeseries=self.read_table(run_id),
            metrics=meta["metrics"], stats=meta["solver_stats"], wall_time=0.0,
            path=str(self.path_for(run_id)),
            status="diverged" if meta.get("status") == "diverged" else "cached",
        )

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
