"""Sweep expansion: a spec's ``[sweep]`` tables into resolved points (fjrun.sweep).

Expansion
    ``[sweep.grid]`` maps dotted paths to lists of values (Cartesian product, in
    the order the paths are written); ``[sweep.random]`` draws ``samples`` values
    of every path in ``[sweep.random.params]``. With both, every grid point gets
    every random sample: ``len(grid) * samples`` points, grid-major.

    Random draws come from ``numpy.random.default_rng(seed)`` as one matrix of
    standard variates (``U(0, 1)`` for the uniform kinds, ``N(0, 1)`` for the
    normal kinds; columns in sorted path order; sample by sample, so the first k
    samples do not depend on ``samples``) drawn once in the driver, so a
    sample is reproducible from the seed whatever the worker count, and every
    grid point sees the same draws (for example both controllers face the same
    perturbed plants: a paired comparison). The relative kinds scale the value
    the grid point's resolved spec holds at that path.

    Each point is a fully resolved :class:`fjrun.spec.Experiment` (the sweep
    table removed, the point's values set at their paths, validated); its run id
    is :func:`fjrun.spec.run_id`, so identical points are one run.
"""

from __future__ import annotations

import itertools
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fjrun.errors import SpecError
from fjrun.spec import Experiment, Sweep, resolved_dict, run_id, spec_from_dict

__all__ = ["Point", "expand", "expand_file", "stream", "stream_file", "point_label"]

_UNIFORM_KINDS = ("uniform", "relative_uniform")


@dataclass(frozen=True)
class Point:
    """One resolved sweep point."""

    index: int
    spec: Experiment | None  # None when the point's spec does not validate (see error)
    run_id: str
    overrides: dict[str, Any]  # path -> value set at this point (tables shown by kind)
    error: str | None = None  # why the point's spec is invalid (a failed point)
    data: dict[str, Any] | None = None  # the raw mapping of an invalid point
    label: str = ""  # the point named after its values, e.g. "tiny[kp=25, kd=10]"
    kind: str = "grid"  # 'grid' (deterministic) or 'random' (Monte Carlo draws)
    zipped: tuple[str, ...] = ()  # the [sweep.zip] paths (one axis, moved together)


# ------------------------------------------------------------------ expansion


def _set_path(data: dict[str, Any], path: str, value: Any, where: str) -> None:
    """Set ``value`` at dotted ``path`` in a raw spec mapping (tables created as needed)."""
    keys = path.split(".")
    if not all(keys):
        raise SpecError(f"{where}: empty key in path {path!r}")
    node: Any = data
    for depth, key in enumerate(keys):
        last = depth == len(keys) - 1
        here = ".".join(keys[: depth + 1])
        if isinstance(node, list):
            try:
                idx = int(key)
            except ValueError:
                raise SpecError(f"{where}: {here}: {key!r} is not a list index") from None
            if not 0 <= idx < len(node):
                raise SpecError(f"{where}: {here}: index {idx} out of range "
                                f"(length {len(node)})")
            if last:
                node[idx] = value
            else:
                node = node[idx]
            continue
        if not isinstance(node, dict):
            raise SpecError(f"{where}: {'.'.join(keys[:depth])} is a value, not a table")
        if last:
            node[key] = value
        else:
            if node.get(key) is None:
                node[key] = {}
            node = node[key]


def _get_path(data: Any, path: str) -> Any:
    node = data
    for key in path.split("."):
        if isinstance(node, list):
            try:
                node = node[int(key)]
            except (ValueError, IndexError):
                return None
        elif isinstance(node, dict):
            node = node.get(key)
        else:
            return None
    return node


def _label(value: Any) -> Any:
    if isinstance(value, dict):
        return value.get("kind", "{...}")
    return value


def _short_names(paths: list[str]) -> dict[str, str]:
    """Each swept path by its last key when that is unique among them, else in full."""
    last = [p.rsplit(".", 1)[-1] for p in paths]
    return {p: (k if last.count(k) == 1 else p) for p, k in zip(paths, last, strict=True)}


def _fmt_value(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, list):
        return "[" + ",".join(_fmt_value(x) for x in v) + "]"
    return str(v)


def point_label(name: str, values: dict[str, Any], short: dict[str, str],
                sample: int | None = None) -> str:
    """A point named after its values: ``name[kp=25, kd=10]``, a random draw
    ``name[kp=25]#7`` (sample 7). Display only: the run id hashes the spec, whose
    ``name`` stays the base spec's, so naming points changes no stored run id."""
    inner = ", ".join(f"{short.get(p, p)}={_fmt_value(v)}" for p, v in values.items())
    out = f"{name}[{inner}]" if inner else name
    return out if sample is None else f"{out}#{sample}"


