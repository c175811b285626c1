"""The search vocabulary shared by ``fjrun tune`` and ``fjrun stress``: parameter
ranges over spec fields, objectives over metrics, constraints, plant sets.

Every parser here refuses bad input with a :class:`fjrun.errors.SpecError` of one
line naming the option and the problem, before anything runs or is written.

Ranges (``--param PATH=RANGE``, ``--box PATH=RANGE``), PATH a dotted spec path
as for ``--set`` (list items by index: ``disturbance.link.0.amplitude``):

- ``a..b``: a float, uniform in [a, b];
- ``log:a..b``: a float, log-uniform in [a, b] (a > 0);
- ``int:a..b`` (``int:log:a..b``): an integer in [a, b] (log-uniform);
- ``-20%..+20%``: relative to the value the spec holds at PATH, here
  [0.8 v, 1.2 v] (a per-joint list is scaled element-wise by one factor);
  ``log:`` may precede it;
- ``choice:a,b,c``: one of the listed values (TOML literals or bare words).
"""

from __future__ import annotations

import difflib
import json
import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fjrun.errors import SpecError

__all__ = ["Param", "Objective", "Constraint", "PlantSet", "parse_param", "parse_objective",
           "parse_constraint", "parse_plants", "known_metrics", "base_mapping", "with_values",
           "aggregate", "AGGREGATES"]

AGGREGATES = ("mean", "p90", "worst")
_MISSING = object()


@dataclass(frozen=True)
class Param:
    """One searched spec field: ``kind`` 'float', 'int' or 'choice'. For a relative
    range, ``low``/``high`` are factors of ``base`` (the spec's own value)."""

    path: str
    kind: str
    low: float = math.nan
    high: float = math.nan
    log: bool = False
    choices: tuple[Any, ...] = ()
    relative: bool = False
    base: Any = None
    text: str = ""

    def value(self, x: Any) -> Any:
        """The spec value of a drawn ``x`` (a factor times the base for a relative range)."""
        if self.kind == "choice" or not self.relative:
            return x
        if isinstance(self.base, list):
            return [float(v * x) for v in self.base]
        return float(self.base * x)

    def from_unit(self, u: float) -> Any:
        """The drawn value at ``u`` in [0, 1] (a box search works on the unit cube)."""
        if self.log:
            x = math.exp(math.log(self.low) + u * (math.log(self.high) - math.log(self.low)))
        else:
            x = self.low + u * (self.high - self.low)
        return int(round(x)) if self.kind == "int" else float(x)

    def suggest(self, trial) -> Any:
        """Ask an optuna trial for this parameter (its name is the path)."""
        if self.kind == "choice":
            return trial.suggest_categorical(self.path, list(self.choices))
        if self.kind == "int":
            return trial.suggest_int(self.path, int(self.low), int(self.high), log=self.log)
        return trial.suggest_float(self.path, self.low, self.high, log=self.log)


# ------------------------------------------------------------------ spec paths


def base_mapping(spec_path: str | Path, overrides: list[str] | None):
    """(raw mapping with --set applied and any [sweep] table removed, validated spec)."""
    from fjrun.spec import _read_mapping, apply_overrides, spec_from_dict, with_path_prefix

    path = Path(spec_path)

    def load():
        raw = apply_overrides(_read_mapping(path), overrides or [])
        raw.pop("sweep", None)
        return raw, spec_from_dict(raw)

    return with_path_prefix(path, load)


def _lookup(resolved: Any, path: str) -> Any:
    node = resolved
    for key in path.split("."):
        if isinstance(node, list):
            if not key.isdigit() or int(key) >= len(node):
                return _MISSING
            node = node[int(key)]
        elif isinstance(node, dict):
            if key not in node:
                return _MISSING
            node = node[key]
        else:
            return _MISSING
    return node


def _paths(resolved: Any, prefix: str = "") -> list[str]:
    out: list[str] = []
    if isinstance(resolved, dict):
        for k, v in resolved.items():
            out += _paths(v, f"{prefix}{k}.")
    elif isinstance(resolved, list) and resolved and isinstance(resolved[0], dict):
        for i, v in enumerate(resolved):
            out += _paths(v, f"{prefix}{i}.")
    else:
        out.append(prefix[:-1])
    return out


