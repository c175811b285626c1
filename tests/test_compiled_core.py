"""The compiled core: blocks compiled and cached on their own, reached through fixed
C entry points; caches keyed by content; what a process imports and compiles.

The slow parts run in subprocesses that share this machine's numba cache (the
plug-in tests) or a fresh one of their own (the path test, on a cheap run).
"""

import ast
import json
import os
import re
import shutil
import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "plugin-controller"


def _run(code: str, env: dict, cwd: Path, args=()):
    return subprocess.run([sys.executable, "-c", code, *args], env=env, cwd=cwd,
                          capture_output=True, text=True, timeout=900)


def _env(**extra) -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop("FJRUN_NO_JIT", None)
    env.update(extra)
    return env


# ---------------------------------------------------------------- imports


def _import_graph() -> dict[str, set[str]]:
    """fjrun's modules -> the fjrun modules they import, at top level or inside
    functions (not under ``if TYPE_CHECKING``), plus the registry's imports by name."""
    pkg = ROOT / "fjrun"
    mods = {}
    for p in pkg.rglob("*.py"):
        parts = p.relative_to(ROOT).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        mods[name] = p
    graph = {m: set() for m in mods}

    def typing_only(node) -> bool:
        test = getattr(node, "test", None)
        return isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(test)

    for m, p in mods.items():
        here = m if p.name == "__init__.py" else m.rpartition(".")[0]
        todo = [ast.parse(p.read_text())]
        while todo:
            node = todo.pop()
            if typing_only(node):
                continue
            todo.extend(ast.iter_child_nodes(node))
            if isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = here.split(".")[: len(here.split(".")) - node.level + 1]
                    base = ".".join(up + ([base] if base else []))
                for a in node.names:
                    sub = f"{base}.{a.name}"
                    if sub in mods:
                        graph[m].add(sub)
                    elif base in mods:
                        graph[m].add(base)
            elif isinstance(node, ast.Import):
                graph[m].update(a.name for a in node.names if a.name in mods)
    registry = (pkg / "blocks" / "registry.py").read_text()
    graph["fjrun.blocks.registry"].update(
        p for p in re.findall(r'"(fjrun\.[\w.]+)"', registry) if p in mods)
    return graph


def _cycles(graph) -> list[list[str]]:
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in graph[v]:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycles():
    """Not one, counting the imports inside functions and the registry's by name."""
    assert _cycles(_import_graph()) == []


def test_cycle_finder_finds_a_planted_cycle():
    graph = _import_graph()
    graph["fjrun.blocks.layout"].add("fjrun.spec")  # spec -> ... -> layout -> spec
    assert any("fjrun.spec" in c and "fjrun.blocks.layout" in c for c in _cycles(graph))


LIGHT = ["--help", "schema", "validate experiments/panda-proposed.toml",
         "validate experiments/two-link-robust-proposed.toml", "store verify --store {store}",
         "report --store {store}"]


@pytest.mark.parametrize("command", LIGHT)
def test_light_commands_never_import_numba(command, tmp_path):
    store = tmp_path / "store"
    store.mkdir()
    (store / ".keep").write_text("")
    code = textwrap.dedent("""
        import atexit, sys
        atexit.register(lambda: print("MODULES", "numba" in sys.modules,
                                      "pandas" in sys.modules, file=sys.stderr))
        from fjrun.cli import main
        main(sys.argv[1:])
    """)
    out = _run(code, _env(), ROOT, command.format(store=store).split())
    assert "MODULES False" in out.stderr, out.stderr[-2000:]
    assert "Traceback" not in out.stderr


# ---------------------------------------------------------------- what a run loads