def _validate(data: dict[str, Any], where: str) -> Experiment:
    try:
        return spec_from_dict(data)
    except SpecError as exc:
        raise SpecError(f"{where}: {exc}") from None


def _draw(random_sweep, n_params: int) -> tuple[np.ndarray, np.ndarray]:
    """Per sample, n U(0, 1) then n N(0, 1) variates: the first k samples are the
    same whatever ``samples`` is, so raising it extends a finished sweep."""
    rng = np.random.default_rng(random_sweep.seed)
    U = np.empty((random_sweep.samples, n_params))
    Z = np.empty((random_sweep.samples, n_params))
    for s in range(random_sweep.samples):
        U[s] = rng.random(n_params)
        Z[s] = rng.standard_normal(n_params)
    return U, Z


def _value(dist, u: float, z: float, base: Any, path: str) -> Any:
    kind = dist.kind
    if kind == "uniform":
        a, b = dist.uniform
        return float(a + (b - a) * u)
    if kind == "normal":
        mu, sigma = dist.normal
        return float(mu + sigma * z)
    factor = 1.0 + (dist.relative_uniform * (2.0 * u - 1.0) if kind == "relative_uniform"
                    else dist.relative_normal * z)

    def scale(v: Any) -> float:
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise SpecError(
                f"sweep.random.params.{path}: {kind} needs a number at {path} in the "
                f"resolved spec (got {v!r})"
            )
        return float(v * factor)

    if isinstance(base, list):
        return [scale(v) for v in base]
    return scale(base)


@dataclass(frozen=True)
class _Plan:
    """A checked sweep, ready to be expanded point by point."""

    name: str
    base: dict[str, Any]
    grid_paths: list[str]
    combos: list[tuple]
    zip_paths: list[str]
    kind: str
    rnd: Any
    rnd_paths: list[str]
    U: Any
    Z: Any

    @property
    def size(self) -> int:
        """Points before duplicates are dropped (an upper bound of the distinct points)."""
        return len(self.combos) * (self.rnd.samples if self.rnd else 1)


def _plan(data: dict[str, Any], overrides: list[str] | None) -> _Plan:
    from fjrun.spec import apply_overrides

    raw = apply_overrides(data, overrides or [])
    base_spec = spec_from_dict(raw)  # checks the sweep table and the base spec
    sweep: Sweep | None = base_spec.sweep
    if sweep is None:
        raise SpecError("sweep: the spec has no [sweep] table (use 'fjrun simulate' for one run)")
    grid_paths = list(sweep.grid)
    axes = [[(v,) for v in sweep.grid[q]] for q in grid_paths]
    zip_paths = list(sweep.zip)
    if zip_paths:  # one more axis: the zipped lists move together
        grid_paths += zip_paths
        axes.append(list(zip(*(sweep.zip[q] for q in zip_paths), strict=True)))
    rnd = sweep.random
    rnd_paths = sorted(rnd.params) if rnd else []
    U, Z = _draw(rnd, len(rnd_paths)) if rnd else (None, None)
    return _Plan(name=base_spec.name, base={k: v for k, v in raw.items() if k != "sweep"},
                 grid_paths=grid_paths,
                 combos=[sum(c, ()) for c in itertools.product(*axes)] or [()],
                 zip_paths=zip_paths, kind=sweep.kind,
                 rnd=rnd, rnd_paths=rnd_paths, U=U, Z=Z)


def _invalid_id(data: dict[str, Any]) -> str:
    """Id of a point whose spec does not validate (no run id exists): a hash of
    its raw mapping, 16 hex digits like a run id, stable across reruns."""
    import hashlib

    from fjrun._version import __version__

    payload = json.dumps({"invalid_point": data, "fjrun": __version__}, sort_keys=True,
                         separators=(",", ":"), default=str)
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


def _grid_point(plan: _Plan, combo: tuple) -> tuple[dict[str, Any], dict[str, Any], Experiment]:
    gdata = json.loads(json.dumps(plan.base))
    gset: dict[str, Any] = {}
    for path, value in zip(plan.grid_paths, combo, strict=True):
        where = f"sweep.{'zip' if path in plan.zip_paths else 'grid'}.{path}"
        _set_path(gdata, path, json.loads(json.dumps(value)), where)
        gset[path] = _label(value)
    return gdata, gset, _validate(gdata, f"sweep point {gset}")