def _field(opt: str, path: str, resolved: dict) -> Any:
    """The resolved value at ``path``; SpecError naming the option for an unknown field."""
    if not path or not all(path.split(".")):
        raise SpecError(f"{opt} {path!r}: empty key in path")
    value = _lookup(resolved, path)
    if value is _MISSING:
        close = difflib.get_close_matches(path, _paths(resolved), n=1, cutoff=0.6)
        hint = f" (did you mean {close[0]}?)" if close else ""
        raise SpecError(f"{opt} {path}: no such field in the spec{hint}")
    if isinstance(value, dict):
        raise SpecError(f"{opt} {path}: is a table, not a value (name one of its fields)")
    return value


def with_values(raw: dict, values: dict[str, Any]):
    """The spec ``raw`` with ``values`` (path -> value) set: (mapping, Experiment);
    pydantic's ValidationError propagates (a point the fields refuse)."""
    from fjrun.spec import Experiment
    from fjrun.sweep import _set_path

    data = json.loads(json.dumps(raw))
    for path, value in values.items():
        _set_path(data, path, value, path)
    return data, Experiment.model_validate(data)


def _check_value(opt: str, raw: dict, path: str, value: Any) -> None:
    from pydantic import ValidationError

    from fjrun.errors import format_validation_error
    from fjrun.spec import Experiment

    try:
        with_values(raw, {path: value})
    except ValidationError as exc:
        raise SpecError(f"{opt} {path}={_show(value)}: "
                        f"{format_validation_error(exc, Experiment)}") from None
    except SpecError as exc:
        raise SpecError(f"{opt} {path}: {exc}") from None


def _show(v: Any) -> str:
    return f"{v:.6g}" if isinstance(v, float) else str(v)


_NUM = r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?"
_RANGE = re.compile(rf"^({_NUM})(%?)\.\.({_NUM})(%?)$")