def test_a_run_loads_only_the_kernels_it_uses(tmp_path):
    """A single-link DSC run on dopri5 compiles or loads no tree kernel, no other
    controller's kernels and no other solver."""
    code = textwrap.dedent("""
        import json, sys
        from fjrun.spec import spec_from_dict
        from fjrun.simulation import simulate
        r = simulate(spec_from_dict({"name": "x", "controller": {"kind": "dsc"},
                                     "sim": {"t_end": 0.05, "method": "dopri5"}}))
        from fjrun.blocks.controllers import proposed, backstepping
        from fjrun.dynamics import tree
        compiled = lambda mod: sorted(  # its own kernels with compiled code in this process
            k for k, v in vars(mod).items() if getattr(v, "signatures", None)
            and v.py_func.__module__ == mod.__name__)
        print(json.dumps({
            "rosenbrock": "fjrun.solvers.rosenbrock" in sys.modules,
            "proposed": compiled(proposed), "backstepping": compiled(backstepping),
            "tree": compiled(tree), "itae": r.metrics["itae"]}))
    """)
    out = _run(code, _env(), tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["rosenbrock"] is False
    assert got["proposed"] == [] and got["backstepping"] == [] and got["tree"] == []
    assert got["itae"] > 0


def _cache_files(root: Path) -> dict[str, float]:
    return {str(p.relative_to(root)): p.stat().st_mtime_ns for p in root.rglob("*")
            if p.suffix in (".nbi", ".nbc")}


def test_one_cache_per_content_not_per_path(tmp_path):
    """Two copies of fjrun at two paths, one cache: the second compiles nothing."""
    cache = tmp_path / "numba"
    code = textwrap.dedent("""
        from fjrun.spec import spec_from_dict
        from fjrun.simulation import simulate
        r = simulate(spec_from_dict({"name": "x", "controller": {"kind": "open-loop"},
                                     "sim": {"t_end": 0.01, "method": "rk4"}}))
        print(r.metrics["itae"])
    """)
    outs = []
    for copy in ("a", "b"):
        dest = tmp_path / copy
        shutil.copytree(ROOT / "fjrun", dest / "fjrun",
                        ignore=shutil.ignore_patterns("__pycache__"))
        before = _cache_files(cache) if cache.is_dir() else {}
        out = _run(code, _env(PYTHONPATH=str(dest), NUMBA_CACHE_DIR=str(cache),
                              FJRUN_CACHE_DIR=str(tmp_path / "abi")), tmp_path)
        assert out.returncode == 0, out.stderr[-3000:]
        outs.append(out.stdout.strip())
        after = _cache_files(cache)
        if copy == "a":
            assert after, "the first copy compiled nothing"
        else:
            assert after == before  # no file written or rewritten
    assert outs[0] == outs[1]


# ---------------------------------------------------------------- plug-ins


def _visible_copy(tmp: Path) -> tuple[Path, Path]:
    """A copy of the example plug-in's source and a dist-info that makes its entry
    point visible to importlib.metadata (what pip would write)."""
    src = tmp / "src"
    shutil.copytree(EXAMPLE / "src", src)
    meta = tomllib.loads((EXAMPLE / "pyproject.toml").read_text())["project"]
    dist = tmp / "site" / f"{meta['name'].replace('-', '_')}-{meta['version']}.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text(
        f"Metadata-Version: 2.1\nName: {meta['name']}\nVersion: {meta['version']}\n")
    lines = []
    for group, eps in meta["entry-points"].items():
        lines += [f"[{group}]"] + [f"{k} = {v}" for k, v in eps.items()]
    (dist / "entry_points.txt").write_text("\n".join(lines) + "\n")
    return src, tmp / "site"


PLUGIN_RUN = textwrap.dedent("""
    import json, sys, time
    from fjrun.spec import spec_from_dict
    from fjrun.simulation import simulate
    t0 = time.perf_counter()
    spec = spec_from_dict({"name": "plug", "controller": {"kind": "my-pd"},
                           "sim": {"t_end": 0.5}})
    r = simulate(spec, sys.argv[1])
    from fjrun import _jit
    # fjrun's own kernels that this process compiled (not loaded from the cache)
    missed = sorted({d.py_func.__module__ for d in _jit._dispatchers.values()
                     if d.py_func.__module__.startswith("fjrun.")
                     and sum(d.stats.cache_misses.values())})
    print(json.dumps({"id": r.run_id, "status": r.status, "itae": r.metrics["itae"],
                      "s": time.perf_counter() - t0, "compiled": missed}))
""")


