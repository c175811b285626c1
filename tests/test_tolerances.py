"""Per-state absolute tolerances (sim.atol_states): which states a key covers, the
same bits as the scalar tolerance when they agree, the accuracy where they do not,
and the refusals (one line, exit 2, nothing stored)."""

from pathlib import Path

import numpy as np
import pytest
from conftest import spec_dict

import fjrun
from fjrun.build import atol_vector, build, state_names
from fjrun.cli import main
from fjrun.errors import SpecError
from fjrun.simulation import simulate
from fjrun.spec import load_spec, run_id, spec_from_dict
from fjrun.store import Store

FILES = Path(fjrun.__file__).parent / "paper"
PAPER = FILES / "paper-nominal-proposed.toml"


def _two_link(**sim):
    return load_spec(FILES / "two-link-nominal-proposed.toml",
                     [f"sim.atol_states={_inline(sim)}"] if sim else [])


def _inline(table):
    return "{" + ", ".join(f'"{k}" = {v!r}' for k, v in table.items()) + "}"


def test_keys_cover_joints_nodes_and_exact_names_longest_wins():
    spec = _two_link(**{"proposed.tau_f": 1e-2, "proposed.W_link": 1e-3,
                        "proposed.W_link[0]": 1e-4, "proposed.W_link[0]_2": 1e-5,
                        "plant.q_link_1": 1e-7})
    names = state_names(spec)
    assert names == build(spec).state_names  # the names without a build are the build's
    atol = dict(zip(names, atol_vector(spec, names), strict=True))
    assert atol["proposed.tau_f_1"] == atol["proposed.tau_f_2"] == 1e-2
    assert atol["proposed.W_link[1]_1"] == atol["proposed.W_link[4]_2"] == 1e-3
    assert atol["proposed.W_link[0]_1"] == 1e-4
    assert atol["proposed.W_link[0]_2"] == 1e-5
    assert atol["plant.q_link_1"] == 1e-7
    assert atol["plant.q_link_2"] == atol["proposed.W_motor[0]_1"] == spec.sim.atol
    # a key covers a name only up to a node index and a joint number
    assert sum(1 for v in atol.values() if v != spec.sim.atol) == 2 + 10 + 1


@pytest.mark.parametrize("key", ["plant.q", "proposed.tau", "plant.q_link_3", "dsc.x3f",
                                 "proposed.W_link[0", "proposed.W_link[5]", ""])
def test_a_key_naming_no_state_is_refused_naming_the_field(key):
    with pytest.raises(SpecError) as err:
        _two_link(**{key: 1e-3})
    msg = str(err.value)
    assert "sim.atol_states" in msg and "\n" not in msg
    if key:
        assert repr(key) in msg and "proposed.tau_f" in msg  # the states it could name


@pytest.mark.parametrize("method", ["ros34pw2", "dopri5", "Radau"])
def test_tolerances_equal_to_atol_give_the_bits_of_the_scalar(method):
    over = [f"sim.method={method!r}", "sim.t_end=0.3", "sim.atol=1e-7"]
    spec = load_spec(PAPER, over)
    groups = {g: 1e-7 for g in ("plant.q_link", "plant.dq_link", "plant.q_motor",
                                "plant.dq_motor", "proposed.z1", "proposed.tau_f",
                                "proposed.W_link", "proposed.W_motor")}
    named = load_spec(PAPER, over + [f"sim.atol_states={_inline(groups)}"])
    a, b = simulate(spec), simulate(named)
    assert a.timeseries.equals(b.timeseries)
    assert a.stats == b.stats
    assert run_id(spec) != run_id(named)  # set, the field is hashed


