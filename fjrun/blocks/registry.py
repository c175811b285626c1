"""The block registry: kind name -> module, per stage. Everything about a kind
(its spec model in the spec unions, its hooks in the compiled loop, its label in
tables ("reading"), its figure style) derives from here.

Adding a built-in block: write its module (docs/extending.md) and add one line
below. Kind codes are the positions in these tables (for labels and the
catalog only: the compiled loop reaches a block through its hook addresses,
fjrun.blocks.abi): append, never reorder.

Kinds from other installed packages (entry-point groups ``fjrun.plants``,
``fjrun.sensors``, ``fjrun.controllers``, ``fjrun.actuators``) are appended to
their stage the first time its kinds are asked for, not when this module is
imported (fjrun.blocks.plugins checks each against the stage's contract, a
``typing.Protocol``), so importing any block module first can never drop one.
"""

from __future__ import annotations

import importlib
from types import ModuleType

__all__ = ["PLANTS", "SENSORS", "CONTROLLERS", "ACTUATORS", "STAGES", "Stage", "reading_of",
           "style_of", "controller_hook", "figure_order", "identity"]


class Stage:
    """The kinds of one stage of the loop, in code order (built-ins, then plug-ins)."""

    def __init__(self, name: str, kinds: dict[str, str], *, discover: bool = True):
        self.name = name
        self._paths = dict(kinds)
        self._mods: dict[str, ModuleType] = {}
        self._plugins: dict[str, object] = {}  # kind -> its entry point's distribution
        self._discovered = not discover
        self._discovering = False

    def _discover(self) -> None:
        if self._discovered or self._discovering:
            return
        self._discovering = True
        try:
            from fjrun.blocks import plugins

            plugins.discover(self)
        finally:
            self._discovering = False
            self._discovered = True

    def add(self, kind: str, module_path: str, dist=None) -> None:
        if kind in self._paths:
            raise ValueError(f"{self.name} kind {kind!r} is registered already")
        self._paths[kind] = module_path
        if dist is not None:
            self._plugins[kind] = dist

    @property
    def kinds(self) -> tuple[str, ...]:
        self._discover()
        return tuple(self._paths)

    @property
    def builtin_kinds(self) -> tuple[str, ...]:
        return tuple(k for k in self._paths if k not in self._plugins)

    def path(self, kind: str) -> str:
        self._discover()
        return self._paths[kind]

    def is_plugin(self, kind: str) -> bool:
        self._discover()
        return kind in self._plugins

    def module(self, kind: str) -> ModuleType:
        mod = self._mods.get(kind)
        if mod is None:
            mod = self._mods[kind] = importlib.import_module(self.path(kind))
        return mod

    def code(self, kind: str) -> int:
        return self.kinds.index(kind)

    def modules(self) -> list[tuple[int, str, ModuleType]]:
        return [(i, k, self.module(k)) for i, k in enumerate(self.kinds)]

    def specs(self) -> list:
        return [getattr(self.module(k), "Spec", None) for k in self.kinds]

    def identity(self, kind: str) -> str:
        """What a run's id records of the code of this kind: '' for a built-in (fjrun's
        version covers it), else the plug-in's distribution, its version and a digest
        of its module's source."""
        if not self.is_plugin(kind):
            return ""
        from fjrun.blocks.abi import source_digest

        dist = self._plugins[kind]
        name = getattr(dist, "name", None) or "?"
        version = getattr(dist, "version", None) or "?"
        return f"{name}=={version}#{source_digest(self.module(kind))}"


PLANTS = Stage("plant", {
    "single-link": "fjrun.blocks.plants.single_link",
    "planar": "fjrun.blocks.plants.planar",
    "urdf": "fjrun.blocks.plants.urdf",
})

SENSORS = Stage("sensor", {
    "ideal": "fjrun.blocks.sensors.ideal",
    "sampled": "fjrun.blocks.sensors.sampled",
})

CONTROLLERS = Stage("controller", {
    "dsc": "fjrun.blocks.controllers.dsc",
    "proposed": "fjrun.blocks.controllers.proposed",
    "open-loop": "fjrun.blocks.controllers.open_loop",
    "pd": "fjrun.blocks.controllers.pd",
    "backstepping": "fjrun.blocks.controllers.backstepping",
    "cf-backstepping": "fjrun.blocks.controllers.cf_backstepping",
    "singular-perturbation": "fjrun.blocks.controllers.singular_perturbation",
})

ACTUATORS = Stage("actuator", {
    "direct": "fjrun.blocks.actuators.direct",
    "saturation": "fjrun.blocks.actuators.saturation",
    "held": "fjrun.blocks.actuators.held",
})

STAGES = (PLANTS, SENSORS, CONTROLLERS, ACTUATORS)
BY_NAME = {s.name: s for s in STAGES}


def reading_of(spec_dict: dict) -> str:
    """The catalog's "reading" label of a resolved spec (what the controller measures)."""
    kind = spec_dict.get("controller", {}).get("kind")
    if kind not in CONTROLLERS.kinds:
        return "unknown"
    return CONTROLLERS.module(kind).reading(spec_dict.get("controller", {}))


def style_of(kind: str) -> dict | None:
    """The figure style (color, ls, label) of a controller kind, if it states one."""
    if kind not in CONTROLLERS.kinds:
        return None
    return getattr(CONTROLLERS.module(kind), "STYLE", None)


def controller_hook(kind: str, name: str, default=None):
    """The optional attribute ``name`` of a controller kind's module, ``default`` where
    the module has none or the kind is unknown (a stored run of a plug-in no longer
    installed). Generic modules read kind-specific behaviour only through this (the
    hooks are listed in docs/extending.md): FIGURE_ORDER, FIGURES, TUNED_GAINS,
    MEASURES, run_metrics, metric_names, measures_text, legend_label, initial_report."""
    if kind not in CONTROLLERS.kinds:
        return default
    return getattr(CONTROLLERS.module(kind), name, default)


def figure_order(kind: str) -> int:
    """Rank of a controller kind in figures and legends: its module's FIGURE_ORDER (the
    paper's two first), 2 for the others (sorted by name after that)."""
    return controller_hook(kind, "FIGURE_ORDER", 2)


def identity(spec_dict: dict) -> dict[str, str]:
    """The plug-in code a resolved spec runs ({stage.kind: distribution==version#digest});
    empty when it uses built-in blocks only."""
    out = {}
    for stage, kind in ((PLANTS, spec_dict.get("plant", {}).get("kind", "single-link")),
                        (CONTROLLERS, spec_dict.get("controller", {}).get("kind")),
                        (SENSORS, (spec_dict.get("implementation") or {}).get("sensor")),
                        (ACTUATORS, (spec_dict.get("implementation") or {}).get("actuator"))):
        if kind and kind in stage.kinds and stage.is_plugin(kind):
            out[f"{stage.name}.{kind}"] = stage.identity(kind)
    return out
