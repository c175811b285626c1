"""Property tests (hypothesis): spec round trips, ``--set`` overrides, and a fuzz test
of the spec loader (it returns an Experiment or raises SpecError, nothing else)."""

from __future__ import annotations

import json
import math
import string

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from fjrun.errors import SpecError
from fjrun.spec import (
    Experiment,
    _parse_value,
    apply_overrides,
    load_spec,
    run_id,
    spec_from_dict,
)

SETTINGS = settings(max_examples=60, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.too_slow,
                                           HealthCheck.function_scoped_fixture])

positive = st.floats(min_value=1e-6, max_value=1e6, allow_nan=False, allow_infinity=False)
nonneg = st.one_of(st.just(0.0), positive)
finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)
label = st.text(alphabet=st.characters(blacklist_categories=("Cs", "Cc")), max_size=12)


def scalar_or_list(s):
    return st.one_of(s, st.lists(s, min_size=1, max_size=1))


@st.composite
def term(draw):
    if draw(st.booleans()):
        d = {"kind": "sine", "amplitude": draw(finite), "omega": draw(finite)}
        if draw(st.booleans()):
            d["phase"] = draw(finite)
    else:
        d = {"kind": "constant", "value": draw(finite)}
    if draw(st.booleans()):
        d["joint"] = 1
    return d


@st.composite
def controller(draw):
    kind = draw(st.sampled_from(["dsc", "proposed", "open-loop"]))
    d: dict = {"kind": kind}
    if kind == "dsc":
        for k in ("alpha2", "alpha3", "alpha4", "eta1", "eta2", "eta3", "eta4"):
            if draw(st.booleans()):
                d[k] = draw(positive)
    elif kind == "proposed":
        for k in ("h1", "kappa_l", "h3", "kappa_r", "alpha3", "alpha4", "eta3", "eta4",
                  "tau_filter"):
            if draw(st.booleans()):
                d[k] = draw(positive)
        for k in ("F_l", "eta_l", "F_r", "eta_r"):
            if draw(st.booleans()):
                d[k] = draw(nonneg)
        for k in ("kp", "kd"):
            if draw(st.booleans()):
                d[k] = draw(scalar_or_list(positive))
        if draw(st.booleans()):
            d["adaptation_error"] = draw(st.sampled_from(["surrogate", "true"]))
        if draw(st.booleans()):
            d["rbf"] = {"nodes": draw(st.integers(1, 9)), "width": draw(positive),
                        "span": draw(st.one_of(positive, st.fixed_dictionaries(
                            {}, optional={"q_link": positive, "tau": positive}))),
                        "layout": draw(st.sampled_from(["diagonal", "grid"])),
                        "enabled": draw(st.booleans())}
    else:
        d["torque"] = draw(st.lists(term(), max_size=2))
    return d


@st.composite
def valid_spec(draw):
    t_end = draw(st.floats(min_value=1e-3, max_value=100.0))
    dt_out = t_end * draw(st.floats(min_value=1e-4, max_value=1.0))
    assume(0 < dt_out <= t_end)
    plant = {k: draw(scalar_or_list(positive)) for k in "mlkDJ" if draw(st.booleans())}
    if draw(st.booleans()):
        plant["actual"] = {k: draw(scalar_or_list(positive)) for k in "mkJ"
                           if draw(st.booleans())}
    if draw(st.booleans()):
        plant["initial"] = {"q_link": draw(scalar_or_list(finite))}
    d = {
        "name": draw(label.filter(bool)),
        "scenario": draw(label),
        "plant": plant,
        "reference": {"terms": draw(st.lists(term(), max_size=3))},
        "disturbance": {"link": draw(st.lists(term(), max_size=2))},
        "controller": draw(controller()),
        "sim": {"t_end": t_end, "dt_out": dt_out,
                "method": draw(st.sampled_from(["dopri5", "rk4", "RK45", "Radau"]))},
    }
    if draw(st.booleans()):
        ss = t_end * draw(st.floats(min_value=0.0, max_value=0.99))
        assume(ss < t_end)
        d["metrics"] = {"steady_state_from": ss}
    return d


# ------------------------------------------------------------------ round trip


@SETTINGS
@given(valid_spec())
def test_spec_round_trip_and_stable_run_id(data):
    spec = spec_from_dict(data)
    dumped = spec.model_dump(mode="json")
    again = Experiment.model_validate(dumped)
    assert again == spec
    assert run_id(again) == run_id(spec) == run_id(spec_from_dict(data))
    # through JSON text too (what the store keeps in each file's metadata)
    text = json.dumps(dumped, sort_keys=True, allow_nan=False)
    third = Experiment.model_validate(json.loads(text))
    assert third == spec and run_id(third) == run_id(spec)
    assert third.model_dump(mode="json") == dumped


