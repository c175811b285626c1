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

import os
from pathlib import Path

from fjrun.errors import StoreError
from fjrun.store_catalog import (  # noqa: F401 - re-exported: fjrun.store's names
    CATALOG_BASE,
    CATALOG_SEQ_KEY,
    MAX_SEGMENT_ROWS,
    MAX_SEGMENTS,
    Catalog,
)
from fjrun.store_files import (  # noqa: F401
    CHECKSUM_ALGORITHM,
    CHECKSUM_ALGORITHMS,
    CHECKSUM_KEY,
    META_PREFIX,
    PARQUET_OPTIONS,
    PROVENANCE,
    STALE_TEMP_SECONDS,
    STORED,
    TIMESERIES_HELP,
    RunFiles,
    _atomic_write,
    _fsync_dir,
    content_checksum,
    git_commit,
    parse_timeseries,
    reading_of,
    thin,
)
from fjrun.store_maintenance import CATALOG_ONLY, COMPACT_ROWS, Maintenance  # noqa: F401

__all__ = ["Store", "default_store_path", "META_PREFIX"]


def default_store_path() -> Path:
    return Path(os.environ.get("FJRUN_STORE", "results"))


class Store(RunFiles, Catalog, Maintenance):
    """A results folder. Creating it validates the path (a file or an unwritable
    folder is a :class:`StoreError`) and creates the folder if needed.

    The methods come from three parts by job: the run files
    (:class:`fjrun.store_files.RunFiles`), the catalog
    (:class:`fjrun.store_catalog.Catalog`) and maintenance
    (:class:`fjrun.store_maintenance.Maintenance`)."""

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
