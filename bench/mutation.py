"""Mutation testing of fjrun's numerical core (not in CI): how many planted one-token
bugs does the fast numerical test subset catch?

A small AST mutator (mutmut's configuration does not fit a numba code base whose
kernels can run as plain Python): for each target file it lists every mutant of

- arithmetic operators (+ <-> -, * <-> /, ** -> *, // -> /), augmented assignments,
- comparisons (< <-> <=, > <-> >=, == <-> !=, is <-> is not, in <-> not in),
- boolean operators (and <-> or), unary minus and ``not`` removed,
- numeric constants (0 -> 1, 1 -> 0, other ints n -> n + 1, floats x -> 2 x, 0.0 -> 1.0),
  True <-> False,
- a call statement removed (``os.fsync(fd)`` -> ``pass``),

writes one mutant at a time into a copy of the repository, and runs the chosen tests
against it in a forked child (numpy, scipy, pandas, pyarrow and pytest are imported
once in the parent; fjrun is imported fresh in every child). A mutant is killed when
a test fails or it runs past the timeout (timeouts are counted separately).

Default: kernels as plain Python (``FJRUN_NO_JIT=1``; a compiled run would recompile
every mutant, ~1 min each: ``--jit`` does that, for small samples). Targets and their
tests are configurable, so the script can be repointed when the kernels move:

    python bench/mutation.py                          # every default target, all mutants
    python bench/mutation.py --sample 80 --seed 1     # a random sample across targets
    python bench/mutation.py --per-target 5 --seed 2  # 5 random mutants from each target
    python bench/mutation.py --target fjrun/metrics.py --tests tests/test_metrics_known.py
    python bench/mutation.py --target "fjrun/store_files.py::_atomic_write,_fsync_dir" \\
        --tests tests/test_store_publish.py --list    # list the mutants only

Output: one line per mutant, a summary (score = killed / all), and the survivors;
``--json PATH`` writes them all.
"""

from __future__ import annotations

import argparse
import ast
import copy
import json
import os
import random
import shlex
import shutil
import signal
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# target file[::function,...] -> pytest arguments (relative to the repository root)
KA = "tests/test_known_answers.py"
SOLVERS = ["tests/test_solver_accuracy.py", "-k", "exact or short"]
DEFAULT_TARGETS = [
    # the blocks core: the compiled functions of each block and its packing
    ("fjrun/blocks/controllers/proposed.py::rbf_flat,rbf,net_out,observer_outputs,"
     "link_law_and_surfaces,motor_torque,update,pack,"
     "rbf_centres,_net", [KA]),
    ("fjrun/blocks/controllers/dsc.py::output,update,pack", [KA, "-k", "dsc"]),
    ("fjrun/blocks/plants/single_link.py::mass_matrix,coriolis,gravity,pack,potential", [KA]),
    ("fjrun/blocks/plants/dispatch.py", [KA]),
    ("fjrun/blocks/signals.py", [KA]),
    ("fjrun/blocks/linalg.py", [KA]),
    ("fjrun/blocks/loop.py::closed_loop,loop_signals,controller_only,rhs,signals_on_grid,_signals", [KA]),
    ("fjrun/solvers/explicit.py", SOLVERS),
    ("fjrun/solvers/rosenbrock.py", SOLVERS),
    ("fjrun/metrics.py", ["tests/test_metrics_known.py"]),
    ("fjrun/store_files.py::_atomic_write,_fsync_dir", ["tests/test_store_publish.py",
                                                   "tests/test_store_maintenance.py"]),
]

BINOP_SWAP = {ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult,
              ast.Pow: ast.Mult, ast.FloorDiv: ast.Div}
CMP_SWAP = {ast.Lt: ast.LtE, ast.LtE: ast.Lt, ast.Gt: ast.GtE, ast.GtE: ast.Gt,
            ast.Eq: ast.NotEq, ast.NotEq: ast.Eq, ast.Is: ast.IsNot, ast.IsNot: ast.Is,
            ast.In: ast.NotIn, ast.NotIn: ast.In}
BOOL_SWAP = {ast.And: ast.Or, ast.Or: ast.And}


@dataclass
class Mutant:
    file: str
    line: int
    kind: str
    original: str
    mutated: str
    start: tuple[int, int]
    end: tuple[int, int]
    status: str = ""
    seconds: float = 0.0

    @property
    def where(self) -> str:
        return f"{self.file}:{self.line}"


def _docstring_ids(tree) -> set[int]:
    ids = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.FunctionDef, ast.ClassDef, ast.AsyncFunctionDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                ids.add(id(body[0].value))
    return ids


def _skip_ids(tree) -> set[int]:
    """Nodes never mutated: docstrings, annotations, decorators, f-string parts."""
    skip = _docstring_ids(tree)
    for node in ast.walk(tree):
        parts = []
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            parts += node.decorator_list + ([node.returns] if node.returns else [])
            parts += [a.annotation for a in node.args.args + node.args.kwonlyargs if a.annotation]
        if isinstance(node, ast.AnnAssign):
            parts.append(node.annotation)
        if isinstance(node, ast.JoinedStr):
            parts.append(node)
        for p in parts:
            skip |= {id(n) for n in ast.walk(p)}
    return skip


