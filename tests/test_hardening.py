"""Hardening: bad input refused cleanly, failed runs recorded, a crash-safe
store, concurrent writers, determinism, and a sweep killed with SIGKILL.

Bad input must give exit code 2, exactly one line on stderr that names the field
and the problem, no traceback, and leave the store untouched (for a store that
does not exist yet: not even create its folder).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pandas as pd
import pytest

from fjrun.cli import main
from fjrun.errors import SpecError, StoreWriteError
from fjrun.spec import load_spec, run_id, spec_from_dict
from fjrun.store import Store, _atomic_write

ROOT = Path(__file__).resolve().parents[1]
FJRUN = [sys.executable, "-m", "fjrun"]

# a short DSC run on the paper's nominal arm (about 0.1 s of simulation)
SPEC = """\
name = "hard-dsc"

[plant]
m = 2.0
l = 1.0
k = 10.0
D = 2.0
J = 0.5

[controller]
kind = "dsc"
alpha2 = 0.01
eta1 = 5.0

[sim]
t_end = 0.2
dt_out = 0.002
"""

PROPOSED = """\
name = "hard-proposed"

[controller]
kind = "proposed"
tau_filter = 0.001

[sim]
t_end = 0.2
dt_out = 0.002
"""


def cli(args, capsys):
    with pytest.raises(SystemExit) as exc:
        main([str(a) for a in args])
    out = capsys.readouterr()
    return exc.value.code, out.out, out.err


def snapshot(root: Path):
    """Every path under ``root`` with its bytes (None if ``root`` does not exist)."""
    if not root.exists():
        return None
    return {str(p.relative_to(root)): (p.read_bytes() if p.is_file() else None)
            for p in sorted(root.rglob("*"))}


def spec_file(tmp_path: Path, text: str = SPEC, name: str = "spec.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def refused(capsys, args, store: Path, *needles: str, existing: bool = False) -> str:
    """Run ``fjrun ARGS --store STORE``; assert the bad-input contract; return the line."""
    before = snapshot(store)
    code, out, err = cli([*args, "--store", store], capsys)
    assert code == 2, (code, out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    line = lines[0]
    assert line.startswith("error: "), line
    assert "Traceback" not in err
    for needle in needles:
        assert needle in line, (needle, line)
    assert snapshot(store) == before
    if not existing:
        assert not store.exists()
    return line


def refused_set(capsys, tmp_path, overrides, *needles, text=SPEC):
    args = ["simulate", spec_file(tmp_path, text)]
    for o in overrides:
        args += ["--set", o]
    return refused(capsys, args, tmp_path / "store", *needles)


# ------------------------------------------------------------ reading the file


def test_missing_spec_file(tmp_path, capsys):
    line = refused(capsys, ["simulate", tmp_path / "nope.toml"], tmp_path / "store",
                   "nope.toml: spec file not found")
    assert line == f"error: {tmp_path / 'nope.toml'}: spec file not found"


def test_unreadable_spec_file_chmod_000(tmp_path, capsys):
    p = spec_file(tmp_path)
    p.chmod(0)
    try:
        if os.access(p, os.R_OK):  # root reads anything: see the directory case below
            pytest.skip("running as root: a chmod 000 file is still readable")
        refused(capsys, ["simulate", p], tmp_path / "store", "cannot read spec file")
    finally:
        p.chmod(0o644)


@pytest.mark.skipif(not Path("/proc/self/mem").exists(), reason="needs Linux /proc")
def test_unreadable_spec_file_read_error(tmp_path, capsys):
    # a file that exists but whose read fails, even for root (EIO at offset 0)
    refused(capsys, ["simulate", "/proc/self/mem"], tmp_path / "store",
            "/proc/self/mem: cannot read spec file (Input/output error)")


def test_unreadable_spec_file_is_a_directory(tmp_path, capsys):
    # works as root too: reading a directory as a spec always fails
    d = tmp_path / "adir.toml"
    d.mkdir()
    refused(capsys, ["simulate", d], tmp_path / "store", "adir.toml: is a directory")


def test_spec_file_not_utf8(tmp_path, capsys):
    p = tmp_path / "latin1.toml"
    p.write_bytes(b'name = "caf\xe9"\n')
    refused(capsys, ["simulate", p], tmp_path / "store", "latin1.toml: spec file is not UTF-8")


def test_malformed_toml(tmp_path, capsys):
    p = spec_file(tmp_path, 'name = "x"\n[controller\nkind = "dsc"\n', "bad.toml")
    refused(capsys, ["simulate", p], tmp_path / "store", "bad.toml: malformed TOML",
            "line 2")


def test_malformed_json(tmp_path, capsys):
    p = spec_file(tmp_path, '{"name": "x", "controller": {"kind": "dsc"}', "bad.json")
    refused(capsys, ["simulate", p], tmp_path / "store", "bad.json: malformed JSON")


def test_json_top_level_not_a_table(tmp_path, capsys):
    p = spec_file(tmp_path, "[1, 2]", "list.json")
    refused(capsys, ["simulate", p], tmp_path / "store", "top level must be a table")


# ------------------------------------------------------------------ unknown keys


def test_unknown_top_level_table_suggests_valid_keys(tmp_path, capsys):
    text = SPEC.replace("[controller]", "[controler]")
    line = refused(capsys, ["simulate", spec_file(tmp_path, text)], tmp_path / "store",
                   "controler: unknown key (did you mean 'controller'?)", "valid keys: name,")
    # the 'controller: missing' that the typo causes is not reported on top of it
    assert "missing" not in line


def test_unknown_nested_key_suggests_valid_keys(tmp_path, capsys):
    text = SPEC.replace("m = 2.0", "mass = 2.0")
    refused(capsys, ["simulate", spec_file(tmp_path, text)], tmp_path / "store",
            "plant.mass: unknown key (did you mean 'm'?)", "valid keys: kind, m, l, k, D, J")


def test_unknown_key_inside_controller_and_lists(tmp_path, capsys):
    refused_set(capsys, tmp_path, ["controller.eta11=3"],
                "controller.eta11: unknown key (did you mean 'eta1'?)")
    refused_set(capsys, tmp_path, ['reference.terms=[{kind="sine", amplitude=1, omga=1}]'],
                "reference.terms.0.omga: unknown key (did you mean 'omega'?)")
    refused_set(capsys, tmp_path, ["controller.rbf.span.qlink=1"],
                "controller.rbf.span.qlink: unknown key (did you mean 'q_link'?)",
                text=PROPOSED)


# ----------------------------------------------------------------- wrong types


def test_wrong_type_string_for_number(tmp_path, capsys):
    line = refused_set(capsys, tmp_path, ['plant.m="heavy"'], "plant.m: must be a number "
                       "or a list of numbers (got 'heavy')")
    assert "constrained-float" not in line  # pydantic's union tags stay hidden


def test_wrong_type_boolean_for_number(tmp_path, capsys):
    refused_set(capsys, tmp_path, ["sim.t_end=true"], "sim.t_end: must be a number, not true")


def test_wrong_type_fraction_for_integer(tmp_path, capsys):
    refused_set(capsys, tmp_path, ["sim.substeps=2.5"], "sim.substeps: must be a whole number "
                "(got 2.5)")


def test_wrong_type_value_for_table(tmp_path, capsys):
    refused_set(capsys, tmp_path, ["sim=3"], "sim: must be a table (got 3)")


def test_wrong_length_per_joint_list(tmp_path, capsys):
    refused_set(capsys, tmp_path, ["plant.k=[10.0, 12.0]"],
                "plant.k: expected 1 value (one per joint), got 2")


# ------------------------------------------------------------------- non-finite


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
@pytest.mark.parametrize("path", ["plant.k", "controller.eta1", "sim.t_end",
                                  "reference.terms.0.amplitude"])
def test_non_finite_number(tmp_path, capsys, path, value):
    text = SPEC + '\n[reference]\nterms = [{ kind = "sine", amplitude = 1.0, omega = 1.0 }]\n'
    refused_set(capsys, tmp_path, [f"{path}={value}"],
                f"{path}: must be a finite number (got {value.lstrip('+')})", text=text)


def test_non_finite_number_in_file(tmp_path, capsys):
    text = SPEC.replace("D = 2.0", "D = nan")
    refused(capsys, ["simulate", spec_file(tmp_path, text)], tmp_path / "store",
            "plant.D: must be a finite number (got nan)")


# -------------------------------------------------------------- non-physical

POSITIVE_DSC = ["plant.m", "plant.l", "plant.k", "plant.D", "plant.J", "plant.actual.k",
                "plant.actual.J", "plant.tau_max", "controller.alpha2", "controller.alpha3",
                "controller.alpha4", "controller.eta1", "controller.eta4", "sim.t_end",
                "sim.dt_out", "sim.rtol", "sim.max_abs_state"]
POSITIVE_PROPOSED = ["controller.alpha3", "controller.alpha4", "controller.tau_filter",
                     "controller.h1", "controller.kappa_l", "controller.h3",
                     "controller.kappa_r", "controller.eta3", "controller.kp", "controller.kd",
                     "controller.rbf.width"]


@pytest.mark.parametrize("value", ["0", "-1.5"])
@pytest.mark.parametrize("path", POSITIVE_DSC)
def test_non_physical_zero_or_negative(tmp_path, capsys, path, value):
    refused_set(capsys, tmp_path, [f"{path}={value}"],
                f"{path}: must be greater than 0 (got {value})")


@pytest.mark.parametrize("path", POSITIVE_PROPOSED)
def test_non_physical_proposed_gains(tmp_path, capsys, path):
    refused_set(capsys, tmp_path, [f"{path}=0"], f"{path}: must be greater than 0 (got 0)",
                text=PROPOSED)


def test_negative_adaptation_gain_and_gravity(tmp_path, capsys):
    refused_set(capsys, tmp_path, ["controller.F_l=-1"],
                "controller.F_l: must be greater than or equal to 0 (got -1)", text=PROPOSED)
    refused_set(capsys, tmp_path, ["plant.g=-9.81"],
                "plant.g: must be greater than or equal to 0 (got -9.81)")


def test_t_end_negative(tmp_path, capsys):
    refused_set(capsys, tmp_path, ["sim.t_end=-1"], "sim.t_end: must be greater than 0")


def test_dt_out_larger_than_t_end(tmp_path, capsys):
    line = refused_set(capsys, tmp_path, ["sim.dt_out=0.5"],
                       "sim.dt_out: must not be larger than sim.t_end = 0.2 (got 0.5)")
    assert line.startswith(f"error: {tmp_path / 'spec.toml'}: sim.dt_out:")


def test_too_many_output_points(tmp_path, capsys):
    refused_set(capsys, tmp_path, ["sim.t_end=1e6", "sim.dt_out=1e-3"],
                "sim.dt_out: t_end / dt_out = 1e+09 output points (max 5e7)")


@pytest.mark.parametrize("value", ["-0.1", "0.2", "3.0"])
def test_steady_state_from_outside_window(tmp_path, capsys, value):
    needle = ("metrics.steady_state_from: must be greater than or equal to 0" if value == "-0.1"
              else f"metrics.steady_state_from: must lie in [0, sim.t_end = 0.2) (got {value})")
    refused_set(capsys, tmp_path, [f"metrics.steady_state_from={value}"], needle)


def test_rbf_network_too_large(tmp_path, capsys):
    refused_set(capsys, tmp_path, ["controller.rbf.layout=grid", "controller.rbf.nodes=20"],
                "controller.rbf.nodes: grid layout gives 20**4 centres in the motor network",
                text=PROPOSED)


def test_reference_joint_out_of_range(tmp_path, capsys):
    refused_set(capsys, tmp_path,
                ['reference.terms=[{kind="sine", amplitude=1, omega=1, joint=2}]'],
                "reference.terms.0.joint: 2 > number of joints 1")


# -------------------------------------------------------------- controller kind


def test_unknown_controller_kind_lists_valid_kinds(tmp_path, capsys):
    refused_set(capsys, tmp_path, ["controller.kind=pid"],
                "controller: unknown kind 'pid' (did you mean 'pd'?); valid kinds: 'dsc', "
                "'proposed', 'open-loop', 'pd', 'backstepping', 'cf-backstepping', "
                "'singular-perturbation'")


def test_missing_controller_kind(tmp_path, capsys):
    text = SPEC.replace('kind = "dsc"\n', "")
    refused(capsys, ["simulate", spec_file(tmp_path, text)], tmp_path / "store",
            "controller: missing 'kind'; valid kinds: 'dsc', 'proposed', 'open-loop', 'pd', "
            "'backstepping', 'cf-backstepping', 'singular-perturbation'")


def test_unknown_solver_method(tmp_path, capsys):
    refused_set(capsys, tmp_path, ["sim.method=euler"], "sim.method: must be 'dopri5', 'rk4'",
                "(got 'euler')")


# ------------------------------------------------------------------------ --set


def test_set_without_equals(tmp_path, capsys):
    refused_set(capsys, tmp_path, ["sim.t_end"], "--set 'sim.t_end': expected dotted.path=value")


def test_set_empty_key(tmp_path, capsys):
    refused_set(capsys, tmp_path, ["sim..t_end=1"], "--set 'sim..t_end=1': empty key")


def test_set_unknown_path(tmp_path, capsys):
    refused_set(capsys, tmp_path, ["plant.stiffness=3"],
                "plant.stiffness: unknown key (did you mean 'k'?)")


def test_set_into_a_value(tmp_path, capsys):
    refused_set(capsys, tmp_path, ["sim.t_end.x=1"], "--set sim.t_end.x: sim.t_end is a value")


def test_set_list_index_out_of_range(tmp_path, capsys):
    text = SPEC + '\n[reference]\nterms = [{ kind = "sine", amplitude = 1.0, omega = 1.0 }]\n'
    refused_set(capsys, tmp_path, ["reference.terms.4.amplitude=2"],
                "--set reference.terms.4: index 4 out of range (length 1)", text=text)
    refused_set(capsys, tmp_path, ["reference.terms.x.amplitude=2"],
                "'x' is not a list index", text=text)


def test_set_bad_value(tmp_path, capsys):
    refused_set(capsys, tmp_path, ["sim.t_end=abc"],
                "sim.t_end: must be a number (got 'abc')")
    refused_set(capsys, tmp_path, ["sim.t_end=[1,"], "sim.t_end: must be a number")


# ------------------------------------------------------------------------ store


def test_store_path_is_a_file(tmp_path, capsys):
    f = tmp_path / "somefile"
    f.write_text("not a store")
    refused(capsys, ["simulate", spec_file(tmp_path)], f,
            f"--store {f}: is a file, not a folder", existing=True)
    assert f.read_text() == "not a store"


def test_store_path_under_a_file(tmp_path, capsys):
    # root may write anywhere, but nobody can create a folder inside a file
    f = tmp_path / "somefile"
    f.write_text("x")
    refused(capsys, ["simulate", spec_file(tmp_path)], f / "sub",
            f"--store {f / 'sub'}: cannot create the store folder (Not a directory)")


def test_store_not_writable(tmp_path, capsys):
    ro = tmp_path / "ro"
    (ro / "runs").mkdir(parents=True)
    ro.chmod(0o500)
    (ro / "runs").chmod(0o500)
    try:
        if os.access(ro / "runs", os.W_OK):
            pytest.skip("running as root: permissions do not stop writes (see under-a-file)")
        refused(capsys, ["simulate", spec_file(tmp_path)], ro, "not writable", existing=True)
    finally:
        (ro / "runs").chmod(0o755)
        ro.chmod(0o755)


def test_store_maintenance_on_missing_store(tmp_path, capsys):
    for cmd in ("rebuild", "verify"):
        refused(capsys, ["store", cmd], tmp_path / "nostore",
                f"--store {tmp_path / 'nostore'}: no such store folder")


def test_bad_input_checked_before_any_run(tmp_path, capsys):
    good = spec_file(tmp_path)
    bad = spec_file(tmp_path, SPEC.replace("k = 10.0", "k = -10.0"), "bad.toml")
    refused(capsys, ["simulate", good, bad], tmp_path / "store", "bad.toml: plant.k")


def test_bad_input_leaves_existing_store_unchanged(tmp_path, capsys):
    store = tmp_path / "store"
    code, _, err = cli(["simulate", spec_file(tmp_path), "--store", store], capsys)
    assert code == 0, err
    refused(capsys, ["simulate", spec_file(tmp_path), "--set", "plant.D=0"], store,
            "plant.D: must be greater than 0", existing=True)


def test_debug_shows_traceback(tmp_path, capsys):
    code, _, err = cli(["simulate", spec_file(tmp_path), "--set", "plant.D=0", "--debug",
                        "--store", tmp_path / "store"], capsys)
    assert code == 2
    assert "Traceback" in err and "SpecError" in err
    assert err.strip().splitlines()[-1].startswith("error: ")
    assert not (tmp_path / "store").exists()


def test_validate_and_compare_refuse_the_same_way(tmp_path, capsys):
    code, _, err = cli(["validate", spec_file(tmp_path), "--set", "plant.J=0"], capsys)
    assert code == 2 and "plant.J: must be greater than 0" in err
    refused(capsys, ["compare", "proposed-vs-dsc", "--set", "plant.mass=2"],
            tmp_path / "store", "plant.mass: unknown key")


def test_messages_one_line_in_a_subprocess(tmp_path):
    """The installed entry point: exit code and stderr as a user sees them."""
    store = tmp_path / "store"
    out = subprocess.run([*FJRUN, "simulate", str(spec_file(tmp_path, SPEC.replace(
        "[controller]", "[controler]"))), "--store", str(store)],
        capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert out.stderr.count("\n") == 1 and "did you mean 'controller'?" in out.stderr
    assert out.stdout == "" and not store.exists()


# --------------------------------------------------------- numerical failures


def failed_run(capsys, tmp_path, text, overrides, needle):
    store = tmp_path / "store"
    args = ["simulate", spec_file(tmp_path, text), "--store", store, "--json"]
    for o in overrides:
        args += ["--set", o]
    code, out, err = cli(args, capsys)
    assert code == 1, (out, err)
    assert "Traceback" not in err
    run = json.loads(out)["runs"][0]
    assert run["status"] == "failed" and needle in run["reason"], run
    assert sorted(os.listdir(store / "runs")) == []  # no Parquet file, no temp file
    assert not [p for p in store.iterdir() if p.name.startswith(".tmp")]
    cat = Store(store).catalog()
    row = cat[cat.run_id == run["run_id"]].iloc[0]
    assert row["status"] == "failed" and needle in row["reason"] and row["path"] == ""
    return run


def test_diverging_loop_rk4_too_coarse(tmp_path, capsys):
    # physically valid gains, but rk4 with 0.1 s steps on 0.01 s filters blows up
    failed_run(capsys, tmp_path, SPEC, ["sim.t_end=3", "sim.dt_out=0.1", "sim.method=rk4",
                                        "sim.substeps=1"], "diverged")


OPEN_LOOP = """\
name = "hard-open-loop"

