"""A warm new process, this checkout against another: ``fjrun simulate --force`` of a
paper file, its wall and CPU time, and what it imports.

    python bench/startup.py [OTHER_ROOT] [--runs N] [--spec FILE]

For each checkout (this one, and OTHER_ROOT, e.g. a ``git worktree`` of an older
commit) the spec is run once to fill that checkout's own numba cache (under the
temporary folder), then N times (default 7) interleaved with the other, each in a
new process (``python -m fjrun`` with the checkout first on ``sys.path``, its own
store). Prints per checkout the median wall and CPU (user + system) seconds, the
ratio of the medians (this / other), whether pandas, scipy.linalg and pyarrow were
imported, and the ten costliest imports of one run (``python -X importtime``,
cumulative microseconds of the top-level modules).
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# the command ends with os._exit after its atexit handlers (fjrun.cli.command): the
# probe reports what was imported from one of them
PROBE = ("import atexit, sys, runpy\n"
         "sys.argv = ['fjrun'] + sys.argv[1:]\n"
         "atexit.register(lambda: print('MODULES', *(m for m in ('pandas', 'scipy.linalg', "
         "'pyarrow') if m in sys.modules), file=sys.stderr, flush=True))\n"
         "try:\n    runpy.run_module('fjrun', run_name='__main__')\n"
         "except SystemExit:\n    pass\n")


def _env(root: Path, tmp: Path) -> dict:
    return {**os.environ, "PYTHONPATH": str(root), "XDG_CACHE_HOME": str(tmp / "cache"),
            "COLUMNS": "200"}


def _once(root: Path, tmp: Path, spec: str, extra: list[str] | None = None):
    args = [sys.executable, *(extra or []), "-c", PROBE, "simulate", spec, "--force",
            "--store", str(tmp / "store")]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    out = subprocess.run(args, cwd=root, env=_env(root, tmp), capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if out.returncode != 0:
        raise SystemExit(f"{root}: failed\n{out.stderr[-2000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, out.stderr


def _top_imports(stderr: str, k: int = 10) -> list[tuple[int, str]]:
    rows = []
    for line in stderr.splitlines():
        if line.startswith("import time:") and "self [us]" not in line:
            _, cum, name = line[len("import time:"):].split("|")
            if not name.startswith("  "):  # a top-level import
                rows.append((int(cum), name.strip()))
    return sorted(rows, reverse=True)[:k]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("other", nargs="?", type=Path, help="another checkout to compare with")
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--spec", default="experiments/paper-nominal-proposed.toml")
    a = ap.parse_args()
    roots = [ROOT] + ([a.other.resolve()] if a.other else [])
    with tempfile.TemporaryDirectory() as tmp_s:
        tmps = {r: Path(tmp_s) / str(i) for i, r in enumerate(roots)}
        for r in roots:  # fill each checkout's cache
            _once(r, tmps[r], a.spec)
        times: dict[Path, list[tuple[float, float]]] = {r: [] for r in roots}
        for _ in range(a.runs):
            for r in roots:
                times[r].append(_once(r, tmps[r], a.spec)[:2])
        medians = {}
        for r in roots:
            wall = statistics.median(t for t, _ in times[r])
            cpu = statistics.median(c for _, c in times[r])
            medians[r] = (wall, cpu)
            _, _, err = _once(r, tmps[r], a.spec, ["-X", "importtime"])
            mods = next((ln.split()[1:] for ln in err.splitlines() if ln.startswith("MODULES")),
                        [])
            print(f"{r}: median of {a.runs}: wall {wall:.3f} s, CPU {cpu:.3f} s; imports "
                  f"{', '.join(mods) or 'none'} of pandas, scipy.linalg, pyarrow")
            for cum, name in _top_imports(err):
                print(f"    {cum / 1e6:6.3f} s  {name}")
        if len(roots) == 2:
            (w0, c0), (w1, c1) = medians[roots[0]], medians[roots[1]]
            print(f"ratio this / other: wall {w0 / w1:.3f}, CPU {c0 / c1:.3f}")


if __name__ == "__main__":
    main()