def _roots(tree, funcs):
    if not funcs:
        return [tree]
    found = [n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))
             and n.name in funcs]
    missing = set(funcs) - {n.name for n in found}
    if missing:
        raise SystemExit(f"mutation: no function {sorted(missing)} in the target")
    return found


def _variants(node):
    """(kind, mutated node) pairs for one AST node."""
    out = []
    if isinstance(node, ast.BinOp) and type(node.op) in BINOP_SWAP:
        m = copy.deepcopy(node)
        m.op = BINOP_SWAP[type(node.op)]()
        out.append(("binop", m))
    elif isinstance(node, ast.AugAssign) and type(node.op) in BINOP_SWAP:
        m = copy.deepcopy(node)
        m.op = BINOP_SWAP[type(node.op)]()
        out.append(("augassign", m))
    elif isinstance(node, ast.Compare):
        for k, op in enumerate(node.ops):
            if type(op) in CMP_SWAP:
                m = copy.deepcopy(node)
                m.ops[k] = CMP_SWAP[type(op)]()
                out.append(("compare", m))
    elif isinstance(node, ast.BoolOp):
        m = copy.deepcopy(node)
        m.op = BOOL_SWAP[type(node.op)]()
        out.append(("boolop", m))
    elif isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.Not)):
        out.append(("unary", copy.deepcopy(node.operand)))
    elif isinstance(node, ast.Constant):
        v = node.value
        if isinstance(v, bool):
            out.append(("constant", ast.Constant(not v)))
        elif isinstance(v, int):
            out.append(("constant", ast.Constant(1 if v == 0 else 0 if v == 1 else v + 1)))
        elif isinstance(v, float):
            out.append(("constant", ast.Constant(1.0 if v == 0.0 else 2.0 * v)))
    elif isinstance(node, ast.Expr) and isinstance(node.value, ast.Call):
        out.append(("delete-call", ast.Pass()))
    return out


def list_mutants(file: str, funcs: list[str], root: Path) -> list[Mutant]:
    src = (root / file).read_text()
    tree = ast.parse(src)
    skip = _skip_ids(tree)
    lines = src.splitlines()
    seen = set()
    mutants = []
    for top in _roots(tree, funcs):
        for node in ast.walk(top):
            if id(node) in skip or id(node) in seen or not hasattr(node, "lineno"):
                continue
            seen.add(id(node))
            for kind, new in _variants(node):
                text = ast.unparse(new)
                if not isinstance(node, ast.stmt):
                    text = f"({text})"
                mutants.append(Mutant(
                    file=file, line=node.lineno, kind=kind,
                    original=lines[node.lineno - 1].strip(),
                    mutated=text if len(text) < 160 else text[:157] + "...",
                    start=(node.lineno, node.col_offset), end=(node.end_lineno, node.end_col_offset),
                ))
                mutants[-1]._text = text  # full replacement text (not in the report)
    return mutants


def apply(src: str, m: Mutant) -> str:
    """The source with the node's span (UTF-8 byte columns) replaced by the mutant."""
    raw = src.encode()
    starts = [0]
    for line in src.encode().splitlines(keepends=True):
        starts.append(starts[-1] + len(line))
    a = starts[m.start[0] - 1] + m.start[1]
    b = starts[m.end[0] - 1] + m.end[1]
    return (raw[:a] + m._text.encode() + raw[b:]).decode()


def _preimport():
    import numpy  # noqa: F401
    import pandas  # noqa: F401
    import pyarrow  # noqa: F401
    import pyarrow.parquet  # noqa: F401
    import pydantic  # noqa: F401
    import pytest  # noqa: F401
    import scipy.integrate  # noqa: F401
    import scipy.linalg  # noqa: F401
    import scipy.optimize  # noqa: F401


