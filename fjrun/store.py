"""The results store: one Parquet file per run and a catalog readable without fjrun.

Layout::

    STORE/runs/<run_id>.parquet   time series; key-value metadata under b"fjrun.*"
    STORE/catalog.parquet         one row per run (ok or failed), metrics flattened
    STORE/.lock                   file lock serialising catalog updates

A run file is written to a temporary file in the same folder, fsynced and
renamed, so a run counts as present only when complete. The data file holds
no timestamps (the same spec gives byte-identical files); creation time and
wall time live in the catalog only. ``pandas.read_parquet("STORE/catalog.parquet")``
and DuckDB's ``SELECT * FROM 'STORE/catalog.parquet'`` read the catalog.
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


# a writer holds its temp file for well under a second; an hour-old one is an orphan
STALE_TEMP_SECONDS = 3600.0

CHECKSUM_KEY = "checksum"  # fjrun.checksum: "sha256:<hex>" of the file's contents


def content_checksum(columns, meta_kv: dict[bytes, bytes]) -> str:
    """SHA-256 of a run file's contents: every column (name, dtype, values, in
    order) and every ``fjrun.*`` metadata value except the checksum itself.

    ``columns`` is a sequence of (name, numpy array). It hashes what a reader
    gets back, not the Parquet bytes, so it is the same before writing and
    after reading, and any change to a value, a column or the metadata shows.
    """
    import hashlib

    import numpy as np

    h = hashlib.sha256()
    for name, arr in columns:
        a = np.ascontiguousarray(arr)
        h.update(f"{name}\0{a.dtype.str}\0{a.size}\0".encode())
        h.update(a.tobytes())
    skip = f"{META_PREFIX}{CHECKSUM_KEY}".encode()
    for key in sorted(k for k in meta_kv if k.startswith(META_PREFIX.encode()) and k != skip):
        h.update(key + b"\0" + meta_kv[key] + b"\0")
    return "sha256:" + h.hexdigest()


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
        return self.root / "runs"

    @property
    def catalog_path(self) -> Path:
        return self.root / "catalog.parquet"

    def path_for(self, run_id: str) -> Path:
        return self.runs_dir / f"{run_id}.parquet"

    def has(self, run_id: str) -> bool:
        return self.path_for(run_id).is_file()

    def run_ids(self) -> list[str]:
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

    def annotate(self, run_id: str, **columns: Any) -> None:
        """Set provenance columns (``source``: spec file; ``overrides``: the --set
        strings as a JSON list; ``point``: a sweep point's values as JSON; ``label``)
        of one catalog row. Provenance lives in the catalog, not in the run id: the
        same resolved spec is the same run whichever file or --set produced it (the
        latest provenance recorded wins)."""
        bad = set(columns) - set(PROVENANCE)
        if bad:
            raise ValueError(f"not provenance columns: {sorted(bad)}")
        with self._lock():
            cat = self.catalog()
            hit = cat["run_id"] == run_id if len(cat) else None
            if hit is None or not hit.any():
                return
            for key, value in columns.items():
                if key not in cat.columns:
                    cat[key] = ""
                cat[key] = cat[key].astype(object)
                cat.loc[hit, key] = value
            self._write_catalog(cat)

    def record_failure(self, spec, run_id: str, reason: str) -> None:
        from fjrun.spec import resolved_dict

        self.record([self._row(resolved_dict(spec), run_id, "failed", reason)])

    def record(self, rows: list[dict[str, Any]]) -> None:
        """Upsert catalog rows by run id, under the store lock (atomic rewrite)."""
        if not rows:
            return
        import pandas as pd

        with self._lock():
            old = self.catalog()
            new = pd.DataFrame(rows)
            if len(old):
                old = old[~old["run_id"].isin(new["run_id"])]
                new = pd.concat([old, new], ignore_index=True) if len(old) else new
            self._write_catalog(new)

    def _write_catalog(self, df) -> None:
        cols = [c for c in CATALOG_BASE if c in df.columns]
        rest = sorted(c for c in df.columns if c not in cols and c != "spec_json")
        df = df[cols + rest + (["spec_json"] if "spec_json" in df.columns else [])]
        df = df.sort_values("run_id", kind="stable").reset_index(drop=True)
        _atomic_write(self.catalog_path, lambda tmp: df.to_parquet(tmp, index=False))

    # ----------------------------------------------------------- reading
    def catalog(self):
        """The catalog as a DataFrame (empty if there is none yet)."""
        import pandas as pd

        if not self.catalog_path.is_file():
            return pd.DataFrame(columns=list(CATALOG_BASE))
        try:
            return pd.read_parquet(self.catalog_path)
        except Exception as exc:  # noqa: BLE001 - corrupt or foreign file
            raise StoreError(
                f"--store {self.root}: catalog.parquet is unreadable ({type(exc).__name__}); "
                "run 'fjrun store rebuild' (the run files are intact)"
            ) from exc

    def read_meta(self, run_id: str) -> dict[str, Any]:
        import pyarrow.parquet as pq

        raw = pq.read_schema(self.path_for(run_id)).metadata or {}
        return {k.decode()[len(META_PREFIX):]: json.loads(v) for k, v in raw.items()
                if k.decode().startswith(META_PREFIX)}

    def read_table(self, run_id: str):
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
            columns = [(name, table.column(name).to_numpy()) for name in table.column_names]
            again = content_checksum(columns, kv)
            stored = json.loads(stored)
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
        for folder in (self.root, self.runs_dir):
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
            try:
                old = self.catalog()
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
                self._write_catalog(df)
            elif self.catalog_path.exists():
                self.catalog_path.unlink()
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
        try:
            cat = self.catalog()
        except Exception as exc:  # noqa: BLE001 - a broken catalog is a finding
            why = type(exc.__cause__ or exc).__name__
            problems.append(f"catalog.parquet: unreadable ({why}); run 'fjrun store rebuild'")
            cat = pd.DataFrame(columns=list(CATALOG_BASE))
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
