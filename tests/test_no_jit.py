"""FJRUN_NO_JIT=1 (the kernels as plain Python) against the compiled kernels on the
four paper experiments, short horizon, in a subprocess (the switch is read at import).

Measured: every column of the time series and every metric bit-identical (max
difference 0.0) on 0.1 s (proposed) and 0.2 s (DSC) runs with the paper files'
solver (ros34pw2, rtol 1e-4). Bound: 1e-12 relative to each column's scale,
which still fails on any planted change to one path only; the first divergence is
reported.
"""

import json
import os
import subprocess
import sys

import numpy as np
import pandas as pd
from conftest import ROOT

import fjrun

CASES = {"nominal-proposed": 0.1, "robust-proposed": 0.1, "nominal-dsc": 0.2, "robust-dsc": 0.2}
SCRIPT = """
import json, sys
import fjrun
out = {}
for name, t_end in json.loads(sys.argv[1]).items():
    spec = fjrun.load_spec(f"fjrun/paper/paper-{name}.toml", [f"sim.t_end={t_end}"])
    r = fjrun.simulate(spec)
    r.timeseries.to_parquet(f"{sys.argv[2]}/{name}.parquet")
    out[name] = r.metrics
print(json.dumps(out))
"""


def _spec(name, t_end):
    return fjrun.load_spec(ROOT / "fjrun" / "paper" / f"paper-{name}.toml", [f"sim.t_end={t_end}"])


def test_no_jit_matches_compiled_on_the_paper_experiments(tmp_path):
    env = dict(os.environ, FJRUN_NO_JIT="1",
               PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    out = subprocess.run([sys.executable, "-c", SCRIPT, json.dumps(CASES), str(tmp_path)],
                         cwd=ROOT, env=env, capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr
    metrics = json.loads(out.stdout)
    assert os.environ.get("FJRUN_NO_JIT") != "1"  # this process runs the compiled kernels
    for name, t_end in CASES.items():
        compiled = fjrun.simulate(_spec(name, t_end))
        plain = pd.read_parquet(tmp_path / f"{name}.parquet")
        assert list(plain.columns) == list(compiled.timeseries.columns)
        for col in plain.columns:
            a, b = plain[col].to_numpy(), compiled.timeseries[col].to_numpy()
            scale = max(np.abs(b).max(), 1e-300)
            bad = np.flatnonzero(np.abs(a - b) > 1e-12 * scale)
            assert bad.size == 0, f"{name} {col}: first differs at t = {plain['t'][bad[0]]}"
        for key, v in compiled.metrics.items():
            assert metrics[name][key] == v or abs(metrics[name][key] - v) <= 1e-12 * abs(v), key