def run_tests(pytest_args: list[str], timeout: float) -> tuple[str, float]:
    """Run pytest in a forked child; 'survived' (tests pass), 'killed' or 'timeout'."""
    t0 = time.perf_counter()
    pid = os.fork()
    if pid == 0:  # child
        code = 3
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 1)
            os.dup2(devnull, 2)
            import pytest

            code = int(pytest.main(["-x", "-q", "-p", "no:cacheprovider", *pytest_args]))
        finally:
            os._exit(code)
    deadline = t0 + timeout
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            code = os.waitstatus_to_exitcode(status)
            return ("survived" if code == 0 else "killed"), time.perf_counter() - t0
        if time.perf_counter() > deadline:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            return "timeout", time.perf_counter() - t0
        time.sleep(0.02)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--target", action="append", default=[],
                    help="file[::func,func] to mutate (repeatable; pairs with --tests)")
    ap.add_argument("--tests", action="append", default=[],
                    help="pytest arguments for the matching --target, one string (shell quoting)")
    ap.add_argument("--sample", type=int, default=0, help="random sample of this many mutants")
    ap.add_argument("--per-target", type=int, default=0,
                    help="random sample of this many mutants from each target")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--match", action="append", default=[],
                    help="only mutants whose 'file:line kind mutated' contains this (repeatable)")
    ap.add_argument("--timeout-factor", type=float, default=4.0,
                    help="a mutant's tests may take this many times the clean run")
    ap.add_argument("--jit", action="store_true", help="compiled kernels (slow: recompiles)")
    ap.add_argument("--list", action="store_true", help="list the mutants, run nothing")
    ap.add_argument("--json", type=Path, help="write every mutant and its status here")
    args = ap.parse_args(argv)

    if args.target:
        if len(args.tests) != len(args.target):
            ap.error("give one --tests for each --target")
        targets = [(t, shlex.split(s)) for t, s in zip(args.target, args.tests, strict=True)]
    else:
        targets = DEFAULT_TARGETS

    groups = []
    for spec, tests in targets:
        file, _, funcs = spec.partition("::")
        ms = list_mutants(file, [f for f in funcs.split(",") if f], ROOT)
        groups.append((file, tests, ms))
    if args.match:
        groups = [(f, t, [m for m in ms if any(k in f"{m.where} {m.kind} {m.mutated}"
                                               for k in args.match)]) for f, t, ms in groups]
    everything = [m for _, _, ms in groups for m in ms]
    chosen = everything
    rng = random.Random(args.seed)
    if args.per_target:
        chosen = [m for _, _, ms in groups for m in rng.sample(ms, min(args.per_target, len(ms)))]
    elif args.sample and args.sample < len(everything):
        chosen = rng.sample(everything, args.sample)
    chosen_ids = {id(m) for m in chosen}
    print(f"{len(everything)} mutants in {len(groups)} targets; running {len(chosen)}"
          f" ({'compiled' if args.jit else 'FJRUN_NO_JIT=1'})")
    if args.list:
        for m in everything:
            print(f"{m.where:40s} {m.kind:12s} {m.original[:60]:60s} -> {m.mutated[:60]}")
        return 0

    work = Path(tempfile.mkdtemp(prefix="fjrun-mutation-"))
    ignore = shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc", ".pytest_cache")
    for name in ("fjrun", "tests"):
        shutil.copytree(ROOT / name, work / name, ignore=ignore)
    shutil.copy(ROOT / "pyproject.toml", work / "pyproject.toml")
    if not args.jit:
        os.environ["FJRUN_NO_JIT"] = "1"
    # numba's caches and the generated block dispatch of the copy stay in the copy
    os.environ["NUMBA_CACHE_DIR"] = str(work / ".cache" / "numba")
    os.environ["FJRUN_CACHE_DIR"] = str(work / ".cache" / "dispatch")
    os.environ["PYTHONPATH"] = str(work)
    # pytest's entry-point plugins (hypothesis: ~6 s an import) are not needed here
    os.environ["PYTEST_DISABLE_PLUGIN_AUTOLOAD"] = "1"
    sys.path.insert(0, str(work))
    os.chdir(work)
    _preimport()

    t_all = time.perf_counter()
    try:
        for file, tests, ms in groups:
            todo = [m for m in ms if id(m) in chosen_ids]
            if not todo:
                continue
            status, clean = run_tests(tests, timeout=1800)
            if status != "survived":
                print(f"clean run of {tests} fails on the unmutated code: fix that first")
                return 1
            timeout = max(10.0, args.timeout_factor * clean)
            print(f"-- {file}: {len(todo)} mutants, tests {' '.join(tests)} "
                  f"(clean run {clean:.1f} s, timeout {timeout:.0f} s)", flush=True)
            path = work / file
            original = path.read_text()
            try:
                for m in todo:
                    path.write_text(apply(original, m))
                    m.status, m.seconds = run_tests(tests, timeout)
                    print(f"{m.status:9s} {m.seconds:5.1f}s {m.where:36s} {m.kind:11s} "
                          f"{m.original[:50]!s:50s} -> {m.mutated[:50]}", flush=True)
            finally:
                path.write_text(original)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    wall = time.perf_counter() - t_all

    ran = [m for m in chosen if m.status]
    killed = [m for m in ran if m.status in ("killed", "timeout")]
    survived = [m for m in ran if m.status == "survived"]
    print(f"\n{len(ran)} mutants run in {wall:.0f} s: {len(killed)} killed "
          f"({sum(m.status == 'timeout' for m in ran)} by timeout), {len(survived)} survived; "
          f"score {len(killed) / max(len(ran), 1):.1%}")
    by_file = {}
    for m in ran:
        k, n = by_file.get(m.file, (0, 0))
        by_file[m.file] = (k + (m.status != "survived"), n + 1)
    for f, (k, n) in by_file.items():
        print(f"  {f:36s} {k:4d} / {n:4d}  {k / n:.0%}")
    if survived:
        print("\nsurvivors:")
        for m in survived:
            print(f"  {m.where:36s} {m.kind:11s} {m.original}  ->  {m.mutated}")
    if args.json:
        args.json.write_text(json.dumps([asdict(m) for m in ran], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
