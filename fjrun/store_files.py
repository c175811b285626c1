"""The results store's run files: one Parquet file per run, written atomically
(temp file, fsync, rename) with its metadata and a checksum (fjrun.store)."""

from __future__ import annotations

import functools
import json
import os
import subprocess
import tempfile
from pathlib import Path
from typing import Any

from fjrun._version import __version__
from fjrun.errors import StoreError, StoreWriteError

META_PREFIX = "fjrun."
# provenance: catalog columns only, never hashed into the run id (see Store.annotate)
PROVENANCE = ("label", "source", "overrides", "point")
STORED = ("ok", "diverged")  # statuses with a run file (diverged: the error left its bound)
TIMESERIES_HELP = "full (every output sample), none (metrics only) or every:N (every N-th sample)"


def check_provenance(columns) -> None:
    """ValueError naming the columns that are not provenance columns (PROVENANCE)."""
    bad = set(columns) - set(PROVENANCE)
    if bad:
        raise ValueError(f"not provenance columns: {sorted(bad)}")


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
    """The rows of a :class:`fjrun.result.Columns` table kept by a --timeseries mode:
    all, none (the columns, no rows), or every N-th sample and always the last one
    (so the stored run ends at t_end).
    (A none file keeps only an empty t column: see _write_metadata_only.)"""
    if mode == "full":
        return df
    if mode == "none":
        return df.take(slice(0, 0))
    n = int(mode.split(":", 1)[1])
    keep = list(range(0, len(df), n))
    if keep and keep[-1] != len(df) - 1:
        keep.append(len(df) - 1)
    return df.take(keep)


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


class RunFiles:
    """Store methods of the run files (mixed into :class:`fjrun.store.Store`)."""

    # ----------------------------------------------------------- writing
    def write(self, result, *, catalog: bool = True, timeseries: str = "full",
              provenance: dict[str, str] | None = None) -> Path:
        """Write one run file atomically and (by default) record it in the catalog.

        ``timeseries`` ('full', 'none', 'every:N') chooses the rows kept; the
        metrics were computed from the full-resolution solution before thinning,
        and the mode is kept in the file (``fjrun.timeseries``) and the catalog.
        ``provenance``: catalog columns of the row (:data:`PROVENANCE`)."""
        check_provenance(provenance or {})
        import numpy as np
        import pyarrow as pa
        import pyarrow.parquet as pq

        from fjrun.result import SimResult, as_columns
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
        df = thin(result.columns if isinstance(result, SimResult)
                  else as_columns(result.timeseries), timeseries)
        # straight from the float64 columns, sharing their memory (no pandas: pa.array
        # of a numpy array would import it)
        arrays = [(str(c), np.ascontiguousarray(df[c], dtype=np.float64)) for c in df.columns]
        table = pa.Table.from_arrays(
            [pa.Array.from_buffers(pa.float64(), a.size, [None, pa.py_buffer(a)])
             for _, a in arrays], names=[n for n, _ in arrays])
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
            row.update(provenance or {})
            self.record([row])
        return path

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

    def read_columns(self, run_id: str):
        """The time-series table of a run file as :class:`fjrun.result.Columns` (read
        with pyarrow, no pandas)."""
        import pyarrow.parquet as pq

        from fjrun.result import Columns

        return Columns.from_arrow(pq.read_table(self.path_for(run_id)))

    def load_result(self, run_id: str):
        """A stored run as a :class:`fjrun.result.SimResult` with status 'cached' (its
        kernel problem is built only if asked for)."""
        from fjrun.result import SimResult
        from fjrun.spec import Experiment

        meta = self.read_meta(run_id)
        spec = Experiment.model_validate(meta["spec"])
        return SimResult(
            spec=spec, run_id=run_id, timeseries=self.read_columns(run_id),
            metrics=meta["metrics"], stats=meta["solver_stats"], wall_time=0.0,
            path=str(self.path_for(run_id)),
            status="diverged" if meta.get("status") == "diverged" else "cached",
        )
