"""The robust Monte Carlo with --timeseries none: store size per run, measured on a
real sweep of N runs, and the catalog at 10 000 rows (the target: under 50 MB,
read by DuckDB and polars without fjrun).

    python bench/store_scale.py [N]     # N runs (default 400: 2 x 200 samples)

Prints the sweep's wall time and run-file sizes per run, the 10 000-row catalog's
size and the estimated size of a store of 10 000 runs, then a DuckDB query and a
polars aggregation read straight from the catalog.

The 10 000-row catalog is built from the real rows of the N-run sweep, repeated
with fresh run ids and sample numbers (metrics and specs as measured), so its size
is that of a catalog of 10 000 real rows up to the compressibility of repeats.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def folder_bytes(p: Path) -> tuple[int, int]:
    files = [f for f in p.rglob("*") if f.is_file()]
    apparent = sum(f.stat().st_size for f in files)
    blocks = sum(f.stat().st_blocks * 512 for f in files)
    return apparent, blocks


def main() -> None:
    import duckdb
    import pandas as pd
    import polars as pl

    n = int(sys.argv[1]) if len(sys.argv) > 1 else 400
    with tempfile.TemporaryDirectory() as tmp:
        st = Path(tmp) / "mc"
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "fjrun", "sweep",
                        str(ROOT / "experiments" / "robust-montecarlo.toml"), "--store", str(st),
                        "--workers", "2", "--timeseries", "none",
                        "--set", f"sweep.random.samples={n // 2}"], check=True)
        wall = time.perf_counter() - t0
        cat = pd.read_parquet(st / "catalog.parquet")
        runs_a, runs_b = folder_bytes(st / "runs")
        cat_size = os.path.getsize(st / "catalog.parquet")
        print(f"{len(cat)} runs in {wall:.1f} s; run files {runs_a} B apparent "
              f"({runs_a / len(cat):.0f} B a run), {runs_b} B on disk; catalog {cat_size} B")
        big = pd.concat([cat] * (10_000 // len(cat) + 1), ignore_index=True).iloc[:10_000].copy()
        big["run_id"] = [f"{i:016x}" for i in range(len(big))]
        path = Path(tmp) / "catalog10k.parquet"
        big.to_parquet(path, index=False)
        c10 = os.path.getsize(path)
        per_run = runs_a / len(cat)
        print(f"catalog of 10 000 rows: {c10} B; store of 10 000 runs estimated "
              f"{(10_000 * per_run + c10) / 1e6:.1f} MB apparent, "
              f"{(10_000 * runs_b / len(cat) + c10) / 1e6:.1f} MB on disk")
        q = duckdb.sql(f"SELECT controller, count(*), avg(itae), quantile_cont(itae, 0.95) "
                       f"FROM '{path}' GROUP BY controller ORDER BY controller").fetchall()
        print("duckdb:", q)
        df = pl.read_parquet(path)
        print("polars:", df.height, "rows,", df.group_by("controller").agg(
            pl.col("itae").mean()).sort("controller").to_dicts())


if __name__ == "__main__":
    main()