[controller]
kind = "open-loop"
torque = [{ kind = "constant", value = 1.0e6 }]

[sim]
t_end = 0.2
dt_out = 0.002
max_abs_state = 1000.0
"""


@pytest.mark.parametrize("method", ["dopri5", "rk4", "RK45"])
def test_state_beyond_bound(tmp_path, capsys, method):
    # a huge motor torque drives the motor past sim.max_abs_state within 0.1 s
    run = failed_run(capsys, tmp_path, OPEN_LOOP, [f"sim.method={method}"], "max_abs_state")
    assert "at t = " in run["reason"]


def test_failed_run_message_on_stderr(tmp_path, capsys):
    code, out, err = cli(["simulate", spec_file(tmp_path, OPEN_LOOP), "--store",
                          tmp_path / "store"], capsys)
    assert code == 1
    assert err.strip().splitlines() == [
        next(ln for ln in err.splitlines() if ln.startswith("error: run hard-open-loop failed: "))]
    assert "max_abs_state" in err


def test_scipy_state_beyond_bound_from_the_start(tmp_path, capsys):
    failed_run(capsys, tmp_path, OPEN_LOOP.replace("max_abs_state = 1000.0",
                                                   "max_abs_state = 0.5"),
               ["sim.method=RK23", "plant.initial.q_link=1.0"], "max_abs_state")


# ------------------------------------------------------------------ the store


def test_atomic_write_no_temp_file_after_exception(tmp_path):
    target = tmp_path / "x.parquet"

    def half(tmp):
        Path(tmp).write_bytes(b"half a file")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        _atomic_write(target, half)
    assert list(tmp_path.iterdir()) == []
    target.write_bytes(b"old")

    def interrupted(tmp):
        Path(tmp).write_bytes(b"new, partial")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        _atomic_write(target, interrupted)
    assert [p.name for p in tmp_path.iterdir()] == ["x.parquet"]
    assert target.read_bytes() == b"old"


def test_atomic_write_mode_is_not_private(tmp_path):
    target = tmp_path / "y.parquet"
    _atomic_write(target, lambda tmp: Path(tmp).write_bytes(b"data"))
    assert target.stat().st_mode & 0o044  # readable by group/others (umask permitting)


def test_store_write_failure_leaves_store_unchanged(tmp_path, monkeypatch):
    import pyarrow.parquet as pq

    from fjrun.simulation import simulate

    store = Store(tmp_path / "store")
    simulate(spec_from_dict({"name": "first", "controller": {"kind": "dsc"},
                             "sim": {"t_end": 0.1, "dt_out": 0.002}}), store)
    before = snapshot(store.root)

    real = pq.write_table

    def broken(table, where, **kw):
        real(table, where, **kw)
        raise OSError("no space left on device")

    monkeypatch.setattr(pq, "write_table", broken)
    with pytest.raises(StoreWriteError, match="no space"):
        simulate(spec_from_dict({"name": "second", "controller": {"kind": "dsc"},
                                 "sim": {"t_end": 0.1, "dt_out": 0.002}}), store)
    assert snapshot(store.root) == before


def two_runs(capsys, tmp_path, store):
    for text in (SPEC, SPEC.replace("eta1 = 5.0", "eta1 = 6.0")):
        code, _, err = cli(["simulate", spec_file(tmp_path, text), "--store", store], capsys)
        assert code == 0, err
    code, _, _ = cli(["simulate", spec_file(tmp_path, OPEN_LOOP), "--store", store], capsys)
    assert code == 1  # plus one failed run in the catalog


def test_rebuild_deleted_catalog_identical_except_timestamps(tmp_path, capsys):
    store = tmp_path / "store"
    two_runs(capsys, tmp_path, store)
    old = Store(store).catalog()
    (store / "catalog.parquet").unlink()
    code, out, err = cli(["store", "rebuild", "--store", store], capsys)
    assert code == 0, err
    assert "2 run file(s)" in out
    new = Store(store).catalog()
    ok = old[old.status == "ok"].reset_index(drop=True)  # a failed run has no file to rebuild from
    assert list(new.columns) == list(ok.columns)
    # provenance (spec file, --set strings) lives in the catalog only, not in the run
    # files (which hold no more than the resolved spec): a deleted catalog loses it
    prov = ["created", "wall_time", "source", "overrides"]
    assert set(new["source"]) == {""} and set(ok["source"]) == {str(tmp_path / "spec.toml")}
    pd.testing.assert_frame_equal(new.drop(columns=prov), ok.drop(columns=prov),
                                  check_exact=True)
    code, out, _ = cli(["store", "verify", "--store", store], capsys)
    assert code == 0 and "store ok" in out


def test_rebuild_keeps_failed_rows(tmp_path, capsys):
    store = tmp_path / "store"
    two_runs(capsys, tmp_path, store)
    code, _, _ = cli(["store", "rebuild", "--store", store], capsys)
    assert code == 0
    assert sorted(Store(store).catalog().status) == ["failed", "ok", "ok"]


def test_verify_detects_corrupted_missing_and_unlisted_files(tmp_path, capsys):
    store = tmp_path / "store"
    two_runs(capsys, tmp_path, store)
    code, out, _ = cli(["store", "verify", "--store", store], capsys)
    assert code == 0 and out.strip() == "store ok"
    a, b = sorted((store / "runs").glob("*.parquet"))
    data = bytearray(a.read_bytes())
    data[len(data) // 2: len(data) // 2 + 64] = b"\0" * 64
    a.write_bytes(bytes(data[: len(data) - 100]))  # corrupted and truncated
    code, out, err = cli(["store", "verify", "--store", store], capsys)
    assert code == 1 and "Traceback" not in err
    assert f"{a.stem}: unreadable run file" in out
    b.unlink()
    code, out, _ = cli(["store", "verify", "--store", store], capsys)
    assert code == 1 and f"{b.stem}: in the catalog but its run file is missing" in out
    # rebuild skips the unreadable file; verify still reports it until it is removed
    code, out, _ = cli(["store", "rebuild", "--store", store], capsys)
    assert code == 0 and "0 run file(s)" in out
    code, out, _ = cli(["store", "verify", "--store", store], capsys)
    assert code == 1 and f"{a.stem}: unreadable run file" in out
    a.unlink()
    code, out, _ = cli(["store", "verify", "--store", store], capsys)
    assert code == 0, out


def test_verify_and_rebuild_with_a_corrupted_catalog(tmp_path, capsys):
    store = tmp_path / "store"
    two_runs(capsys, tmp_path, store)
    (store / "catalog.parquet").write_bytes(b"PAR1 garbage")
    code, out, err = cli(["store", "verify", "--store", store], capsys)
    assert code == 1 and "catalog.parquet: unreadable" in out and "Traceback" not in err
    # a run into a store with a broken catalog: one clear line, the run file kept
    code, out, err = cli(["simulate", spec_file(tmp_path, SPEC.replace("eta1 = 5.0",
                          "eta1 = 7.0")), "--store", store], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert "catalog.parquet is unreadable" in err and "fjrun store rebuild" in err
    assert len(list((store / "runs").glob("*.parquet"))) == 3
    code, _, err = cli(["store", "rebuild", "--store", store], capsys)
    assert code == 0, err
    code, out, _ = cli(["store", "verify", "--store", store], capsys)
    assert code == 0, out
    assert len(Store(store).catalog()) == 3


WRITER = textwrap.dedent("""
    import sys, time, types
    from pathlib import Path
    import pandas as pd
    from fjrun.spec import spec_from_dict, run_id
    from fjrun.store import Store

    store, who, n, table, go = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4], sys.argv[5]
    ts = pd.read_parquet(table)
    base = {"controller": {"kind": "dsc"}, "sim": {"t_end": 0.1, "dt_out": 0.002}}
    st = Store(store)
    while not Path(go).exists():
        time.sleep(0.005)
    for i in range(n):
        spec = spec_from_dict({**base, "name": f"{who}-{i}"})
        r = types.SimpleNamespace(spec=spec, run_id=run_id(spec), timeseries=ts,
                                  metrics={"itae": 1.0 + i}, stats={"method": "dopri5",
                                  "nfev": i}, wall_time=0.01)
        st.write(r)
