"""Experiment specifications: typed, validated, frozen records.

An experiment joins a plant (nominal model the controller sees, and optionally
the true plant), disturbances, a reference, a controller, solver settings and
metric settings. Every choice the paper leaves open is a named field with a
documented default; units are in each field's description.

Specs are read from TOML (stdlib ``tomllib``) or JSON. ``--set dotted.path=value``
overrides are applied to the raw mapping *before* validation, so a misspelt
path is rejected like a misspelt key in the file.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import tomllib
import typing
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    BeforeValidator,
    Discriminator,
    Field,
    Tag,
    ValidationError,
    field_validator,
    model_validator,
)

from fjrun import solvers as _solvers
from fjrun._version import __version__
from fjrun.blocks import registry
from fjrun.blocks.types import (  # noqa: F401 - the spec vocabulary, re-exported
    Constant,
    Finite,
    FiniteOrList,
    NonNegative,
    Number,
    Positive,
    PositiveOrList,
    Sine,
    Term,
    check_lengths,
    per_joint,
)
from fjrun.blocks.types import Model as _Model
from fjrun.errors import SpecError
from fjrun.spec_messages import format_validation_error

__all__ = [
    "Experiment",
    "load_spec",
    "spec_from_dict",
    "apply_overrides",
    "resolved_dict",
    "run_id",
]

# ------------------------------------------------------- blocks (registry)
# Every plant and controller model lives in its block module; the unions below
# derive from the registry (fjrun.blocks.registry), so a new kind is one module
# and one registry line.


def _union(stage, default: str | None = None):
    specs = [s for s in stage.specs() if s is not None]
    if len(specs) == 1:
        return specs[0]
    members = tuple(Annotated[m, Tag(k)] for k, m in zip(stage.kinds, specs, strict=True))
    if default is None:
        return Annotated[typing.Union[members], Field(discriminator="kind")]  # noqa: UP007

    def kind_of(v: Any) -> Any:
        return v.get("kind", default) if isinstance(v, dict) else getattr(v, "kind", None)

    return Annotated[typing.Union[members], Discriminator(kind_of)]  # noqa: UP007


Plant = _union(registry.PLANTS, default=registry.PLANTS.kinds[0])
Controller = _union(registry.CONTROLLERS)
CONTROLLER_KINDS = registry.CONTROLLERS.kinds
PLANT_KINDS = registry.PLANTS.kinds

# the open-loop controller's model (the sampled-data check refuses it)
OpenLoop = registry.CONTROLLERS.module("open-loop").Spec


class Disturbance(_Model):
    """External torques, each a sum of terms [N m]."""

    link: list[Term] = Field(default_factory=list, description="tau_dl on the link side")
    motor: list[Term] = Field(default_factory=list, description="tau_dr on the motor side")


class Reference(_Model):
    """Desired link trajectory q_ld(t) [rad], a sum of terms with analytic derivatives."""

    terms: list[Term] = Field(
        default_factory=lambda: [Sine(kind="sine", amplitude=1.0, omega=1.0)],
        description="default q_ld = sin(t)",
    )
    smooth_start: NonNegative = Field(
        0.0,
        description="blend time T [s]: the reference tracked is q_r = q0 + s(t/T) (q_ld - q0), "
        "q0 = plant.initial.q_link, s the degree-9 smoothstep (derivatives 1..4 zero at 0 "
        "and 1), so it starts at the arm's initial position at rest and equals q_ld from "
        "t = T; 0 = off (q_r = q_ld)",
    )


# ------------------------------------------------------------------- solver

# the solvers' one table (fjrun.solvers): compiled methods, then scipy's
COMPILED_METHODS = tuple(_solvers.METHODS)
SCIPY_METHODS = _solvers.SCIPY_METHODS


class Sim(_Model):
    """Solver settings."""

    t_end: Positive = Field(10.0, description="final time [s]")
    dt_out: Positive = Field(1e-3, description="output grid spacing [s]")
    method: Literal[_solvers.METHOD_NAMES] = Field(  # type: ignore[valid-type]
        "dopri5",
        description="compiled 'dopri5' (adaptive Dormand-Prince 5(4), default), "
        "compiled 'rk4' (fixed step dt_out/substeps), compiled 'ros34pw2' (stiff: "
        "Rosenbrock-W order 3, reused finite-difference Jacobian, dense output; "
        "see docs/performance.md), or a scipy solve_ivp method",
    )
    rtol: Positive = Field(1e-6, description="relative tolerance")
    atol: Positive = Field(1e-8, description="absolute tolerance")
    atol_states: dict[str, Positive] = Field(
        default_factory=dict,
        description="absolute tolerances of named states, in each state's own unit, in "
        "place of sim.atol: a key is a state's name (proposed.tau_f_3) or its name without "
        "the joint number and node index (proposed.tau_f: every joint; proposed.W_link: "
        "every weight); the longest key covering a state wins; a nested table is a dotted "
        "name (--set sim.atol_states.proposed.tau_f=1e-4); for dopri5, ros34pw2 and "
        "scipy's methods; docs/performance.md",
    )
    max_step: Positive | None = Field(
        None, description="largest step [s]; none = dt_out (ros34pw2: no limit, dense output)"
    )
    substeps: int = Field(10, ge=1, le=100_000, description="rk4 steps per output interval")
    max_abs_state: Positive = Field(
        1e8, description="a state beyond this magnitude counts as divergence"
    )
    jacobian: Literal["auto", "dense", "coloured", "structured"] = Field(
        "auto",
        description="ros34pw2's finite-difference Jacobian: 'dense' (one evaluation per "
        "state), 'coloured' (states whose columns share no row perturbed together, one "
        "evaluation per colour, the pattern read off a dense Jacobian every 8th), "
        "'structured' (coloured, and each joint's RBF weights, which the loop sees only "
        "through the network output W^T psi, perturbed as one column: their columns are "
        "psi_j times one vector), 'auto' (structured where the plain colouring takes at "
        "most half the evaluations, else dense: the paper's single-link runs stay "
        "dense); docs/performance.md",
    )

    @field_validator("atol_states", mode="before")
    @classmethod
    def _dotted(cls, value: Any) -> Any:
        """Nested tables as dotted names: { proposed = { tau_f = 1e-4 } }, and so
        --set sim.atol_states.proposed.tau_f=1e-4 or a sweep over that path, is
        { "proposed.tau_f" = 1e-4 } (one spelling in the resolved spec and run id).
        A name given both ways takes the later value (an override by --set)."""
        if not isinstance(value, dict):
            return value
        flat: dict[Any, Any] = {}

        def walk(prefix: str, table: dict) -> None:
            for key, v in table.items():
                name = f"{prefix}.{key}" if prefix else str(key)
                if isinstance(v, dict):
                    walk(name, v)
                else:
                    flat.pop(name, None)
                    flat[name] = v

        walk("", value)
        return flat

    @model_validator(mode="after")
    def _grid(self) -> Sim:
        if self.dt_out > self.t_end:
            raise ValueError(
                f"dt_out: must not be larger than sim.t_end = {self.t_end} (got {self.dt_out})"
            )
        if self.atol_states and self.method == "rk4":
            raise ValueError(
                "atol_states: method 'rk4' takes fixed steps, it has no error control "
                "(use dopri5, ros34pw2 or a scipy method)"
            )
        if self.jacobian != "auto" and self.method != "ros34pw2":
            raise ValueError(
                f"jacobian: {self.jacobian!r} applies to method 'ros34pw2' only "
                f"(got method {self.method!r})"
            )
        if self.t_end / self.dt_out > 5e7:
            raise ValueError(
                f"dt_out: t_end / dt_out = {self.t_end / self.dt_out:.3g} output points "
                "(max 5e7)"
            )
        return self


class Metrics(_Model):
    """Metric settings."""

    steady_state_from: NonNegative | None = Field(
        None, description="start of the steady-state window [s]; none = t_end / 2"
    )
    error_bound: Positive = Field(
        math.pi,
        description="tracking-error bound [rad]: a run with max |e| beyond it is recorded "
        "with status 'diverged' (file kept, exit 1 from simulate); default pi, half a turn",
    )


# ------------------------------------------------------------ implementation


def _int_only(value: Any) -> Any:
    """Counts are integers: refuse true/false and numbers with a fractional part."""
    if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
        raise ValueError(f"must be an integer (got {value!r})")
    return value


Count = Annotated[int, BeforeValidator(_int_only)]


class Implementation(_Model):
    """How the controller runs on a digital target (absent: the ideal continuous loop).

    At every sample instant t_k = k / rate_hz (k = 0, 1, ...) the positions are
    measured: q_meas = Q(q + n_k), n_k ~ N(0, noise^2) drawn per sample and joint,
    Q rounding to the nearest multiple of delta = 2 pi / counts (half away from
    zero, as Simulink's Quantizer; ``quantisation = "floor"``: truncation towards
    -inf, as an incremental encoder's count, a bias of -delta / 2); the motor encoder
    sits on the motor shaft, so through the gear ratio r its delta on q_r is
    2 pi / (motor_counts r); the controller computes u_k = sat(tau_cmd_k) from the
    measurement; the torque applied from t_k to t_{k+1} (zero-order hold) is
    tau_k = sat(tau_{k-1} + clip(u_{k-d} - tau_{k-1}, +-torque_rate_max / rate_hz)),
    with u_{k-d} = initial_torque for k < d = delay_samples and
    tau_{-1} = initial_torque (Simulink's Unit Delay and discrete Rate Limiter).
    Noise is drawn once, before the run, from numpy.random.default_rng(seed) as
    one array standard_normal((samples, 2, joints)): [k, 0] link, [k, 1] motor.
    """

    rate_hz: Positive | None = Field(
        None, description="controller sample rate [Hz]; required by every other field"
    )
    discretization: Literal["euler", "exact"] = Field(
        "euler",
        description="how the controller's own states (observers, filters, weights) advance "
        "between samples: 'euler' one forward-Euler step of the controller equations at the "
        "sample period (as an embedded target runs it), held constant in between; 'exact' "
        "the controller equations integrated with the plant by the solver, with every "
        "input held over the sample period: the measurement, the reference (at t_k) and the "
        "controller's own torque (the ZOH-exact discretisation, like c2d(..., 'zoh') for a "
        "linear controller)",
    )
    delay_samples: Count = Field(
        0, ge=0, le=10_000, description="the torque computed at sample k is applied from "
        "sample k + delay_samples [samples]"
    )
    link_counts: Count = Field(
        0, ge=0, description="link encoder counts per revolution (0 = no quantisation)"
    )
    motor_counts: Count = Field(
        0, ge=0, description="motor encoder counts per revolution of the motor shaft "
        "(0 = no quantisation)"
    )
    motor_gear_ratio: Positive = Field(
        1.0, description="gear ratio r from the motor shaft to the link-side motor angle "
        "q_r: the motor encoder resolves 2 pi / (motor_counts r) of q_r"
    )
    quantisation: Literal["nearest", "floor"] = Field(
        "nearest", description="'nearest': round to the nearest count (half away from "
        "zero); 'floor': truncate to the count below (an incremental encoder's count)"
    )
    link_noise: NonNegative = Field(0.0, description="link position noise std [rad]")
    motor_noise: NonNegative = Field(0.0, description="motor position noise std [rad]")
    seed: Count = Field(0, ge=0, description="seed of numpy.random.default_rng for the noise")
    torque_rate_max: Positive | None = Field(
        None, description="slew limit on the applied torque [N m/s]; none = no limit"
    )
    initial_torque: Finite = Field(
        0.0, description="torque before the first sample [N m]: the delay line's content "
        "and the rate limiter's initial output"
    )
    velocity: Literal["difference", "sampled"] = Field(
        "difference",
        description="velocities for a controller that reads them (DSC, the proposed 'true' "
        "reading): 'difference' the backward difference of the measured positions, "
        "(q_meas_k - q_meas_{k-1}) rate_hz, 0 at k = 0; 'sampled' the true velocities "
        "sampled at t_k (ideal tachometers)",
    )

    sensor: str | None = Field(
        None, description="the measurement block of the continuous loop, by kind (a "
        "plug-in's, entry-point group fjrun.sensors); none = 'ideal' (a sampled-data loop "
        "has its own)"
    )
    actuator: str | None = Field(
        None, description="the actuator block of the continuous loop, by kind (a plug-in's, "
        "entry-point group fjrun.actuators); none = 'saturation' when plant.tau_max is set, "
        "else 'direct' (a sampled-data loop has its own)"
    )

    @model_validator(mode="after")
    def _blocks(self) -> Implementation:
        from fjrun.blocks import registry

        for name, stage, own in (("sensor", registry.SENSORS, "sampled"),
                                 ("actuator", registry.ACTUATORS, "held")):
            kind = getattr(self, name)
            if kind is None:
                continue
            if self.rate_hz is not None:
                raise ValueError(f"{name}: the sampled-data loop (rate_hz) uses its own "
                                 f"{name}; leave implementation.{name} out")
            valid = [k for k in stage.kinds if k != own]
            if kind not in valid:
                from fjrun.spec_messages import closest

                hint = closest(kind, valid)
                hint = f" (did you mean {hint!r}?)" if hint else ""
                raise ValueError(f"{name}: unknown {name} kind {kind!r}{hint}; valid kinds: "
                                 f"{', '.join(valid)}")
        return self

    @model_validator(mode="after")
    def _needs_rate(self) -> Implementation:
        if self.rate_hz is None:
            for name in type(self).model_fields:
                if name in ("rate_hz", "sensor", "actuator"):
                    continue
                if name in self.model_fields_set:
                    raise ValueError(
                        f"{name}: needs implementation.rate_hz (every implementation effect "
                        "acts on the sampled loop)"
                    )
        return self

    @property
    def sampled(self) -> bool:
        return self.rate_hz is not None


# -------------------------------------------------------------------- sweep


class Distribution(_Model):
    """One random parameter: exactly one of the keys below.

    ``uniform = [a, b]``: U(a, b); ``normal = [mu, sigma]``: N(mu, sigma^2);
    ``relative_uniform = r``: v0 * (1 + U(-r, r)); ``relative_normal = s``:
    v0 * (1 + N(0, s^2)), where v0 is the value the point's resolved spec holds
    at that path (a number, or a per-joint list scaled element-wise).
    """

    uniform: tuple[Finite, Finite] | None = Field(None, description="[low, high]")
    normal: tuple[Finite, NonNegative] | None = Field(None, description="[mean, std]")
    relative_uniform: NonNegative | None = Field(
        None, description="half-width as a fraction of the resolved value (0.2 = +-20 %)"
    )
    relative_normal: NonNegative | None = Field(
        None, description="std as a fraction of the resolved value"
    )

    @model_validator(mode="after")
    def _one(self) -> Distribution:
        given = [k for k in DISTRIBUTIONS if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(
                f"give exactly one of {', '.join(DISTRIBUTIONS)} (got {len(given)})"
            )
        if self.uniform is not None and not self.uniform[0] <= self.uniform[1]:
            raise ValueError(f"uniform: low > high ({self.uniform[0]} > {self.uniform[1]})")
        return self

    @property
    def kind(self) -> str:
        return next(k for k in DISTRIBUTIONS if getattr(self, k) is not None)


DISTRIBUTIONS = ("uniform", "normal", "relative_uniform", "relative_normal")


def _flatten(table: Any, is_leaf, prefix: str = "") -> Any:
    """Nested tables -> dotted paths, so ``plant.actual.m = [...]`` (TOML dotted key,
    a nested table) and ``"plant.actual.m" = [...]`` (quoted key) mean the same."""
    if not isinstance(table, dict):
        return table
    out: dict[str, Any] = {}
    for key, value in table.items():
        path = f"{prefix}{key}"
        if isinstance(value, dict) and value and not is_leaf(value):
            out.update(_flatten(value, is_leaf, path + "."))
        else:
            out[path] = value
    return out


class RandomSweep(_Model):
    """Monte Carlo: ``samples`` draws of every parameter in ``params``, from
    ``numpy.random.default_rng(seed)`` (reproducible, independent of workers)."""

    samples: int = Field(ge=1, le=1_000_000, description="number of random draws")
    seed: int = Field(0, ge=0, description="seed of numpy.random.default_rng")
    params: dict[str, Distribution] = Field(
        min_length=1, description="dotted spec path -> distribution"
    )

    @model_validator(mode="before")
    @classmethod
    def _paths(cls, data: Any) -> Any:
        if isinstance(data, dict) and isinstance(data.get("params"), dict):
            data = {**data, "params": _flatten(
                data["params"], lambda v: any(k in v for k in DISTRIBUTIONS))}
        return data


RANGE_KINDS = ("linspace", "logspace")


def _is_range(value: Any) -> bool:
    return isinstance(value, dict) and len(value) == 1 and next(iter(value)) in RANGE_KINDS


def _tidy(v: float) -> float:
    """12 significant digits: linspace(0.1, 0.3, 3)[1] is 0.2, not 0.20000000000000001."""
    return float(f"{v:.12g}")


def expand_range(value: Any, where: str) -> Any:
    """``{ linspace = [a, b, n] }`` -> n evenly spaced values from a to b (both ends);
    ``{ logspace = [a, b, n] }`` -> n geometrically spaced values from a to b (a, b > 0;
    the end values, as ``numpy.geomspace``, not exponents). Anything else is returned."""
    if not _is_range(value):
        return value
    import numpy as np

    kind, args = next(iter(value.items()))
    if (not isinstance(args, list) or len(args) != 3
            or any(isinstance(a, bool) or not isinstance(a, int | float) for a in args)):
        raise ValueError(f"{where}.{kind}: expected [start, stop, count] numbers (got {args!r})")
    a, b, n = args
    if not (isinstance(n, int) and n >= 1):
        raise ValueError(f"{where}.{kind}: count must be an integer >= 1 (got {n!r})")
    if not (math.isfinite(a) and math.isfinite(b)):
        raise ValueError(f"{where}.{kind}: start and stop must be finite")
    if kind == "logspace":
        if a <= 0 or b <= 0:
            raise ValueError(f"{where}.logspace: start and stop must be > 0 (got {a}, {b})")
        vals = np.geomspace(a, b, n)
    else:
        vals = np.linspace(a, b, n)
    return [_tidy(v) for v in vals]


class Sweep(_Model):
    """A family of experiments: the Cartesian product of ``grid`` (and of the
    ``zip`` group as one more axis), times ``random.samples`` random draws when
    ``random`` is given.

    ``grid`` maps a dotted path (as for ``--set``, list items by index, e.g.
    ``disturbance.link.0.amplitude``) to a list of values, or to a range
    ``{ linspace = [a, b, n] }`` / ``{ logspace = [a, b, n] }`` (n values from a
    to b, both included; logspace spaces them geometrically, a and b > 0 being the
    values themselves, as numpy.geomspace). A value may be a whole table, e.g.
    ``[[sweep.grid.controller]]`` array-of-tables to run several controllers with
    their own settings. ``zip`` maps paths to lists (or ranges) of one common
    length that move together: ``kp = [25, 100]`` with ``kd = [10, 20]`` gives the
    two points (25, 10) and (100, 20), combined with every grid point.
    """

    grid: dict[str, Annotated[list[Any], Field(min_length=1)]] = Field(
        default_factory=dict,
        description="dotted spec path -> list of values, or { linspace | logspace = [a, b, n] }",
    )
    zip: dict[str, Annotated[list[Any], Field(min_length=1)]] = Field(
        default_factory=dict,
        description="dotted spec path -> list of values; every list of one length, moved together",
    )
    random: RandomSweep | None = Field(None, description="random draws (Monte Carlo)")

    @model_validator(mode="before")
    @classmethod
    def _paths(cls, data: Any) -> Any:
        if isinstance(data, dict):
            data = dict(data)
            for key in ("grid", "zip"):
                if isinstance(data.get(key), dict):
                    flat = _flatten(data[key], _is_range)
                    data[key] = {p: expand_range(v, f"sweep.{key}.{p}") for p, v in flat.items()}
        return data

    @model_validator(mode="after")
    def _nonempty(self) -> Sweep:
        if not self.grid and not self.zip and self.random is None:
            raise ValueError("a sweep needs [sweep.grid], [sweep.zip] or [sweep.random]")
        groups = {"grid": set(self.grid), "zip": set(self.zip),
                  "random": set(self.random.params if self.random else {})}
        names = list(groups)
        for i, a in enumerate(names):
            for b in names[i + 1:]:
                both = groups[a] & groups[b]
                if both:
                    raise ValueError(f"path(s) both in {a} and {b}: {', '.join(sorted(both))}")
        lengths = {p: len(v) for p, v in self.zip.items()}
        if len(set(lengths.values())) > 1:
            raise ValueError("zip: lists must have one length (got "
                             + ", ".join(f"{p}: {n}" for p, n in lengths.items()) + ")")
        return self

    @property
    def kind(self) -> str:
        """'random' when there are random draws, else 'grid' (deterministic)."""
        return "random" if self.random is not None else "grid"


# --------------------------------------------------------------- experiment


class Experiment(_Model):
    """One closed-loop experiment."""

    name: str = Field(min_length=1, description="experiment name")
    scenario: str = Field("nominal", description="free label such as 'nominal', 'robust'")
    description: str = Field("", description="free text")
    plant: Plant = Field(default_factory=lambda: registry.PLANTS.module(
        registry.PLANTS.kinds[0]).Spec())
    disturbance: Disturbance = Field(default_factory=Disturbance)
    reference: Reference = Field(default_factory=Reference)
    controller: Controller
    sim: Sim = Field(default_factory=Sim)
    metrics: Metrics = Field(default_factory=Metrics)
    implementation: Implementation | None = Field(
        None, description="sampled-data effects (fjrun.spec.Implementation); absent = the "
        "ideal continuous loop"
    )
    sweep: Sweep | None = Field(
        None, description="sweep tables (see fjrun.sweep); absent for a single run"
    )

    @model_validator(mode="after")
    def _check(self) -> Experiment:
        ss = self.metrics.steady_state_from
        if ss is not None and not ss < self.sim.t_end:
            raise ValueError(
                f"metrics.steady_state_from: must lie in [0, sim.t_end = {self.sim.t_end}) "
                f"(got {ss})"
            )
        _check_sizes(self)
        _check_implementation(self)
        if self.sim.atol_states:
            from fjrun.states import atol_vector, state_names

            atol_vector(self, state_names(self))  # ValueError for a key naming no state
        n = self.plant.n_joints
        for where, terms in (
            ("reference.terms", self.reference.terms),
            ("disturbance.link", self.disturbance.link),
            ("disturbance.motor", self.disturbance.motor),
        ):
            for i, term in enumerate(terms):
                if term.joint is not None and term.joint > n:
                    raise ValueError(f"{where}.{i}.joint: {term.joint} > number of joints {n}")
        return self

    @property
    def steady_state_from(self) -> float:
        ss = self.metrics.steady_state_from
        return self.sim.t_end / 2 if ss is None else ss


# ------------------------------------------------------------------ loading


PACKAGED_PREFIX = "fjrun:"  # extends = "fjrun:paper-robust-dsc.toml": a spec shipped with fjrun


def packaged_spec(name: str):
    """A spec file shipped in the package (fjrun/paper/), as an importlib resource."""
    from importlib import resources

    return resources.files("fjrun.paper") / name


_DEFAULT_KINDS = {"plant": "single-link"}  # a table's kind where it names none


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over`` on top of ``base``: tables merge key by key, anything else replaces; a
    table that names another ``kind`` than the base's replaces it whole (a dsc base's
    gains mean nothing to a pd controller)."""
    out = copy.deepcopy(base)
    for key, value in over.items():
        other_kind = (isinstance(value, dict) and isinstance(out.get(key), dict)
                      and "kind" in value
                      and value["kind"] != out[key].get("kind", _DEFAULT_KINDS.get(key)))
        if isinstance(value, dict) and isinstance(out.get(key), dict) and not other_kind:
            out[key] = _merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def _read_mapping(path: Path, _seen: tuple = ()) -> dict[str, Any]:
    """The raw mapping of a spec file, with ``extends = "base.toml"`` resolved: the
    file's tables merged over the base's (a path relative to the file, or
    ``"fjrun:NAME"`` for a spec shipped with fjrun, e.g. the paper experiments)."""
    data = _read_one(path)
    base = data.pop("extends", None)
    if base is None:
        return data
    if not isinstance(base, str) or not base:
        raise SpecError(f"{path}: extends: must be a file name (got {base!r})")
    if base.startswith(PACKAGED_PREFIX):
        res = packaged_spec(base[len(PACKAGED_PREFIX):])
        if not res.is_file():
            raise SpecError(f"{path}: extends: {base!r} is not a spec shipped with fjrun")
        from importlib import resources

        with resources.as_file(res) as real:
            base_path = Path(real)
            if base_path in _seen:
                raise SpecError(f"{path}: extends: cycle through {base_path}")
            base_data = _read_mapping(base_path, _seen + (path,))
    else:
        base_path = (path.parent / base)
        if base_path.resolve() in [Path(p).resolve() for p in _seen + (path,)]:
            raise SpecError(f"{path}: extends: cycle through {base_path}")
        base_data = _read_mapping(base_path, _seen + (path,))
    return _merge(base_data, data)


def _read_one(path: Path) -> dict[str, Any]:
    if not path.exists():
        raise SpecError(f"{path}: spec file not found")
    if path.is_dir():
        raise SpecError(f"{path}: is a directory, not a spec file")
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise SpecError(f"{path}: cannot read spec file ({exc.strerror})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise SpecError(f"{path}: spec file is not UTF-8 text") from None
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise SpecError(f"{path}: malformed JSON: {exc}") from None
    else:
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise SpecError(f"{path}: malformed TOML: {exc}") from None
    if not isinstance(data, dict):
        raise SpecError(f"{path}: top level must be a table")
    return data


def _parse_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text  # a bare word, e.g. --set controller.kind=dsc


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Apply ``dotted.path=value`` overrides (value read as a TOML literal) to a copy."""
    out = copy.deepcopy(data)
    for item in overrides:
        if "=" not in item:
            raise SpecError(f"--set {item!r}: expected dotted.path=value")
        path, _, text = item.partition("=")
        path = path.strip()
        keys = path.split(".")
        if not all(keys):
            raise SpecError(f"--set {item!r}: empty key in path {path!r}")
        odd = next((k for k in keys if not k.isprintable()), None)
        if odd is not None:  # a newline or other control character: no such field
            raise SpecError(f"--set {item!r}: key {odd!r} holds a control character")
        value = _parse_value(text.strip())
        node: Any = out
        for depth, key in enumerate(keys[:-1]):
            where = ".".join(keys[: depth + 1])
            if isinstance(node, list):
                node = node[_index(node, key, where)]
                if not isinstance(node, dict | list):
                    raise SpecError(f"--set {path}: {where} is a value, not a table")
                continue
            nxt = node.get(key)
            if nxt is None:
                if keys[depth + 1].isdigit():
                    raise SpecError(
                        f"--set {path}: {where} is not set in the spec, so it has no item "
                        f"{keys[depth + 1]} (set the whole list instead)"
                    )
                nxt = node[key] = {}
            elif not isinstance(nxt, dict | list):
                raise SpecError(f"--set {path}: {where} is a value, not a table")
            node = nxt
        last = keys[-1]
        if isinstance(node, list):
            idx = _index(node, last, path)
            node[idx] = value
        else:
            node[last] = value
    return out


def _index(node: list, key: str, where: str) -> int:
    try:
        idx = int(key)
    except ValueError:
        raise SpecError(f"--set {where}: {key!r} is not a list index") from None
    if not 0 <= idx < len(node):
        raise SpecError(f"--set {where}: index {idx} out of range (length {len(node)})")
    return idx


def _kind_of(data: dict[str, Any], table: str, default: str | None = None) -> Any:
    node = data.get(table)
    return node.get("kind", default) if isinstance(node, dict) else default


def _retag(name: str, old: Any, new: str) -> str:
    """``name`` with the kind ``old`` replaced by ``new`` where it is one of the name's
    '-'-separated words (the last such place), else with ``-new`` appended."""
    if isinstance(old, str) and old:
        at = name.rfind(old)
        while at >= 0:
            end = at + len(old)
            if (at == 0 or name[at - 1] == "-") and (end == len(name) or name[end] == "-"):
                return name[:at] + new + name[end:]
            at = name.rfind(old, 0, at)
    return f"{name}-{new}"


def name_after_overrides(before: dict[str, Any], after: dict[str, Any]) -> dict[str, Any]:
    """``after`` (a raw mapping with --set overrides applied to ``before``), renamed when
    the overrides changed the controller kind or the plant kind, so that the run's name
    says what it runs: paper-robust-dsc with controller={kind="pd"} is paper-robust-pd.
    A name set by the overrides themselves is kept; so is the name when only values
    change (those runs are told apart by their overrides, shown with them)."""
    name = after.get("name")
    if not isinstance(name, str) or name != before.get("name"):
        return after
    new_name = name
    for table, default in (("controller", None), ("plant", "single-link")):
        old, new = _kind_of(before, table, default), _kind_of(after, table, default)
        if isinstance(new, str) and new and new != old:
            new_name = _retag(new_name, old, new)
    if new_name == name:
        return after
    return {**after, "name": new_name}


def spec_from_dict(data: dict[str, Any], overrides: list[str] | None = None) -> Experiment:
    """Validate a raw mapping (after overrides) into an :class:`Experiment`. Overrides that
    change the controller or plant kind rename the run (:func:`name_after_overrides`)."""
    if overrides:
        data = name_after_overrides(data, apply_overrides(data, overrides))
    try:
        return Experiment.model_validate(data)
    except ValidationError as exc:
        raise SpecError(format_validation_error(exc, Experiment)) from None


def load_spec(path: str | Path, overrides: list[str] | None = None) -> Experiment:
    """Read a TOML or JSON spec, apply ``--set`` style overrides, validate.

    Raises :class:`fjrun.errors.SpecError` with a one-line message naming the
    field and the problem.
    """
    path = Path(path)
    return with_path_prefix(path, lambda: spec_from_dict(_read_mapping(path), overrides))


def with_path_prefix(path: Path, fn):
    """``fn()``, with the spec file's path put in front of any SpecError message."""
    try:
        return fn()
    except SpecError as exc:
        if str(exc).startswith(str(path)):
            raise
        raise SpecError(f"{path}: {exc}") from None


def resolved_dict(spec: Experiment) -> dict[str, Any]:
    """The spec with every default filled in, as plain JSON types."""
    return spec.model_dump(mode="json")


# fields added after run ids were first published, with their defaults: a field at
# its default is left out of the hashed spec, so every run id of a spec that does
# not use them is unchanged; any other value is hashed as usual
_HASH_OMIT_AT_DEFAULT = (
    ((), "implementation", None),
    (("implementation",), "sensor", None),
    (("implementation",), "actuator", None),
    (("reference",), "smooth_start", 0.0),
    (("metrics",), "error_bound", math.pi),
    (("plant",), "B", 0.0),
    (("plant",), "fc", 0.0),
    (("plant",), "v_eps", 0.01),
    (("plant", "actual"), "B", None),
    (("plant", "actual"), "fc", None),
    # planar arms: 0 (no link damping, as before); a URDF arm's None (the URDF's
    # damping, which its runs now include) is hashed, so those ids change
    (("plant",), "B_link", 0.0),
    (("plant", "actual"), "B_link", None),
    (("controller",), "adaptation_gains", "paper"),
    (("controller",), "target_margin", 4.0),
    (("sim",), "jacobian", "auto"),
    (("sim",), "atol_states", {}),
    (("implementation",), "motor_gear_ratio", 1.0),
    (("implementation",), "quantisation", "nearest"),
)


def _hashed_dict(spec: Experiment) -> dict[str, Any]:
    """The resolved spec as hashed by run_id (see _HASH_OMIT_AT_DEFAULT)."""
    d = resolved_dict(spec)
    for where, key, default in _HASH_OMIT_AT_DEFAULT:
        node: Any = d
        for part in where:
            node = node.get(part) if isinstance(node, dict) else None
        if isinstance(node, dict) and key in node and node[key] == default:
            del node[key]
    return d


def run_id(spec: Experiment) -> str:
    """Content hash of the resolved spec and of the code it runs (16 hex digits): fjrun's
    version and, for every plug-in block it uses, the plug-in's distribution, version
    and a digest of its module's source (an edited plug-in is a new run). Fields added
    later are not hashed at their defaults (_HASH_OMIT_AT_DEFAULT)."""
    hashed = _hashed_dict(spec)
    body = {"spec": hashed, "fjrun": __version__}
    code = registry.identity(hashed)
    if code:  # built-in blocks only: the payload (and the id) of before
        body["code"] = code
    payload = json.dumps(
        body,
        sort_keys=True,
        separators=(",", ":"),
        allow_nan=False,
    )
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


def _check_sizes(spec: Experiment) -> None:
    """Per-joint lists of the right length and blocks of a sane size, so that every
    spec that validates also builds (raises ValueError naming the field)."""
    n = spec.plant.n_joints
    plant = spec.plant
    fields = list(plant.per_joint_fields())
    fields += [(f"plant.initial.{f}", getattr(plant.initial, f))
               for f in ("q_link", "dq_link", "q_motor", "dq_motor")]
    check_lengths(fields, n)
    check = getattr(registry.CONTROLLERS.module(spec.controller.kind), "check", None)
    if check is not None:
        check(spec.controller, n)


SAMPLED_METHODS = _solvers.SAMPLED_METHODS
MAX_SAMPLES = 50_000_000


def _check_implementation(spec: Experiment) -> None:
    """Settings that validate on their own but not together (ValueError naming the field)."""
    imp = spec.implementation
    if imp is None or not imp.sampled:
        return
    if spec.sim.method not in SAMPLED_METHODS:
        raise ValueError(
            f"sim.method: {spec.sim.method!r} does not run a sampled-data loop "
            f"([implementation] rate_hz); use one of {', '.join(SAMPLED_METHODS)}"
        )
    if spec.sim.t_end * imp.rate_hz > MAX_SAMPLES:
        raise ValueError(
            f"implementation.rate_hz: t_end * rate_hz = {spec.sim.t_end * imp.rate_hz:.3g} "
            f"samples (max {MAX_SAMPLES:g})"
        )
    if isinstance(spec.controller, OpenLoop):
        raise ValueError(
            "implementation: the open-loop controller has no sampled form (it reads no "
            "measurement); remove [implementation]"
        )
