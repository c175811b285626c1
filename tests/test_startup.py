"""What a new process imports: a fresh ``fjrun simulate`` never imports pandas nor
scipy.linalg, and numba keeps its BLAS support (fjrun._jit._preload_blas)."""

import json
import os
import subprocess
import sys

from conftest import ROOT


def _child(code: str, cwd) -> dict:
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=cwd, env={**os.environ, "COLUMNS": "200"}, check=False)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_a_fresh_simulate_imports_neither_pandas_nor_scipy_linalg(tmp_path):
    code = (
        "import sys, json\n"
        "code = 0\n"
        "from fjrun.cli import main\n"
        f"sys.argv = ['fjrun', 'simulate', {str(ROOT / 'experiments' / 'paper-nominal-dsc.toml')!r},"
        f" '--set', 'sim.t_end=0.2', '--store', {str(tmp_path / 'st')!r}, '--force']\n"
        "try:\n    main()\nexcept SystemExit as e:\n    code = e.code\n"
        "print(json.dumps({'pandas': 'pandas' in sys.modules, 'code': code,\n"
        "                  'linalg': 'scipy.linalg' in sys.modules}))\n"
    )
    last = _child(code, tmp_path)
    assert last["code"] in (0, None)
    assert last["pandas"] is False
    assert last["linalg"] is False
    assert list((tmp_path / "st" / "runs").glob("*.parquet"))


def test_numba_keeps_blas_without_scipy_linalg(tmp_path):
    code = (
        "import sys, json\n"
        "from fjrun._jit import activate\n"
        "import fjrun.blocks.linalg\n"
        "activate()\n"
        "import numba, numpy as np\n"
        "from numba.np import arraymath\n"
        "light = 'scipy.linalg' not in sys.modules\n"
        "dot = numba.njit(lambda a, b: np.dot(a, b))(np.ones(3), np.arange(3.0))\n"
        "import scipy.linalg\n"
        "from scipy.linalg import cython_blas\n"
        "same = cython_blas is sys.modules['scipy.linalg.cython_blas']\n"
        "print(json.dumps({'light': light, 'blas': arraymath._HAVE_BLAS, 'dot': dot,"
        " 'same': same}))\n"
    )
    got = _child(code, tmp_path)
    assert got == {"light": True, "blas": True, "dot": 3.0, "same": True}


def test_the_command_keeps_exit_codes_and_output(tmp_path):
    """``python -m fjrun`` ends with a quick exit (fjrun.cli.command): the exit code,
    everything printed and the atexit handlers are kept."""
    def fjrun(*args):
        return subprocess.run([sys.executable, "-m", "fjrun", *args], capture_output=True,
                              text=True, cwd=tmp_path, check=False,
                              env={**os.environ, "COLUMNS": "200"})

    bad = fjrun("validate", "missing.toml")
    assert bad.returncode == 2 and "spec file not found" in bad.stderr
    ok = fjrun("validate", str(ROOT / "experiments" / "paper-nominal-dsc.toml"))
    assert ok.returncode == 0 and ok.stdout.strip().endswith("ok (paper-nominal-dsc, dsc)")
    hook = tmp_path / "hook.py"
    hook.write_text("import atexit, pathlib\n"
                    "atexit.register(lambda: pathlib.Path('ran').write_text('yes'))\n"
                    "import fjrun.cli\nfjrun.cli.command()\n")
    run = subprocess.run([sys.executable, str(hook), "--help"], capture_output=True, text=True,
                         cwd=tmp_path, check=False)
    assert run.returncode == 0 and "simulate" in run.stdout
    assert (tmp_path / "ran").read_text() == "yes"
