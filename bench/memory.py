"""Peak memory of the sweep driver at 1 000 and 10 000 short-horizon points.

Usage::

    python bench/memory.py                    # 1000 and 10000 points, 2 workers
    python bench/memory.py --points 200 2000  # quicker

Each size runs in a fresh driver process (``--child``): it imports fjrun, runs
a 20-point warm-up sweep (so the driver has loaded pyarrow, pandas, the pool),
takes that peak RSS as the baseline, then runs the N-point sweep the way
``fjrun sweep`` does without ``--json`` (points streamed from the sweep table,
``keep_runs=False``) into a fresh store and reports the driver's peak RSS
(``ru_maxrss``; the pool's workers are other processes and are not counted).
For comparison the same process then materialises the N points as a list
(``fjrun.sweep.expand``, what the driver held before streaming) and reports the
RSS growth that causes. ``--catalog`` adds the cost of the catalog alone: the
peak RSS growth of recording N catalog rows in batches of 250 into one store
the way the driver does as results come in (appended catalog segments, the
store's compactions, a final compaction; no simulation). Run with
``PYTHONPATH`` pointing at an older fjrun checkout it measures that version
(one catalog rewrite per batch). Points: DSC, t_end = 0.02 s, dt_out = 0.01 s, a
relative_uniform draw of the link mass, so the run time is mostly overhead.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def sweep_data(n: int) -> dict:
    return {
        "name": "memory-bench",
        "plant": {"actual": {"m": 2.2, "k": 11.0}},
        "controller": {"kind": "dsc"},
        "sim": {"t_end": 0.02, "dt_out": 0.01},
        "sweep": {"random": {"samples": n, "seed": 11,
                             "params": {"plant.actual.m": {"relative_uniform": 0.2}}}},
    }


def peak_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


def current_mib() -> float:
    with open("/proc/self/statm") as fh:
        pages = int(fh.read().split()[1])
    return pages * resource.getpagesize() / 2**20


def child(n: int, workers: int, no_catalog: bool = False) -> dict:
    from fjrun.store import Store
    from fjrun.sweep import expand, run_sweep, stream

    if no_catalog:  # the driver's own state alone: catalog rows are dropped
        Store.record = lambda self, rows, **kw: None

    with tempfile.TemporaryDirectory() as tmp:
        name, total, pts = stream(sweep_data(20))
        run_sweep(pts, Store(Path(tmp) / "warm"), name=name, workers=workers, total=total,
                  keep_runs=False)
        base = peak_mib()
        t0 = time.perf_counter()
        name, total, pts = stream(sweep_data(n))
        rep = run_sweep(pts, Store(Path(tmp) / "st"), name=name, workers=workers, total=total,
                        keep_runs=False)
        wall = time.perf_counter() - t0
        peak = peak_mib()
        assert rep.counts["ok"] == n and rep.counts["failed"] == 0, rep.counts
        before = current_mib()
        _, points = expand(sweep_data(n))
        materialised = current_mib() - before
        assert len(points) == n
    return {"points": n, "baseline_mib": base, "peak_mib": peak, "wall_s": wall,
            "materialised_list_mib": materialised}


def catalog_child(n: int) -> dict:
    from fjrun.spec import resolved_dict
    from fjrun.store import Store
    from fjrun.sweep import expand

    _, pts = expand(sweep_data(1))
    spec = resolved_dict(pts[0].spec)
    with tempfile.TemporaryDirectory() as tmp:
        st = Store(tmp)

        def row(i: int) -> dict:
            r = st._row(spec, f"{i:016x}", "ok", "", metrics={"itae": 1.0 + i,
                        "max_ss_error": 0.1, "peak_torque": 3.0},
                        stats={"method": "dopri5", "nfev": 10}, wall_time=0.1)
            r["sweep"] = "memory-bench"
            return r

        # as the sweep driver records: appended segments, compacted by the store when
        # enough wait (MAX_SEGMENTS / MAX_SEGMENT_ROWS) and once at the end
        segmented = hasattr(st, "compact")  # False: an fjrun that rewrites per batch

        def record(rows: list[dict]) -> None:
            st.record(rows, compact=False) if segmented else st.record(rows)

        record([row(i) for i in range(10)])
        if segmented:
            st.compact()
        _release_arrow_memory()
        base = peak_mib()
        t0 = time.perf_counter()
        for k in range(0, n, 250):
            record([row(i) for i in range(k, k + 250)])
            _release_arrow_memory()  # what the driver's _Recorder does after each batch
        if segmented:
            st.compact()
        wall = time.perf_counter() - t0
        peak = peak_mib()
        assert len(st.catalog()) == n
    return {"rows": n, "baseline_mib": base, "peak_mib": peak, "wall_s": wall}


def _release_arrow_memory() -> None:
    import pyarrow as pa

    pa.default_memory_pool().release_unused()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, nargs="+", default=[1000, 10000])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--catalog", type=int, nargs="*", default=None,
                    help="also measure recording this many catalog rows (e.g. 1000 10000)")
    ap.add_argument("--no-catalog", action="store_true",
                    help="drop catalog rows instead of recording them (the driver's own "
                    "memory without the catalog rewrite; the run files are still written)")
    ap.add_argument("--child", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--catalog-child", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(args.child, args.workers, args.no_catalog)))
        return
    if args.catalog_child:
        print(json.dumps(catalog_child(args.catalog_child)))
        return
    for n in args.catalog or []:
        out = subprocess.run([sys.executable, __file__, "--catalog-child", str(n)],
                             capture_output=True, text=True, check=True)
        r = json.loads(out.stdout.strip().splitlines()[-1])
        print(f"catalog: {n} rows recorded in batches of 250: peak growth "
              f"{r['peak_mib'] - r['baseline_mib']:.1f} MiB "
              f"({(r['peak_mib'] - r['baseline_mib']) * 1024 / n:.1f} KiB a row), "
              f"{r['wall_s']:.1f} s")
    rows = []
    for n in args.points if args.points != [0] else []:
        out = subprocess.run([sys.executable, __file__, "--child", str(n), "--workers",
                              str(args.workers), *(["--no-catalog"] if args.no_catalog else [])],
                             capture_output=True, text=True, check=True)
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
    if not rows:
        return
    print(f"{'points':>7} {'baseline MiB':>13} {'peak MiB':>9} {'growth MiB':>11} "
          f"{'wall s':>7} {'list of points MiB':>19}")
    for r in rows:
        print(f"{r['points']:>7} {r['baseline_mib']:>13.1f} {r['peak_mib']:>9.1f} "
              f"{r['peak_mib'] - r['baseline_mib']:>11.1f} {r['wall_s']:>7.1f} "
              f"{r['materialised_list_mib']:>19.1f}")
    if len(rows) >= 2:
        a, b = rows[0], rows[-1]
        print(f"peak ratio {b['points']}/{a['points']} points: {b['peak_mib'] / a['peak_mib']:.3f} "
              f"(points ratio {b['points'] / a['points']:.0f}); streamed growth at "
              f"{b['points']}: {b['peak_mib'] - b['baseline_mib']:.1f} MiB, a materialised "
              f"list of the points alone: {b['materialised_list_mib']:.1f} MiB")


if __name__ == "__main__":
    main()
