"""Blocks from other installed packages: one entry-point group per stage.

A package declares, in its pyproject.toml::

    [project.entry-points."fjrun.controllers"]
    my-pd = "my_package.my_pd"      # kind name = module path

(``fjrun.plants``, ``fjrun.sensors`` and ``fjrun.actuators`` alike). The module
follows its stage's block contract (docs/extending.md), written below as a
``typing.Protocol`` per stage: the names it must define, the compiled hooks
marked with ``fjrun._jit.jit``. KIND, where given, must be the kind.

Discovery runs the first time a stage's kinds are asked for
(fjrun.blocks.registry.Stage), never when a module is imported. Each plug-in
is checked and then appended to its stage: its spec model joins the spec union
(validated like a built-in: unknown keys refused, suggestions), its hooks are
compiled on their own and reached through their addresses (fjrun.blocks.abi),
and it goes through simulate, sweep, compare, report and the figures like a
built-in. A run's id records the plug-in's distribution, version and a digest
of its source, so an edited plug-in is a new run.

A plug-in that fails to import or breaks the contract is skipped with a
one-line warning naming what is wrong (fjrun keeps working); asking for its
kind then says why. ``FJRUN_NO_PLUGINS=1`` switches discovery off.
"""

from __future__ import annotations

import importlib
import os
import re
import warnings
from types import ModuleType
from typing import Any, ClassVar, Protocol

__all__ = ["GROUPS", "GROUP", "discover", "check_module", "REJECTED", "PluginError",
           "ControllerBlock", "PlantBlock", "SensorBlock", "ActuatorBlock", "CONTRACTS"]

GROUPS = {"plant": "fjrun.plants", "sensor": "fjrun.sensors", "controller": "fjrun.controllers",
          "actuator": "fjrun.actuators"}
GROUP = GROUPS["controller"]
KIND_RE = re.compile(r"^[a-z][a-z0-9]*(-[a-z0-9]+)*$")

# kind -> why its plug-in was skipped (for the error of a spec that asks for it)
REJECTED: dict[str, str] = {}


class PluginError(Exception):
    """A plug-in module breaks its stage's block contract."""


class ControllerBlock(Protocol):
    """A controller kind's module (docs/extending.md, "A controller module").

    Optional names (``KIND``, ``INTS``, ``MEASURES``, ``MEASURES_VELOCITY``, ``LABEL``,
    ``STYLE``, ``check``, ``FILTER_CHAIN``, ``init_state``, ``extra_columns``, ...) are
    listed there; the names below are the contract a plug-in is checked against.
    The generic modules read a kind's own behaviour only through optional hooks
    (``fjrun.blocks.registry.controller_hook``): ``FIGURE_ORDER`` (rank in figures),
    ``FIGURES`` (figures of its own signals), ``TUNED_GAINS`` (``compare --tune``),
    ``run_metrics(table)`` and ``metric_names(n)`` (metrics of its own columns),
    ``measures_text(ctrl)`` (the tables' "measures" cell), ``legend_label(reading)``
    and ``initial_report(spec)`` (``fjrun validate``).

    Attributes:
        Spec: the ``[controller]`` table's pydantic model, derived from
            ``fjrun.blocks.types.Model`` (unknown keys refused), with
            ``kind: Literal["<kind>"]``.
        STATES: base names of the block's states (per joint: ``base_1 .. base_n``);
            default none.
        SIGNALS: base names of the block's signals, each a column of the run file;
            default none.
    """

    Spec: ClassVar[type]  # pydantic model, kind: Literal[<kind>], unknown keys refused
    STATES: ClassVar[tuple[str, ...]]
    SIGNALS: ClassVar[tuple[str, ...]]

    def pack(self, spec, n: int, x0_plant) -> Any:
        """The block's ``fjrun.blocks.types.Packed`` for ``n`` joints: parameters (a flat
        float array), extra ints, initial states, state and signal names, scratch size."""
        ...

    def reading(self, ctrl: dict) -> str:
        """The catalog's ``reading`` label of a ``[controller]`` table (``"full-state"``,
        ``"surrogate"``, ``"motor-side"``, ...)."""
        ...

    def output(self, t, x, dx, y, w, it, fp, b) -> None:
        """Compiled (``@jit``): write the commanded torque at ``y[Y_TAUCMD * n:]`` and
        the block's signals; ``b`` is the index of the block's row in ``it``."""
        ...

    def update(self, t, x, dx, y, w, it, fp, b) -> None:
        """Compiled (``@jit``): write the rates of the block's states into ``dx``; may
        read the applied torque at ``y[Y_TAU * n:]``."""
        ...


class PlantBlock(Protocol):
    """A plant kind's module: the rigid-link model of the arm (the elastic joints and
    the motors are common to all kinds, fjrun.blocks.plants.dispatch).

    Attributes:
        Spec: the ``[plant]`` table's pydantic model (with ``n_joints``, ``initial``,
            ``actual``, ``tau_max``, ``per_joint_fields()``).
    """

    Spec: ClassVar[type]

    def pack(self, spec, n: int, actual: bool) -> Any:
        """One parameter set as a flat float array: the common rows K, J, B, fc, v_eps
        (n each), then the kind's own; ``actual`` picks the true plant's values."""
        ...

    def work_size(self, n: int) -> int:
        """Floats of scratch the model functions need for ``n`` joints (plain Python)."""
        ...

    def mass_matrix(self, fp, po, q, oq, n, M, oM, w, ow) -> None:
        """Compiled: ``M[oM:] = D(q)``, row-major n x n, for the parameter set at
        ``fp[po:]`` and ``q[oq:]``; ``w[ow:]`` is the kind's scratch."""
        ...

    def coriolis(self, fp, po, q, oq, v, ov, n, out, o, w, ow) -> None:
        """Compiled: ``out[o:] = C(q, v) v``."""
        ...

    def gravity(self, fp, po, q, oq, n, out, o, w, ow) -> None:
        """Compiled: ``out[o:] = G(q)``."""
        ...

    def mass_and_bias(self, fp, po, q, oq, v, ov, n, M, oM, C, oc, G, og, w, ow) -> None:
        """Compiled: D(q) at ``M[oM:]``, and C(q, v) v and G(q) at ``C[oc:]`` and
        ``G[og:]`` in one call (the hot path). Callers use only the sum C + G, so a kind
        may return the sum in C and 0 in G."""
        ...


