"""Run-file and catalog sizes: one robust proposed run (10 s, 1 ms grid,
one joint) stored with --timeseries full / every:10 / none, under the current
Parquet options and alternatives (zstd level, row-group size, Arrow schema copy).

    python bench/store_sizes.py            # about 10 s once compiled

Prints markdown tables: rows, columns and run-file bytes per --timeseries mode,
then the bytes of the full run under each Parquet option against the current one.

Sizes are file sizes in bytes (os.path.getsize) and, for a folder, the sum of its
files plus the disk blocks they take (du).
"""

from __future__ import annotations

import os
import subprocess
import tempfile
from importlib import resources
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from fjrun.simulation import simulate
from fjrun.spec import load_spec
from fjrun.store import PARQUET_OPTIONS, Store


def main() -> None:
    spec = load_spec(resources.files("fjrun.paper") / "paper-robust-proposed.toml")
    result = simulate(spec)
    with tempfile.TemporaryDirectory() as tmp:
        print("| --timeseries | rows | columns | run file [bytes] |")
        print("|---|---|---|---|")
        for mode in ("full", "every:10", "every:100", "none"):
            st = Store(Path(tmp) / mode.replace(":", "_"))
            path = st.write(result, timeseries=mode)
            print(f"| {mode} | {len(st.read_table(result.run_id))} | "
                  f"{st.read_table(result.run_id).shape[1]} | {os.path.getsize(path)} |")
        df = result.timeseries
        table = pa.Table.from_arrays([pa.array(df[c].to_numpy()) for c in df.columns],
                                     names=[str(c) for c in df.columns])
        print("\n| Parquet options (full run) | bytes | vs current |")
        print("|---|---|---|")
        base = None
        for label, extra in (
            ("current: " + ", ".join(f"{k}={v}" for k, v in PARQUET_OPTIONS.items()), {}),
            ("zstd level 9", {"compression_level": 9}),
            ("zstd level 19", {"compression_level": 19}),
            ("row groups of 2000 rows", {"row_group_size": 2000}),
            ("no byte-stream split", {"use_byte_stream_split": False}),
        ):
            p = Path(tmp) / "opt.parquet"
            pq.write_table(table, p, **{**PARQUET_OPTIONS, **extra})
            size = os.path.getsize(p)
            base = base or size
            print(f"| {label} | {size} | {size / base:.3f} |")
        du = subprocess.run(["du", "-sb", tmp], capture_output=True, text=True).stdout.split()[0]
        print(f"\n(temp folder total {du} bytes)")


if __name__ == "__main__":
    main()
