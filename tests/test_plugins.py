"""Controllers from other packages: entry-point group ``fjrun.controllers``.

The example package examples/plugin-controller (kind ``my-pd``) is made visible to
``importlib.metadata`` exactly as an installed one: a ``*.dist-info`` folder with
its METADATA and entry_points.txt (written from the package's own pyproject.toml)
on the path, next to its source. That needs no build backend and no network, so
it works offline on a fresh machine; ``test_pip_install_of_the_example`` also
installs it with pip where the ``wheel`` package is available.
"""

import json
import os
import subprocess
import sys
import textwrap
import tomllib
import warnings
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from reference import baselines as ref

from fjrun.blocks import plugins

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "plugin-controller"


def _visible(tmp: Path) -> Path:
    """A dist-info of the example package in tmp (what pip would write)."""
    meta = tomllib.loads((EXAMPLE / "pyproject.toml").read_text())["project"]
    dist = tmp / f"{meta['name'].replace('-', '_')}-{meta['version']}.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text(
        f"Metadata-Version: 2.1\nName: {meta['name']}\nVersion: {meta['version']}\n")
    lines = []
    for group, eps in meta["entry-points"].items():
        lines.append(f"[{group}]")
        lines += [f"{k} = {v}" for k, v in eps.items()]
    (dist / "entry_points.txt").write_text("\n".join(lines) + "\n")
    return tmp


def _env(tmp: Path, site: Path) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), str(site), str(EXAMPLE / "src")])
    # this machine's compile cache: a plug-in compiles on its own (its entry points
    # and kernels), so fjrun's cached loop, solvers and blocks serve it unchanged
    from fjrun._jit import cache_dir

    env["NUMBA_CACHE_DIR"] = str(cache_dir())
    env.pop("FJRUN_NO_PLUGINS", None)
    return env


def _run(args, env, cwd):
    return subprocess.run([sys.executable, *args], env=env, cwd=cwd, capture_output=True,
                          text=True, timeout=900)


# ---------------------------------------------------------------- contract checks


def _module(**over):
    from fjrun._jit import jit
    from fjrun.blocks.controllers import pd

    attrs = {a: getattr(pd, a) for a in plugins.REQUIRED}
    attrs["KIND"] = "pd"  # optional; where given it must be the kind
    attrs.update(over)
    return SimpleNamespace(**attrs), jit


def test_contract_accepts_a_conforming_module():
    mod, _ = _module()
    plugins.check_module("pd", mod)


@pytest.mark.parametrize(("over", "message"), [
    ({"KIND": "other"}, "module KIND is 'other'"),
    ({"output": lambda *a: None}, "output is not marked"),
    ({"Spec": None}, "Spec has no 'kind' field"),
])
def test_contract_refusals(over, message):
    mod, _ = _module(**over)
    with pytest.raises(plugins.PluginError, match=message):
        plugins.check_module("pd", mod)


def test_contract_missing_attributes():
    mod, _ = _module()
    del mod.update, mod.pack
    with pytest.raises(plugins.PluginError, match="missing pack, update"):
        plugins.check_module("pd", mod)


def test_broken_plugins_are_skipped_with_a_warning(monkeypatch):
    from fjrun.blocks.registry import Stage

    eps = [SimpleNamespace(name="Bad_Name", value="x", dist=None),
           SimpleNamespace(name="dsc", value="fjrun.blocks.controllers.dsc", dist=None),
           SimpleNamespace(name="ghost", value="no_such_module_here", dist=None),
           SimpleNamespace(name="pd2", value="fjrun.blocks.controllers.pd", dist=None)]
    monkeypatch.setattr(plugins, "_entry_points", lambda: eps)
    stage = Stage("controller", {"dsc": "fjrun.blocks.controllers.dsc"})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        added = plugins.discover(stage)
    assert added == []
    assert stage.kinds == ("dsc",)
    text = " | ".join(str(w.message) for w in caught)
    assert "lower-case" in text and "exists already" in text
    assert "No module named 'no_such_module_here'" in text
    assert "module KIND is 'pd'" in plugins.REJECTED["pd2"]


# ---------------------------------------------------------- the example package


def _my_pd_reference(t_end, kp, kd):
    model = ref.single_link()
    r = ref.sine_reference()

    def law(t, x):
        g = ref.coef(model.G(r(t, 0)), 0)
        q_rd = r(t, 0) + g / model.K
        return kp * (q_rd - x[2:3]) + kd * (r(t, 1) - x[3:4]) + g, np.zeros(0)

    return ref.simulate(law, 0, model, t_end)