class SensorBlock(Protocol):
    """A measurement kind's module: writes the measurement into w[it[IT_WMEAS]:]."""

    def pack(self, spec, n: int, velocities: bool) -> Any:
        """The block's ``Packed``; ``velocities``: whether the controller is handed the
        velocities (NaN otherwise)."""
        ...

    def measure(self, t, x, y, w, it, fp, b) -> None:
        """Compiled: write ``q_link, dq_link, q_motor, dq_motor`` (n each) at
        ``w[it[IT_WMEAS]:]``."""
        ...


class ActuatorBlock(Protocol):
    """An actuator kind's module: y[tau] from y[tau_cmd]."""

    def pack(self, spec, n: int) -> Any:
        """The block's ``Packed``."""
        ...

    def apply(self, t, x, y, w, it, fp, b) -> None:
        """Compiled: write the applied torque ``y[Y_TAU * n:]`` from the commanded
        ``y[Y_TAUCMD * n:]``."""
        ...


CONTRACTS: dict[str, type] = {"controller": ControllerBlock, "plant": PlantBlock,
                              "sensor": SensorBlock, "actuator": ActuatorBlock}
COMPILED = {"controller": ("output", "update"), "sensor": ("measure",), "actuator": ("apply",),
            "plant": ("mass_matrix", "coriolis", "gravity", "mass_and_bias")}


def _members(proto: type) -> tuple[str, ...]:
    names = [n for n in getattr(proto, "__annotations__", {})]
    names += [n for n, v in vars(proto).items() if callable(v) and not n.startswith("_")]
    return tuple(dict.fromkeys(names))


# the controller contract's required names, in the order the docs list them
REQUIRED = ("Spec", "pack", "reading", "output", "update")
_OPTIONAL = {"STATES", "SIGNALS"}  # defaults: none


def check_module(kind: str, mod: ModuleType, stage: str = "controller") -> None:
    """Raise PluginError naming the first broken part of ``stage``'s contract."""
    names = _members(CONTRACTS[stage])
    missing = [a for a in names if a not in _OPTIONAL and not hasattr(mod, a)]
    if missing:
        raise PluginError(f"missing {', '.join(missing)} (the {stage} block contract, "
                          "docs/extending.md)")
    if getattr(mod, "KIND", kind) != kind:
        raise PluginError(f"module KIND is {mod.KIND!r}, the entry point names {kind!r}")
    if "Spec" in names:
        field = getattr(mod.Spec, "model_fields", {}).get("kind")
        if field is None:
            raise PluginError("Spec has no 'kind' field")
        args = getattr(field.annotation, "__args__", ())
        if tuple(args) != (kind,):
            raise PluginError(f"Spec.kind must be Literal[{kind!r}]")
        if mod.Spec.model_config.get("extra") != "forbid":
            raise PluginError("Spec must refuse unknown keys (derive it from "
                              "fjrun.blocks.types.Model)")
    for fn in COMPILED[stage]:
        f = getattr(mod, fn)
        if not (getattr(f, "_fjrun_kernel", False) or hasattr(f, "py_func")):
            raise PluginError(f"{fn} is not marked with fjrun._jit.jit")


_scanned: list[Any] = []  # every installed entry point, read once per process


def _entry_points(group: str = GROUP) -> list[Any]:
    """The entry points of ``group``, by name (one scan of the installed distributions
    serves every stage's group: each scan reads every distribution's metadata)."""
    from importlib.metadata import entry_points

    if not _scanned:
        _scanned.append(entry_points())
    return sorted(_scanned[0].select(group=group), key=lambda ep: ep.name)


def discover(stage) -> list[str]:
    """Append every valid plug-in of ``stage``'s group to it; returns the kinds added."""
    stage._discovered = True
    if os.environ.get("FJRUN_NO_PLUGINS") == "1":
        return []
    from fjrun import _jit

    group = GROUPS.get(stage.name, GROUP)
    try:
        eps = _entry_points(group)
    except TypeError:  # a test's stand-in without the group argument
        eps = _entry_points()
    added = []
    for ep in eps:
        kind, path = ep.name, ep.value.strip()
        dist = getattr(ep, "dist", None)
        try:
            if not KIND_RE.match(kind):
                raise PluginError("kind names are lower-case words joined by '-'")
            if kind in stage._paths:
                raise PluginError(f"kind {kind!r} exists already")
            if ":" in path:
                raise PluginError(f"the entry point must name a module, not {path!r}")
            mod = importlib.import_module(path)
            check_module(kind, mod, stage.name)
        except Exception as exc:  # noqa: BLE001 - any failure of foreign code: skip it
            name = getattr(dist, "name", "?")
            why = f"plug-in {stage.name} {kind!r} ({path}, package {name}) skipped: {exc}"
            REJECTED[kind] = why
            warnings.warn(why, stacklevel=2)
            continue
        stage.add(kind, path, dist if dist is not None else _NoDist(path))
        _jit.register_module(path)
        added.append(kind)
    return added


class _NoDist:
    """The distribution of an entry point that names none (tests)."""

    def __init__(self, path: str):
        self.name = path
        self.version = "?"
