"""What a new user pays, from a fresh clone: install, first compile, a new process,
a plug-in and its edit loop. Everything in a temporary folder: a clone of this
checkout's HEAD, a new virtual environment and empty caches.

    python bench/first_use.py                 # all steps (about 3-6 minutes on 2 cores)
    python bench/first_use.py --keep DIR      # keep the clone, venv and caches in DIR

Prints one line per step (wall seconds) and a table:

1. ``pip install . && fjrun compare proposed-vs-dsc`` (the README's first command),
   and the compare alone again (warm): the compile part is the difference;
2. a new process: ``fjrun simulate experiments/paper-nominal-proposed.toml --force``
   (median of 5; it must compile nothing: the cache files are counted before and
   after), ``fjrun --help``, ``fjrun validate`` of the two-link spec (and of the Panda
   spec where the ``robots`` extra is installed: ``--robots`` installs it);
3. the first sampled-data run after it (``--set implementation.rate_hz=1000`` on a
   paper file);
4. ``pip install -e examples/plugin-controller`` (a copy), its first run, one constant of its
   kernel edited, the next run (no ``--force``): a new result, and fjrun's own
   compiled files untouched (their names and times before and after).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(cmd: str, env: dict, cwd: Path, check: bool = True) -> tuple[float, str]:
    t0 = time.perf_counter()
    out = subprocess.run(cmd, shell=True, env=env, cwd=cwd, capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if check and out.returncode != 0:
        raise SystemExit(f"failed ({out.returncode}): {cmd}\n{out.stdout[-3000:]}\n"
                         f"{out.stderr[-3000:]}")
    return dt, out.stdout + out.stderr


def cache_files(root: Path) -> dict[str, int]:
    if not root.is_dir():
        return {}
    return {str(p.relative_to(root)): p.stat().st_mtime_ns for p in root.rglob("*.nb*")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keep", type=Path, help="work in this folder and keep it")
    ap.add_argument("--robots", action="store_true",
                    help="also install the robots extra (Pinocchio) and validate the Panda")
    a = ap.parse_args()
    work = a.keep or Path(tempfile.mkdtemp(prefix="fjrun-first-"))
    work.mkdir(parents=True, exist_ok=True)
    clone, venv, cache = work / "fjrun", work / "venv", work / "cache"
    for p in (clone, venv, cache):
        shutil.rmtree(p, ignore_errors=True)
    subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("FJRUN_", "NUMBA_"))}
    env.update(XDG_CACHE_HOME=str(cache), PATH=f"{venv / 'bin'}{os.pathsep}{env['PATH']}",
               VIRTUAL_ENV=str(venv), PYTHONDONTWRITEBYTECODE="")
    rows = []

    def step(name, cmd, cwd=clone, check=True):
        dt, out = run(cmd, env, cwd, check)
        rows.append((name, dt))
        print(f"{dt:8.2f} s  {name}", flush=True)
        return dt, out

    numba_cache = cache / "fjrun" / "numba"
    t_inst, _ = step("pip install .", "python3 -m pip install -q .")
    if a.robots:
        step("pip install '.[robots]'", "python3 -m pip install -q '.[robots]'")
    t_cmp, _ = step("fjrun compare proposed-vs-dsc (first)", "python3 -m fjrun compare proposed-vs-dsc")
    t_warm, _ = step("fjrun compare proposed-vs-dsc into a new store (warm)",
                     f"python3 -m fjrun compare proposed-vs-dsc --store {work / 'store2'}")
    print(f"{t_inst + t_cmp:8.2f} s  README first command in all; compile part "
          f"{t_cmp - t_warm:.2f} s", flush=True)
    before = cache_files(numba_cache)
    times = []
    for _ in range(5):
        dt, _ = run("fjrun simulate experiments/paper-nominal-proposed.toml --force", env, clone)
        times.append(dt)
    new = set(cache_files(numba_cache)) - set(before)
    rows.append(("new process: simulate paper-nominal-proposed --force (median of 5)",
                 statistics.median(times)))
    print(f"{statistics.median(times):8.2f} s  new process simulate (median of 5; "
          f"{len(new)} cache files written)", flush=True)
    checks = [("fjrun --help", "fjrun --help"),
              ("fjrun validate experiments/two-link-robust-proposed.toml",
               "fjrun validate experiments/two-link-robust-proposed.toml")]
    if run("python3 -c 'import pinocchio'", env, clone, check=False)[1].strip() == "":
        checks.append(("fjrun validate experiments/panda-proposed.toml",
                       "fjrun validate experiments/panda-proposed.toml"))
    for name, cmd in checks:
        ts = [run(cmd, env, clone)[0] for _ in range(3)]
        rows.append((name + " (median of 3)", statistics.median(ts)))
        print(f"{statistics.median(ts):8.2f} s  {name}", flush=True)
    step("first sampled-data run (paper-robust-dsc, rate_hz=1000)",
         "fjrun simulate experiments/paper-robust-dsc.toml --set implementation.rate_hz=1000")
    plug = work / "plugin"
    shutil.rmtree(plug, ignore_errors=True)
    shutil.copytree(clone / "examples" / "plugin-controller", plug)
    step("pip install -e examples/plugin-controller", f"python3 -m pip install -q -e {plug}")
    spec = work / "plug.toml"
    # the solver the Quick start compiled: what the plug-in's runs compile is the plug-in
    spec.write_text('name = "plug"\n[controller]\nkind = "my-pd"\n[sim]\nmethod = "ros34pw2"\n')
    ours = {k: v for k, v in cache_files(numba_cache).items() if "my_pd" not in k}
    _, out1 = step("plug-in: first run", f"fjrun simulate {spec} --json")
    mid = {k: v for k, v in cache_files(numba_cache).items() if "my_pd" not in k}
    mod = plug / "src" / "fjrun_my_pd" / "__init__.py"
    mod.write_text(mod.read_text().replace("+ w[og + i])", "+ 1.5 * w[og + i])"))
    _, out2 = step("plug-in: next run after an edit (no --force)", f"fjrun simulate {spec} --json")
    after = {k: v for k, v in cache_files(numba_cache).items() if "my_pd" not in k}
    print(f"fjrun's own compiled files untouched by the plug-in's first run: {mid == ours}, "
          f"by its edited run: {after == mid} ({len(ours)} files)")
    for label, out in (("first", out1), ("edited", out2)):
        r = json.loads(out[out.index("{"):])["runs"][0]
        print(f"plug-in {label} run: id {r['run_id']}, status {r['status']}, "
              f"ITAE {r['metrics']['itae']:.6g}")
    print("\n| step | s |\n|---|---|")
    for name, dt in rows:
        print(f"| {name} | {dt:.2f} |")
    if a.keep is None:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
