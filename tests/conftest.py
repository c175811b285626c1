from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXPERIMENTS = ROOT / "experiments"


@pytest.fixture
def store_dir(tmp_path):
    return tmp_path / "store"


def spec_dict(controller="dsc", scenario="nominal", **extra):
    """A spec mapping for the paper's single-link arm (nominal or robust)."""
    d = {"name": f"test-{scenario}-{controller}", "scenario": scenario,
         "controller": {"kind": controller}}
    if scenario == "robust":
        d["plant"] = {"actual": {"m": 2.2, "l": 1.1, "k": 11.0, "D": 2.2, "J": 0.55}}
        d["disturbance"] = {"link": [{"kind": "sine", "amplitude": 50.0, "omega": 8.0}],
                            "motor": [{"kind": "sine", "amplitude": 100.0, "omega": 8.0}]}
    d.update(extra)
    return d