def test_nested_tables_and_dotted_paths_are_one_spelling():
    """{ proposed = { tau_f = x } }, --set sim.atol_states.proposed.tau_f=x (the path a
    sweep grid uses) and { "proposed.tau_f" = x } resolve alike, with one run id; a
    --set path overrides the file's dotted key."""
    path = FILES / "panda-proposed.toml"
    shipped = load_spec(path)
    nested = load_spec(path, ["sim.atol_states={proposed={tau_f=1e-4}}"])
    by_path = load_spec(path, ["sim.atol_states.proposed.tau_f=1e-4"])
    assert shipped.sim.atol_states == nested.sim.atol_states == by_path.sim.atol_states \
        == {"proposed.tau_f": 1e-4}
    assert run_id(shipped) == run_id(nested) == run_id(by_path)
    looser = load_spec(path, ["sim.atol_states.proposed.tau_f=1e-3",
                              "sim.atol_states.proposed.W_link=1e-2"])
    assert looser.sim.atol_states == {"proposed.tau_f": 1e-3, "proposed.W_link": 1e-2}
    assert run_id(looser) != run_id(shipped)


def test_run_ids_unchanged_at_the_default(monkeypatch):
    """The payload of fjrun 0.1 at the default (its id under the version then)."""
    import fjrun.spec

    monkeypatch.setattr(fjrun.spec, "__version__", "0.1.0")
    spec = load_spec(PAPER)
    assert run_id(spec) == "6dee197709465fde"  # tests/test_effects.py: PAPER_IDS
    assert run_id(load_spec(PAPER, ["sim.atol_states={}"])) == "6dee197709465fde"


def test_panda_torque_filter_tolerance_saves_steps_not_accuracy():
    """The shipped Panda file's choice (docs/performance.md): tau_f in N m at 1e-4 in
    place of 1e-6 takes fewer steps for the same error in q against a tight solution
    (measured over 0.5 s: 229 against 325 accepted steps, 4.4e-8 and 4.5e-8 rad)."""
    over = ['controller.adaptation_gains="normalised"', "sim.t_end=0.5"]
    path = FILES / "panda-proposed.toml"
    shipped = load_spec(path, over)
    assert dict(shipped.sim.atol_states) == {"proposed.tau_f": 1e-4}
    uniform = load_spec(path, over + ["sim.atol_states={}"])
    ref = simulate(load_spec(path, over + ["sim.atol_states={}", "sim.rtol=1e-8",
                                           "sim.atol=1e-10"]))
    q = [f"q_link_{i}" for i in range(1, 8)]
    errs = {}
    for name, spec in (("shipped", shipped), ("uniform", uniform)):
        r = simulate(spec)
        errs[name] = (np.abs(r.timeseries[q].to_numpy() - ref.timeseries[q].to_numpy()).max(),
                      r.stats["naccept"] + r.stats["nreject"])
    (e_s, n_s), (e_u, n_u) = errs["shipped"], errs["uniform"]
    assert n_s < 0.8 * n_u
    assert e_s < 2 * e_u + 1e-9 and e_s < 1e-6  # rtol 1e-4 asks for about 1e-4 rad


def test_rk4_refuses_tolerances():
    with pytest.raises(SpecError) as err:
        spec_from_dict(spec_dict("dsc", sim={"method": "rk4",
                                             "atol_states": {"dsc.x3f": 1e-3}}))
    assert "sim.atol_states" in str(err.value) and "rk4" in str(err.value)


@pytest.mark.parametrize("value, needle", [
    ('{"proposed.tauf" = 1e-4}', "'proposed.tauf' names no state"),
    ('{"proposed.tau_f" = -1}', "sim.atol_states.proposed.tau_f: must be greater than 0"),
    ('{"proposed.tau_f" = "big"}', "sim.atol_states.proposed.tau_f"),
])
def test_cli_bad_tolerances_exit_2_one_line_nothing_stored(tmp_path, capsys, value, needle):
    root = tmp_path / "store"
    with pytest.raises(SystemExit) as exc:
        main(["simulate", str(PAPER), "--store", str(root),
              "--set", f"sim.atol_states={value}"])
    err = capsys.readouterr().err.strip()
    assert exc.value.code == 2
    assert needle in err and "\n" not in err and "Traceback" not in err
    assert not root.exists() or not list(Store(root).catalog().itertuples())