def test_an_edited_plugin_is_a_new_run_and_compiles_alone(tmp_path):
    """The example plug-in, run, edited (one constant of its kernel), run again without
    --force: a new run id and the new code's result, never the stored one; fjrun's
    own compiled files are not touched by either run."""
    from fjrun._jit import cache_dir

    src, site = _visible_copy(tmp_path)
    env = _env(PYTHONPATH=os.pathsep.join([str(ROOT), str(site), str(src)]))
    env.pop("FJRUN_NO_PLUGINS", None)
    env["NUMBA_CACHE_DIR"] = str(cache_dir())
    store = tmp_path / "store"
    warm = _run(PLUGIN_RUN, env, tmp_path, [str(store)])  # compiles what is missing
    assert warm.returncode == 0, warm.stderr[-3000:]
    first = json.loads(warm.stdout.strip().splitlines()[-1])
    ours = {k: v for k, v in _cache_files(cache_dir()).items() if "fjrun_my_pd" not in k}
    again = json.loads(_run(PLUGIN_RUN, env, tmp_path, [str(store)]).stdout.splitlines()[-1])
    assert again["id"] == first["id"] and again["status"] == "cached"
    mod = src / "fjrun_my_pd" / "__init__.py"
    text = mod.read_text()
    edited = text.replace("+ w[og + i])", "+ 1.5 * w[og + i])")  # gravity feedforward x1.5
    assert edited != text
    mod.write_text(edited)
    out = _run(PLUGIN_RUN, env, tmp_path, [str(store)])
    assert out.returncode == 0, out.stderr[-3000:]
    new = json.loads(out.stdout.strip().splitlines()[-1])
    assert new["id"] != first["id"]
    assert new["status"] == "ok" and new["itae"] != first["itae"]
    assert new["compiled"] == []  # none of fjrun's own kernels compiled again
    after = _cache_files(cache_dir())
    # fjrun's compiled files: none rewritten (other tests may add their own meanwhile)
    assert {k: after.get(k) for k in ours} == ours
    assert any("fjrun_my_pd" in k for k in _cache_files(cache_dir()))


# an actuator block of another package: applies half the commanded torque
HALF_ACTUATOR = textwrap.dedent('''
    """Actuator kind 'half': applies half the commanded torque."""
    from fjrun._jit import jit
    from fjrun.blocks.layout import IT_N, Y_TAU, Y_TAUCMD
    from fjrun.blocks.types import Packed

    KIND = "half"


    def pack(spec, n):
        return Packed()


    @jit
    def apply(t, x, y, w, it, fp, b):
        n = it[IT_N]
        for i in range(n):
            y[Y_TAU * n + i] = 0.5 * y[Y_TAUCMD * n + i]
''')


def test_plugins_of_every_stage_are_discovered(tmp_path, monkeypatch):
    """One entry-point group per stage; each candidate checked against its stage's
    Protocol, a missing hook named in one line."""
    from types import SimpleNamespace

    from fjrun.blocks import plugins
    from fjrun.blocks.registry import Stage

    mod = tmp_path / "fjrun_test_blocks"
    mod.mkdir()
    (mod / "__init__.py").write_text("")
    (mod / "act.py").write_text(HALF_ACTUATOR)
    (mod / "bad.py").write_text("def pack(spec, n, velocities):\n    return None\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    groups = {"fjrun.actuators": [SimpleNamespace(name="half", value="fjrun_test_blocks.act",
                                                  dist=None)],
              "fjrun.sensors": [SimpleNamespace(name="noisy", value="fjrun_test_blocks.bad",
                                                dist=None)]}
    monkeypatch.setattr(plugins, "_entry_points", lambda group="": groups.get(group, []))
    act = Stage("actuator", {"direct": "fjrun.blocks.actuators.direct"})
    sens = Stage("sensor", {"ideal": "fjrun.blocks.sensors.ideal"})
    assert act.kinds == ("direct", "half") and act.is_plugin("half")
    with pytest.warns(UserWarning, match="missing measure"):
        assert sens.kinds == ("ideal",)
    assert "noisy" in plugins.REJECTED and "\n" not in plugins.REJECTED["noisy"]