def _literal(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_param(text: str, raw: dict, spec, opt: str = "--param") -> Param:
    """``PATH=RANGE`` (see the module docstring) checked against the spec: the field
    exists and both ends of the range validate."""
    from fjrun.spec import resolved_dict

    path, eq, rng = text.partition("=")
    path, rng = path.strip(), rng.strip()
    if not eq or not rng:
        raise SpecError(f"{opt} {text!r}: expected PATH=RANGE (e.g. controller.kp=log:10..1000)")
    base = _field(opt, path, resolved_dict(spec))
    where = f"{opt} {path}={rng}"
    if rng.startswith("choice:"):
        items = [_literal(s.strip()) for s in rng[len("choice:"):].split(",") if s.strip()]
        if not items:
            raise SpecError(f"{where}: empty choice (give choice:a,b,...)")
        if len({json.dumps(c, sort_keys=True, default=str) for c in items}) != len(items):
            raise SpecError(f"{where}: a choice is listed twice")
        if any(not isinstance(c, str | int | float | bool) for c in items):
            raise SpecError(f"{where}: choices must be numbers, booleans or words")
        for c in items:
            _check_value(opt, raw, path, c)
        return Param(path, "choice", choices=tuple(items), text=text)
    kind, log, rest = "float", False, rng
    for _ in range(2):
        if rest.startswith("log:"):
            log, rest = True, rest[4:]
        elif rest.startswith("int:"):
            kind, rest = "int", rest[4:]
    m = _RANGE.match(rest.replace(" ", ""))
    if m is None:
        raise SpecError(f"{where}: expected a..b, log:a..b, int:a..b, -20%..+20% or "
                        "choice:a,b,...")
    lo, lo_pct, hi, hi_pct = float(m[1]), m[2], float(m[3]), m[4]
    if bool(lo_pct) != bool(hi_pct):
        raise SpecError(f"{where}: give both ends in % or neither")
    relative = bool(lo_pct)
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise SpecError(f"{where}: the ends must be finite")
    if relative:
        if kind == "int":
            raise SpecError(f"{where}: a relative range is a float range (drop int:)")
        nums = base if isinstance(base, list) else [base]
        if not nums or any(isinstance(v, bool) or not isinstance(v, int | float) for v in nums):
            raise SpecError(f"{where}: a % range needs a number at {path} in the spec "
                            f"(it holds {base!r})")
        lo, hi = 1.0 + lo / 100.0, 1.0 + hi / 100.0
    if not lo < hi:
        raise SpecError(f"{where}: empty range (low {_show(lo)} >= high {_show(hi)})")
    if log and lo <= 0:
        raise SpecError(f"{where}: a log range must lie above 0 (low {_show(lo)})")
    if kind == "int" and not (float(lo).is_integer() and float(hi).is_integer()):
        raise SpecError(f"{where}: an integer range needs integer ends")
    p = Param(path, kind, lo, hi, log, relative=relative, base=base if relative else None,
              text=text)
    for x in (lo, hi):
        _check_value(opt, raw, path, p.value(int(x) if kind == "int" else x))
    return p


def parse_params(texts: list[str], raw: dict, spec, opt: str = "--param") -> list[Param]:
    if not texts:
        raise SpecError(f"{opt}: give at least one (e.g. {opt} controller.kp=log:10..1000)")
    params = [parse_param(t, raw, spec, opt) for t in texts]
    paths = [p.path for p in params]
    dup = sorted({p for p in paths if paths.count(p) > 1})
    if dup:
        raise SpecError(f"{opt} {dup[0]}: named twice")
    return params


# ------------------------------------------------------------------- metrics


def known_metrics(spec) -> list[str]:
    """The metric names every run of ``spec`` has (fjrun.metrics), per joint too."""
    from fjrun.metrics import METRIC_KEYS

    n = spec.plant.n_joints
    names = list(METRIC_KEYS) + [f"{k}_{i}" for k in METRIC_KEYS for i in range(1, n + 1)]
    from fjrun.blocks.registry import controller_hook

    own = controller_hook(spec.controller.kind, "metric_names")  # the kind's run_metrics
    if own is not None:
        names += list(own(n))
    return names


def _metric(opt: str, name: str, spec) -> str:
    known = known_metrics(spec)
    if name not in known:
        close = difflib.get_close_matches(name, known, n=1)
        hint = f" (did you mean {close[0]}?)" if close else ""
        raise SpecError(f"{opt}: unknown metric {name!r}{hint}; known: "
                        f"{', '.join(k for k in known if not k[-1].isdigit())}")
    return name


@dataclass(frozen=True)
class Objective:
    """A weighted sum of metrics, minimised: ``terms`` = ((weight, metric), ...)."""

    terms: tuple[tuple[float, str], ...]
    text: str

    def of(self, metrics: dict[str, float]) -> float:
        return float(sum(w * float(metrics[m]) for w, m in self.terms))

    @property
    def name(self) -> str:
        return self.terms[0][1] if len(self.terms) == 1 and self.terms[0][0] == 1.0 \
            else self.text


_TERM = re.compile(rf"\s*([+-]?)\s*(?:({_NUM})\s*\*\s*)?([A-Za-z_][A-Za-z0-9_]*)\s*")


def parse_objective(text: str, spec, opt: str = "--objective") -> Objective:
    """``itae`` or a weighted sum ``itae + 1e-4*control_effort`` (minimised)."""
    body = text.strip()
    if not body:
        raise SpecError(f"{opt}: empty objective")
    terms, pos = [], 0
    while pos < len(body):
        m = _TERM.match(body, pos)
        if m is None or m.end() == pos or (terms and not m[1]):
            raise SpecError(f"{opt} {text!r}: expected metric or weight*metric terms joined "
                            f"by + or - (at {body[pos:]!r})")
        w = (float(m[2]) if m[2] else 1.0) * (-1.0 if m[1] == "-" else 1.0)
        if not math.isfinite(w):
            raise SpecError(f"{opt} {text!r}: weight must be finite")
        terms.append((w, _metric(f"{opt} {text!r}", m[3], spec)))
        pos = m.end()
    return Objective(tuple(terms), body)


@dataclass(frozen=True)
class Constraint:
    """``metric <= bound`` (or >=); optuna's convention: ``violation`` <= 0 feasible."""

    metric: str
    op: str
    bound: float
    text: str

    def violation(self, value: float) -> float:
        return float(value - self.bound if self.op == "<=" else self.bound - value)


_CON = re.compile(rf"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*(<=|>=|<|>)\s*({_NUM})\s*$")


def parse_constraint(text: str, spec, opt: str = "--constraint") -> Constraint:
    m = _CON.match(text)
    if m is None:
        raise SpecError(f"{opt} {text!r}: expected 'metric <= number' or 'metric >= number'")
    op = "<=" if m[2] in ("<=", "<") else ">="
    return Constraint(_metric(f"{opt} {text!r}", m[1], spec), op, float(m[3]), text.strip())


def aggregate(values: list[float], how: str) -> float:
    """One number of a trial's per-plant values: mean, p90 (numpy's linear
    interpolation) or worst (the largest: every objective is minimised)."""
    v = np.asarray(values, dtype=float)
    if how == "mean":
        return float(v.mean())
    if how == "p90":
        return float(np.percentile(v, 90))
    return float(v.max())


# ---------------------------------------------------------------- plant sets


@dataclass(frozen=True)
class PlantSet:
    """``samples`` seeded draws of a spec file's ``[sweep.random.params]`` (the
    file's seed; its grid is ignored): sample s applied to any spec gives the same
    perturbed plant as the file's Monte Carlo sweep's sample s, relative kinds
    scaling the value that spec holds."""

    source: str
    samples: int
    seed: int
    params: dict[str, Any]  # path -> fjrun.spec.Distribution
    U: Any
    Z: Any

    def values(self, resolved: dict, s: int) -> dict[str, Any]:
        from fjrun.sweep import _value

        return {p: _value(d, self.U[s, j], self.Z[s, j], _lookup(resolved, p), p)
                for j, (p, d) in enumerate(sorted(self.params.items()))}

    def key(self) -> dict[str, Any]:
        return {"source": Path(self.source).name, "samples": self.samples, "seed": self.seed,
                "params": {p: d.model_dump(exclude_none=True)
                           for p, d in sorted(self.params.items())}}


def parse_plants(text: str, opt: str = "--plants") -> PlantSet:
    """``FILE:N``: N draws of FILE's [sweep.random] (all its samples without :N)."""
    from pydantic import ValidationError

    from fjrun.spec import RandomSweep, _read_mapping, format_validation_error
    from fjrun.sweep import _draw

    path, _, n = text.rpartition(":") if re.search(r":\d+$", text) else (text, "", "")
    try:
        data = _read_mapping(Path(path))
    except SpecError as exc:
        raise SpecError(f"{opt} {text}: {exc}") from None
    table = (data.get("sweep") or {}).get("random")
    if not isinstance(table, dict):
        raise SpecError(f"{opt} {text}: {path} has no [sweep.random] table to draw plants from")
    if n:
        table = {**table, "samples": int(n)}
    try:
        rnd = RandomSweep.model_validate(table)
    except ValidationError as exc:
        raise SpecError(f"{opt} {text}: {format_validation_error(exc, RandomSweep)}") from None
    U, Z = _draw(rnd, len(rnd.params))
    return PlantSet(path, rnd.samples, rnd.seed, dict(rnd.params), U, Z)


def check_plants(plants: PlantSet, raw: dict, spec, opt: str = "--plants") -> None:
    """Every draw applied to the spec validates, else SpecError (it would fail every trial)."""
    from pydantic import ValidationError

    from fjrun.spec import Experiment, format_validation_error, resolved_dict

    resolved = resolved_dict(spec)
    for p in plants.params:
        _field(opt, p, resolved)
    for s in range(plants.samples):
        try:
            with_values(raw, plants.values(resolved, s))
        except (ValidationError, SpecError) as exc:
            msg = format_validation_error(exc, Experiment) if isinstance(
                exc, ValidationError) else str(exc)
            raise SpecError(f"{opt}: draw {s} does not validate on this spec: {msg}") from None