def _sample_point(plan: _Plan, gdata, gspec_bases, s: int, where: str):
    """(point values, raw mapping, Experiment or None, error or None) of random
    sample ``s``: a drawn value that fails validation (a negative mass from a
    normal draw) is a failed point, not bad input."""
    from pydantic import ValidationError

    from fjrun.errors import format_validation_error

    sample = {p: _value(plan.rnd.params[p], plan.U[s, j], plan.Z[s, j], gspec_bases[p], p)
              for j, p in enumerate(plan.rnd_paths)}
    pdata = json.loads(json.dumps(gdata))
    for path, value in sample.items():
        _set_path(pdata, path, value, f"sweep.random.params.{path}")
    try:
        return sample, pdata, Experiment.model_validate(pdata), None
    except ValidationError as exc:
        return sample, pdata, None, f"{where}: {format_validation_error(exc, Experiment)}"


def _check_plan(plan: _Plan) -> None:
    """Refuse bad sweep tables before anything runs: every grid point must
    validate (its values are written in the table), and so must every grid
    point with each random path at the centre of its distribution (the mean
    of a normal, the middle of a uniform, the grid point's own value for the
    relative kinds): a random path that is no spec field, or a distribution
    centred on a value the field refuses, is a table error, while a draw that
    strays outside the field's range is a failed point."""
    for combo in plan.combos:
        gdata, gset, gspec = _grid_point(plan, combo)
        if plan.rnd is None:
            continue
        resolved = resolved_dict(gspec)
        cdata = json.loads(json.dumps(gdata))
        for p in plan.rnd_paths:
            centre = _value(plan.rnd.params[p], 0.5, 0.0, _get_path(resolved, p), p)
            _set_path(cdata, p, centre, f"sweep.random.params.{p}")
        _validate(cdata, f"sweep.random.params (centre of the distributions, "
                         f"{gset or 'base'})")


def _iter_plan(plan: _Plan):
    """The distinct points of a checked plan, one at a time (duplicates by run id
    dropped, first kept): only a set of run ids is kept, never the points."""
    seen: set[str] = set()
    n = 0
    idx = 0
    short = _short_names(plan.grid_paths)
    named = {"kind": plan.kind, "zipped": tuple(plan.zip_paths)}
    for combo in plan.combos:
        gdata, gset, gspec = _grid_point(plan, combo)
        if plan.rnd is None:
            rid = run_id(gspec)
            idx += 1
            if rid not in seen:
                seen.add(rid)
                yield Point(n, gspec, rid, dict(gset),
                            label=point_label(plan.name, gset, short), **named)
                n += 1
            continue
        resolved = resolved_dict(gspec)
        bases = {p: _get_path(resolved, p) for p in plan.rnd_paths}
        for s in range(plan.rnd.samples):
            sample, pdata, spec, error = _sample_point(
                plan, gdata, bases, s, f"sweep point {idx} (sample {s} of {gset or 'base'})")
            point_set = {**gset, "sample": s, **sample}
            rid = run_id(spec) if spec is not None else _invalid_id(pdata)
            idx += 1
            if rid in seen:
                continue
            seen.add(rid)
            yield Point(n, spec, rid, point_set, error=error, data=pdata if error else None,
                        label=point_label(plan.name, gset, short, s), **named)
            n += 1


def expand(data: dict[str, Any], overrides: list[str] | None = None) -> tuple[str, list[Point]]:
    """Expand a raw spec mapping with a ``sweep`` table into resolved points.

    ``overrides`` (``--set`` strings) apply to the base spec first (they may
    also change the sweep table itself, e.g. ``sweep.random.samples=10``).
    Returns the base spec's name and the distinct points (duplicates by run id
    dropped, first kept). Raises :class:`SpecError` for an invalid base spec or
    sweep table (every grid point is checked); a random draw that does not
    validate is a point with ``error`` set (run as a failed point).
    """
    plan = _plan(data, overrides)
    _check_plan(plan)
    return plan.name, list(_iter_plan(plan))


def stream(data: dict[str, Any], overrides: list[str] | None = None):
    """Like :func:`expand`, but the points come one at a time: returns (name,
    upper bound of the number of points, iterator of points). The base spec and
    the sweep table are checked before this returns."""
    plan = _plan(data, overrides)
    _check_plan(plan)
    return plan.name, plan.size, _iter_plan(plan)


def stream_file(path: str | Path, overrides: list[str] | None = None):
    """:func:`stream` on a TOML or JSON spec file (errors prefixed with the path)."""
    from fjrun.spec import _read_mapping, with_path_prefix

    path = Path(path)
    return with_path_prefix(path, lambda: stream(_read_mapping(path), overrides))


def expand_file(path: str | Path, overrides: list[str] | None = None) -> tuple[str, list[Point]]:
    """:func:`expand` on a TOML or JSON spec file (errors prefixed with the path)."""
    from fjrun.spec import _read_mapping, with_path_prefix

    path = Path(path)
    return with_path_prefix(path, lambda: expand(_read_mapping(path), overrides))
