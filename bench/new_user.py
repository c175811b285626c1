"""A new user's first hour, scripted: a fresh virtual environment, fjrun installed
from this checkout as the README says, the README's commands, then every command of
docs/extending.md's tutorial (with a real ``pip install -e .`` of the tutorial's
plug-in), each output checked. Prints one line per command with its wall time.

    python bench/new_user.py                 # full horizons, as written (minutes)
    python bench/new_user.py --quick         # sim.t_end=0.5 on every simulate/compare
    python bench/new_user.py --reuse-deps /work/venv   # offline: fjrun's dependencies
                                             # from that venv's site-packages (a .pth)

Exit 0 when every command did what the page says, else 1 (the failing command, its
exit code and output shown).
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from test_extending_tutorial import tutorial  # noqa: E402  (the page's files and commands)

# README commands (run from the checkout) and what their output must hold
README = [
    ("fjrun --version", r"^fjrun \d"),
    ("fjrun validate experiments/paper-nominal-proposed.toml", r": ok \(paper-nominal-proposed"),
    ("fjrun compare proposed-vs-dsc", r"proposed vs standard DSC|NOT the paper.s experiments"),
    ("fjrun simulate experiments/paper-nominal-proposed.toml --set controller.kp=100 "
     "--set controller.rbf.nodes=7", r"paper-nominal-proposed"),
    ("fjrun simulate experiments/paper-robust-dsc.toml --set implementation.rate_hz=1000",
     r"paper-robust-dsc"),
    ("fjrun compare proposed-vs-dsc --benchmark two-link", r"two-link"),
    ("fjrun report", r"Runs in"),
]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short horizons (sim.t_end=0.5)")
    ap.add_argument("--reuse-deps", type=Path, help="a venv whose site-packages provide "
                    "fjrun's dependencies (no download)")
    ap.add_argument("--keep", action="store_true", help="keep the temporary folder")
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="fjrun-new-user-"))
    venv = tmp / "venv"
    env = {k: v for k, v in os.environ.items() if not k.startswith(("FJRUN_", "VIRTUAL_ENV"))}
    env.pop("PYTHONPATH", None)
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    env["FJRUN_STORE"] = str(tmp / "results")
    failures = 0

    def run(line: str, cwd: Path, expect: str | None = None, extra: dict | None = None) -> bool:
        nonlocal failures
        words = shlex.split(line)
        e = dict(env, **(extra or {}))
        while words and re.match(r"^[A-Z_]+=", words[0]):
            k, _, v = words.pop(0).partition("=")
            e[k] = v
        if a.quick and words[:1] == ["fjrun"] and words[1:2] in (["simulate"], ["compare"]):
            words += ["--set", "sim.t_end=0.5"]
        t0 = time.perf_counter()
        r = subprocess.run(words, cwd=cwd, env=e, capture_output=True, text=True)
        dt = time.perf_counter() - t0
        ok = r.returncode == 0 and (expect is None or re.search(expect, r.stdout, re.M))
        print(f"{'ok  ' if ok else 'FAIL'} {dt:7.1f} s  {line}", flush=True)
        if not ok:
            failures += 1
            print(f"     exit {r.returncode}\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}")
        return bool(ok)

    t_all = time.perf_counter()
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    if a.reuse_deps:
        site = next((venv / "lib").glob("python3*/site-packages"))
        dep_site = next((a.reuse_deps / "lib").glob("python3*/site-packages"))
        (site / "zz-reused-deps.pth").write_text(str(dep_site) + "\n")
        # the checkout's editable install in that venv must not shadow the one made here
        install = f"python -m pip install --no-deps {ROOT}"
    else:
        install = f"python -m pip install {ROOT}"
    if not run(install, tmp):
        return 1
    for line, expect in README:
        run(line, ROOT, expect)

    files, commands = tutorial()
    work = tmp / "tutorial"
    work.mkdir()
    cwd = work
    for line in commands:
        if line.startswith("mkdir"):
            run(line, cwd)
            for path, body in files.items():
                (work / path).parent.mkdir(parents=True, exist_ok=True)
                (work / path).write_text(body)
            continue
        if line.startswith("cd "):
            cwd = cwd / line.split()[1]
            continue
        if "pip install" in line and a.reuse_deps:
            line = line.replace("install -e .", "install --no-deps -e .")
        expect = {"fjrun validate try.toml": r"try\.toml: ok \(try-ff-pd, ff-pd\)"}.get(line)
        if line.startswith("fjrun compare"):
            expect = r"nominal\s+ff-pd\s+q_l, dq_l, q_r, dq_r\s+ok"
        run(line, cwd, expect)
    print(f"{'all ok' if not failures else f'{failures} failed'}: "
          f"{time.perf_counter() - t_all:.0f} s in all ({tmp})")
    if not a.keep:
        import shutil

        shutil.rmtree(tmp, ignore_errors=True)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
