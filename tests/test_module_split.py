"""fjrun.sweep and fjrun.store are split by job (expansion, execution, summaries; run
files, catalog, maintenance): the old import paths keep working, and the Store's
methods, wherever they live, are documented (the API reference renders them)."""

from __future__ import annotations

import inspect


def test_sweep_names_still_import_from_fjrun_sweep():
    import fjrun.sweep as sweep
    from fjrun import sweep_expand, sweep_run, sweep_summary

    for name in ("Point", "SweepReport", "expand", "expand_file", "stream", "stream_file",
                 "run_sweep", "SchedulerLost", "summarise", "SUMMARY_METRICS", "run_point",
                 "sweep_command", "points_table", "_iter_dask", "_iter_local", "_Recorder",
                 "_draw", "_row_from_meta", "_value", "_watch_driver", "_set_path"):
        assert hasattr(sweep, name), name
    assert sweep.expand is sweep_expand.expand and sweep.run_sweep is sweep_run.run_sweep
    assert sweep.summarise is sweep_summary.summarise


def test_store_names_still_import_from_fjrun_store():
    import fjrun.store as store

    for name in ("Store", "default_store_path", "META_PREFIX", "parse_timeseries",
                 "reading_of", "_atomic_write", "STALE_TEMP_SECONDS", "PARQUET_OPTIONS",
                 "CHECKSUM_KEY", "content_checksum", "CATALOG_BASE", "MAX_SEGMENTS",
                 "MAX_SEGMENT_ROWS", "COMPACT_ROWS", "git_commit", "thin"):
        assert hasattr(store, name), name


def test_every_public_store_method_has_a_docstring():
    from fjrun.store import Store

    missing = [name for name, member in inspect.getmembers(Store)
               if not name.startswith("_")
               and (inspect.isfunction(member) or isinstance(member, property))
               and not (member.__doc__ or "").strip()]
    assert not missing, missing
    assert {"write", "catalog", "record", "compact", "verify", "rebuild", "damage",
            "load_result"} <= {n for n, _ in inspect.getmembers(Store)}