@SETTINGS
@given(valid_spec(), st.sampled_from(["plant.k", "sim.t_end", "name", "controller.kind"]))
def test_run_id_changes_with_content(data, path):
    spec = spec_from_dict(data)
    other = {"plant.k": "12345.5", "sim.t_end": "123.25", "name": '"another-name"',
             "controller.kind": '"open-loop"'}[path]
    if path == "controller.kind":
        assume(data["controller"]["kind"] != "open-loop")
        changed = spec_from_dict({**data, "controller": {"kind": "open-loop"}})
    else:
        assume(path != "sim.t_end" or ("metrics" not in data))
        # the new t_end must keep the output grid within the spec's 5e7-point limit
        assume(path != "sim.t_end" or 123.25 / data["sim"]["dt_out"] <= 5e7)
        changed = spec_from_dict(data, [f"{path}={other}"])
    assert run_id(changed) != run_id(spec)


# -------------------------------------------------------------------- --set

BASE = {"name": "prop", "controller": {"kind": "proposed"},
        "reference": {"terms": [{"kind": "sine", "amplitude": 1.0, "omega": 1.0}]},
        "sim": {"t_end": 10.0, "dt_out": 0.01}}

PATHS = {
    "plant.m": positive, "plant.l": positive, "plant.k": positive, "plant.D": positive,
    "plant.J": positive, "plant.g": nonneg, "plant.tau_max": positive,
    "plant.actual.k": positive, "plant.actual.D": positive,
    "plant.initial.q_link": finite, "plant.initial.dq_motor": finite,
    "controller.h1": positive, "controller.kappa_r": positive, "controller.alpha3": positive,
    "controller.tau_filter": positive, "controller.F_l": nonneg, "controller.eta_r": nonneg,
    "controller.kp": positive, "controller.rbf.width": positive, "controller.rbf.w0": finite,
    "controller.rbf.nodes": st.integers(1, 50), "controller.rbf.link.nodes": st.integers(1, 50),
    "controller.rbf.enabled": st.booleans(),
    "controller.adaptation_error": st.sampled_from(["surrogate", "true"]),
    "reference.terms.0.amplitude": finite, "reference.terms.0.omega": finite,
    "sim.rtol": positive, "sim.atol": positive, "sim.substeps": st.integers(1, 1000),
    "sim.max_abs_state": positive, "sim.dt_out": st.floats(1e-3, 10.0),
    "sim.method": st.sampled_from(["dopri5", "rk4", "Radau", "BDF", "LSODA"]),
    "metrics.steady_state_from": st.floats(0.0, 9.99),
    "scenario": label, "description": label,
}


def toml_literal(value, bare: bool) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if bare and value and all(c in string.ascii_letters + "-_" for c in value) and \
            _parse_value(value) == value:
        return value  # a bare word is taken as a string (unless it reads as true, nan, ...)
    return json.dumps(value, ensure_ascii=False)


def get_path(spec, path):
    node = spec
    for key in path.split("."):
        node = node[int(key)] if key.isdigit() else getattr(node, key)
    return node


@SETTINGS
@given(st.data(), st.booleans())
def test_set_override_reads_back(data, bare):
    path = data.draw(st.sampled_from(sorted(PATHS)))
    value = data.draw(PATHS[path])
    spec = spec_from_dict(BASE, [f"{path}={toml_literal(value, bare)}"])
    got = get_path(spec, path)
    assert got == value and type(got) is type(value)
    # the same override twice, or overridden again, is the last value
    spec2 = spec_from_dict(BASE, [f"{path}={toml_literal(value, bare)}"] * 2)
    assert spec2 == spec


@SETTINGS
@given(st.sampled_from(sorted(p for p, s in PATHS.items() if s in (positive, nonneg))),
       st.floats(max_value=0.0, exclude_max=False) | st.sampled_from([math.nan, math.inf]))
def test_set_override_refuses_non_physical(path, value):
    assume(not (PATHS[path] is nonneg and value == 0.0))
    lit = {math.inf: "inf"}.get(value, "nan" if math.isnan(value) else repr(value))
    with pytest.raises(SpecError, match=rf"^{path.replace('.', r'[.]')}: "):
        spec_from_dict(BASE, [f"{path}={lit}"])


# --------------------------------------------------------------------- fuzz