""")


def test_two_concurrent_writers_lose_nothing(tmp_path):
    from fjrun.simulation import simulate

    res = simulate(spec_from_dict({"name": "t", "controller": {"kind": "dsc"},
                                   "sim": {"t_end": 0.1, "dt_out": 0.002}}))
    table = tmp_path / "table.parquet"
    res.timeseries.to_parquet(table)
    script = tmp_path / "writer.py"
    script.write_text(WRITER)
    store, go, n = tmp_path / "store", tmp_path / "go", 15
    procs = [subprocess.Popen([sys.executable, str(script), str(store), who, str(n), str(table),
                               str(go)]) for who in ("a", "b")]
    time.sleep(1.0)  # both import and wait at the starting line
    go.touch()
    assert [p.wait(timeout=120) for p in procs] == [0, 0]
    st = Store(store)
    cat = st.catalog()
    names = sorted(cat["name"])
    assert names == sorted(f"{w}-{i}" for w in "ab" for i in range(n))
    assert len(set(cat["run_id"])) == 2 * n and sorted(cat["run_id"]) == st.run_ids()
    assert all(pd.read_parquet(st.path_for(r)).shape == res.timeseries.shape
               for r in st.run_ids())
    assert not [p for p in store.rglob(".tmp*")]


# ---------------------------------------------------------------- determinism


def test_same_spec_identical_dataframes_and_ids(tmp_path):
    from fjrun.simulation import simulate

    spec = load_spec(spec_file(tmp_path, PROPOSED))
    a, b = simulate(spec), simulate(load_spec(spec_file(tmp_path, PROPOSED)))
    assert a.run_id == b.run_id == run_id(spec)
    pd.testing.assert_frame_equal(a.timeseries, b.timeseries, check_exact=True)
    assert a.metrics == b.metrics


def test_same_spec_byte_identical_parquet_in_two_stores(tmp_path, capsys):
    p = spec_file(tmp_path)
    ids = []
    for name in ("s1", "s2"):
        code, out, err = cli(["simulate", p, "--store", tmp_path / name, "--json"], capsys)
        assert code == 0, err
        ids.append(json.loads(out)["runs"][0]["run_id"])
        time.sleep(1.1)  # a timestamp in the file would differ now
    assert ids[0] == ids[1]
    f1, f2 = (tmp_path / s / "runs" / f"{ids[0]}.parquet" for s in ("s1", "s2"))
    assert f1.read_bytes() == f2.read_bytes()
    c1, c2 = (Store(tmp_path / s).catalog() for s in ("s1", "s2"))
    assert c1.drop(columns=["created", "wall_time"]).equals(
        c2.drop(columns=["created", "wall_time"]))


# -------------------------------------------------------------- killed sweep

SWEEP = SPEC + """
[sweep.grid]
"controller.eta1" = [3.0, 4.0, 5.0, 6.0]
"controller.eta2" = [40.0, 45.0, 50.0, 55.0]
"""


def test_kill_9_during_sweep_leaves_readable_runs_and_rerun_completes(tmp_path, capsys):
    pytest.importorskip("fjrun.sweep")
    spec = spec_file(tmp_path, SWEEP.replace("t_end = 0.2", "t_end = 0.6"))
    store = tmp_path / "store"
    n_points = 16
    proc = subprocess.Popen([*FJRUN, "sweep", str(spec), "--store", str(store), "--workers",
                             "2"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    runs = store / "runs"
    deadline = time.monotonic() + 60
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if runs.is_dir() and len([p for p in runs.glob("[!.]*.parquet")]) >= 2:
                break
            time.sleep(0.02)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the driver and its workers
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read().decode()
    done = [p for p in runs.glob("*.parquet") if not p.name.startswith(".")]
    assert 2 <= len(done) < n_points, "the sweep finished before it could be killed"
    for p in done:  # every run file present is complete
        assert len(pd.read_parquet(p)) == 301
    # the catalog may lag behind the files; rebuild, then verify passes
    code, out, err = cli(["store", "rebuild", "--store", store], capsys)
    assert code == 0, err
    code, out, err = cli(["store", "verify", "--store", store], capsys)
    assert code == 0 and "store ok" in out, out + err
    # rerunning the sweep completes the rest and reruns nothing already stored
    out = subprocess.run([*FJRUN, "sweep", str(spec), "--store", str(store), "--workers", "2",
                          "--json"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    assert len(report["runs"]) == n_points
    assert sum(r["status"] == "cached" for r in report["runs"]) >= len(done)
    st = Store(store)
    assert len(st.run_ids()) == n_points
    assert st.verify() == []
    cat = st.catalog()
    assert (cat.status == "ok").sum() == n_points


# ------------------------------------------------------------- library level


def test_loader_raises_spec_error_not_validation_error(tmp_path):
    with pytest.raises(SpecError, match=r"spec\.toml: plant\.J: must be greater than 0"):
        load_spec(spec_file(tmp_path, SPEC.replace("J = 0.5", "J = 0.0")))


@pytest.mark.parametrize("args, needle", [
    (["simulate"], "Missing argument 'specs'"),
    (["simulate", "x.toml", "--bogus"], "No such option: --bogus"),
    (["simulat"], "No such command 'simulat'"),
    (["compare", "proposed-vs-dsc", "--scenario", "windy"], "--scenario: 'windy'"),
])
def test_bad_options_one_line(tmp_path, capsys, args, needle):
    refused(capsys, args, tmp_path / "store", needle)


def test_ctrl_c_during_a_run_is_one_line_and_leaves_no_partial_file(tmp_path, capsys,
                                                                     monkeypatch):
    import pyarrow.parquet as pq

    real = pq.write_table

    def interrupted(table, where, **kw):
        real(table, where, **kw)
        raise KeyboardInterrupt

    monkeypatch.setattr(pq, "write_table", interrupted)
    store = tmp_path / "store"
    code, _, err = cli(["simulate", spec_file(tmp_path), "--store", store], capsys)
    assert code == 130 and err.strip() == "interrupted"
    assert list((store / "runs").iterdir()) == []