def test_example_plugin_runs_compiled(tmp_path):
    """my-pd from the example package: discovered, compiled on its own (reached from
    the loop through its entry points) and the same closed loop as a NumPy
    implementation of its law."""
    site = _visible(tmp_path / "site")
    env = _env(tmp_path, site)
    script = textwrap.dedent("""
        import json
        from fjrun.blocks import registry
        from fjrun.spec import spec_from_dict
        from fjrun.simulation import simulate
        import fjrun_my_pd
        spec = spec_from_dict({"name": "plug", "controller": {"kind": "my-pd", "kp": 30.0},
                               "sim": {"t_end": 2.0, "rtol": 1e-10, "atol": 1e-12}})
        r = simulate(spec)
        print(json.dumps({"kinds": list(registry.CONTROLLERS.kinds),
                          "compiled": hasattr(fjrun_my_pd.output, "py_func"),
                          "e": r.timeseries["e_1"].tolist(),
                          "reading": registry.reading_of({"controller": {"kind": "my-pd"}})}))
    """)
    out = _run(["-c", script], env, tmp_path)
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert "my-pd" in got["kinds"]
    assert got["compiled"] is True  # its kernels were replaced by numba dispatchers
    assert got["reading"] == "motor-side"
    T, X, _ = _my_pd_reference(2.0, 30.0, 10.0)
    # measured: 4.7e-12 rad (plain-Python run of the same kernels; both integrators at rtol 1e-10)
    assert np.max(np.abs(np.array(got["e"]) - (X[:, 0] - np.sin(T)))) < 1e-8


def test_example_plugin_through_the_cli(tmp_path):
    """validate, compare with built-ins, sweep, report and figures with the plug-in
    kind (plain Python, FJRUN_NO_JIT=1, short runs: the compiled path is checked
    above)."""
    site = _visible(tmp_path / "site")
    env = dict(_env(tmp_path, site), FJRUN_NO_JIT="1")
    store = tmp_path / "store"
    spec_file = tmp_path / "plug.toml"
    spec_file.write_text('name = "plug"\n[controller]\nkind = "my-pd"\nkpp = 3.0\n'
                         '[sim]\nt_end = 1.0\n')
    bad = _run(["-m", "fjrun", "validate", str(spec_file)], env, tmp_path)
    assert bad.returncode == 2
    assert "did you mean 'kp'" in bad.stderr and "Traceback" not in bad.stderr
    cmp = _run(["-m", "fjrun", "compare", "my-pd", "pd", "--scenario", "nominal", "--store",
                str(store), "--set", "sim.t_end=0.02", "--json"], env, tmp_path)
    assert cmp.returncode == 0, cmp.stderr
    rows = json.loads(cmp.stdout)["runs"]
    assert [r["kind"] for r in rows] == ["my-pd", "pd"]
    assert rows[0]["measures"] == "q_r, dq_r"
    spec_file.write_text('name = "plug-sweep"\n[controller]\nkind = "my-pd"\n[sim]\n'
                         't_end = 0.02\n[sweep.grid]\n"controller.kp" = [20.0, 40.0]\n')
    sw = _run(["-m", "fjrun", "sweep", str(spec_file), "--workers", "1", "--store",
               str(store)], env, tmp_path)
    assert sw.returncode == 0, sw.stderr
    figs = tmp_path / "figs"
    rep = _run(["-m", "fjrun", "report", "--store", str(store), "--format", "json",
                "--figures", str(figs)], env, tmp_path)
    assert rep.returncode == 0, rep.stderr
    assert rep.stdout.count('"my-pd"') >= 3  # the compare run and both sweep points
    assert any(figs.rglob("*.png"))


def test_unknown_kind_suggests_the_plugin(tmp_path):
    site = _visible(tmp_path / "site")
    env = _env(tmp_path, site)
    spec_file = tmp_path / "typo.toml"
    spec_file.write_text('name = "t"\n[controller]\nkind = "my-pdd"\n')
    out = _run(["-m", "fjrun", "validate", str(spec_file)], env, tmp_path)
    assert out.returncode == 2
    assert "my-pd" in out.stderr and "Traceback" not in out.stderr


def test_pip_install_of_the_example(tmp_path):
    """A real install where the build tools are there (offline, no dependencies)."""
    pytest.importorskip("wheel")
    target = tmp_path / "site"
    out = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps",
                          "--no-build-isolation", "--no-index", "--target", str(target),
                          str(EXAMPLE)], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(target)]))
    probe = _run(["-c", "from fjrun.blocks import registry; "
                  "print('my-pd' in registry.CONTROLLERS.kinds)"], env, tmp_path)
    assert probe.stdout.strip() == "True", probe.stderr