KEYS = ["name", "scenario", "plant", "controller", "kind", "sim", "t_end", "dt_out", "metrics",
        "steady_state_from", "reference", "terms", "amplitude", "omega", "joint", "m", "k",
        "D", "J", "actual", "initial", "q_link", "rbf", "span", "nodes", "layout", "dsc",
        "proposed", "sine", "constant", "disturbance", "link", "motor", "sweep", "grid",
        "random", "samples", "params", "uniform", "method", "substeps", "kp", "torque"]

leaves = st.one_of(
    st.none(), st.booleans(), st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(), st.text(max_size=8), st.sampled_from(["dsc", "proposed", "open-loop", "sine",
                                                        "grid", "rk4", "dopri5"]),
)
structures = st.recursive(
    leaves,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4),
        st.dictionaries(st.one_of(st.sampled_from(KEYS), st.text(max_size=6)), inner,
                        max_size=5),
    ),
    max_leaves=25,
)


def loads_or_spec_error(fn, *args):
    try:
        spec = fn(*args)
    except SpecError as exc:
        msg = str(exc)
        assert msg and "\n" not in msg
        return None
    assert isinstance(spec, Experiment)
    run_id(spec)  # every spec that validates can be hashed (and so stored)
    return spec


@SETTINGS
@given(structures)
def test_fuzz_random_structures(data):
    loads_or_spec_error(spec_from_dict, data)


def set_path(d, path, value):
    node = d
    for key in path[:-1]:
        nxt = node.get(key) if isinstance(node, dict) else None
        if not isinstance(nxt, dict):
            nxt = node[key] = {}
        node = nxt
    node[path[-1]] = value


@SETTINGS
@given(valid_spec(), st.lists(st.lists(st.sampled_from(KEYS), min_size=1, max_size=3),
                              min_size=1, max_size=3), st.data())
def test_fuzz_mutated_valid_specs(data, paths, draw):
    """A valid spec with random values planted at (mostly real) paths."""
    import copy

    from fjrun.build import build

    d = copy.deepcopy(data)
    for path in paths:
        set_path(d, path, draw.draw(structures))
    spec = loads_or_spec_error(spec_from_dict, d)
    if spec is not None and spec.sweep is None:
        try:
            build(spec)  # a spec that validates also builds (or says why not)
        except SpecError:
            pass


@SETTINGS
@given(st.lists(st.one_of(
    st.text(max_size=30),
    st.builds(lambda p, v: f"{p}={v}",
              st.lists(st.one_of(st.sampled_from(KEYS), st.sampled_from(["0", "1", "-1", ""]),
                                 st.text(max_size=4)), min_size=1, max_size=4).map(".".join),
              st.one_of(st.text(max_size=10), st.sampled_from(
                  ["1", "nan", "-inf", "[1, 2]", "{a = 1}", "true", '"x"', "1979-05-27",
                   "[[", "0x1f", "{kind = 'dsc'}", "[]", "{}"])))),
    min_size=1, max_size=4))
def test_fuzz_random_overrides(overrides):
    loads_or_spec_error(spec_from_dict, BASE, overrides)
    try:
        apply_overrides(BASE, overrides)
    except SpecError:
        pass


TOML_LINES = st.one_of(
    st.builds(lambda k, v: f"{k} = {v}", st.sampled_from(KEYS + ["a.b", '"x y"', "sim.t_end"]),
              st.sampled_from(['"dsc"', "1", "1.5", "nan", "inf", "-0.0", "true", "[1, 2]",
                               "{ kind = \"dsc\" }", "[]", "1979-05-27T07:32:00Z", "'lit'",
                               '"""multi\nline"""', "0o17", "1e400"])),
    st.builds(lambda k: f"[{k}]", st.sampled_from(
        ["controller", "controler", "plant", "plant.actual", "sim", "sweep.grid", "metrics",
         "reference", "x.y.z"])),
    st.builds(lambda k: f"[[{k}]]", st.sampled_from(["reference.terms", "plant", "terms"])),
    st.text(max_size=20),
)


@SETTINGS
@given(st.lists(TOML_LINES, max_size=12), st.booleans())
def test_fuzz_random_toml_files(tmp_path_factory, lines, with_base):
    head = 'name = "fuzz"\n[controller]\nkind = "dsc"\n' if with_base else ""
    p = tmp_path_factory.mktemp("fuzz") / "spec.toml"
    p.write_text(head + "\n".join(lines) + "\n", encoding="utf-8", errors="surrogatepass")
    loads_or_spec_error(load_spec, p)


@SETTINGS
@given(st.binary(max_size=200), st.sampled_from(["spec.toml", "spec.json", "spec"]))
def test_fuzz_random_bytes(tmp_path_factory, raw, name):
    p = tmp_path_factory.mktemp("bytes") / name
    p.write_bytes(raw)
    loads_or_spec_error(load_spec, p)