def test_a_plugin_actuator_runs_in_the_loop(tmp_path):
    """An actuator kind from another package (entry-point group fjrun.actuators),
    chosen with implementation.actuator: compiled on its own and applied in the loop
    (the applied torque is half the commanded one at every stored sample)."""
    pkg = tmp_path / "src" / "fjrun_half"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text(HALF_ACTUATOR)
    dist = tmp_path / "site" / "fjrun_half-0.1.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: fjrun-half\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[fjrun.actuators]\nhalf = fjrun_half\n")
    code = textwrap.dedent("""
        import json
        import numpy as np
        from fjrun.spec import spec_from_dict
        from fjrun.simulation import simulate
        spec = spec_from_dict({"name": "h", "controller": {"kind": "pd"},
                               "implementation": {"actuator": "half"},
                               "sim": {"t_end": 0.2}})
        ts = simulate(spec).timeseries
        print(json.dumps({"ratio": float(np.max(np.abs(ts["tau_1"] - 0.5 * ts["tau_cmd_1"]))),
                          "cmd": float(np.max(np.abs(ts["tau_cmd_1"])))}))
    """)
    env = _env(PYTHONPATH=os.pathsep.join([str(ROOT), str(tmp_path / "site"),
                                           str(tmp_path / "src")]))
    env.pop("FJRUN_NO_PLUGINS", None)
    out = _run(code, env, tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["cmd"] > 1.0 and got["ratio"] == 0.0
    bad = _run("from fjrun.spec import spec_from_dict; spec_from_dict({'name': 'h', "
               "'implementation': {'actuator': 'hlaf'}})", env, tmp_path)
    assert "did you mean 'half'" in bad.stderr


def test_importing_a_plugin_module_first_keeps_it(tmp_path):
    """Importing a plug-in's module (or a block module) before anything asks for the
    registry's kinds prints no warning and drops no plug-in (discovery runs on first
    use, not at import)."""
    src, site = _visible_copy(tmp_path)
    env = _env(PYTHONPATH=os.pathsep.join([str(ROOT), str(site), str(src)]))
    env.pop("FJRUN_NO_PLUGINS", None)
    code = textwrap.dedent("""
        import warnings
        warnings.simplefilter("error")  # any warning fails the run
        import fjrun_my_pd  # the plug-in's module first
        import fjrun.blocks.controllers.pd, fjrun.blocks.plants.dispatch
        from fjrun.blocks import registry
        print("my-pd" in registry.CONTROLLERS.kinds)
    """)
    out = _run(code, env, tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip() == "True" and "skipped" not in out.stderr


def test_one_table_of_methods():
    """The spec's method names, the sampled-data check and the drivers all come from
    fjrun.solvers.METHODS; each method's statistics use scipy's names."""
    import typing

    from fjrun import solvers
    from fjrun.simulation import simulate
    from fjrun.spec import SAMPLED_METHODS, Sim, spec_from_dict

    assert typing.get_args(Sim.model_fields["method"].annotation) == solvers.METHOD_NAMES
    assert SAMPLED_METHODS == solvers.SAMPLED_METHODS
    for name, m in solvers.METHODS.items():
        assert callable(m.runner())
        stats = simulate(spec_from_dict({"name": "x", "controller": {"kind": "pd"},
                                         "sim": {"t_end": 0.05, "method": name}})).stats
        assert stats["method"] == name and stats["nfev"] > 0 and "naccept" in stats
        if name == "ros34pw2":
            assert {"njev", "nlu"} <= set(stats)


def test_fjrun_compile_stores_nothing(tmp_path, capsys, monkeypatch):
    """`fjrun compile SPEC` compiles (or loads) what the spec runs, writes no run."""
    from fjrun.cli import main

    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exc:
        main(["compile", str(ROOT / "experiments" / "paper-nominal-dsc.toml")])
    assert exc.value.code == 0
    assert "paper-nominal-dsc.toml: compiled (dsc, single-link, ros34pw2)" in capsys.readouterr().out
    assert not (tmp_path / "results").exists()
