"""The block registry: kind name -> module, per stage. Everything about a kind
(its spec model in the spec unions, its kind code in the compiled loop, its
label in tables ("reading"), its figure style) derives from here.

Adding a block: write its module (docs/extending.md) and add one line below.
Kind codes are the positions in these tables: append, never reorder, so that a
code is stable for the built-ins.

Controllers from other packages (entry-point group ``fjrun.controllers``) are
appended to CONTROLLERS when this module is imported (fjrun.blocks.plugins
checks each first); the compiled dispatch over controllers is generated from
this table (fjrun.blocks.codegen), so a plug-in needs no edit of fjrun itself.
"""

from __future__ import annotations

import importlib
from types import ModuleType

__all__ = ["PLANTS", "SENSORS", "CONTROLLERS", "ACTUATORS", "Stage"]


class Stage:
    """The kinds of one stage of the loop, in code order."""

    def __init__(self, name: str, kinds: dict[str, str]):
        self.name = name
        self._paths = dict(kinds)
        self._mods: dict[str, ModuleType] = {}

    def add(self, kind: str, module_path: str) -> None:
        if kind in self._paths:
            raise ValueError(f"{self.name} kind {kind!r} is registered already")
        self._paths[kind] = module_path

    @property
    def kinds(self) -> tuple[str, ...]:
        return tuple(self._paths)

    def path(self, kind: str) -> str:
        return self._paths[kind]

    def module(self, kind: str) -> ModuleType:
        mod = self._mods.get(kind)
        if mod is None:
            mod = self._mods[kind] = importlib.import_module(self._paths[kind])
        return mod

    def code(self, kind: str) -> int:
        return self.kinds.index(kind)

    def modules(self) -> list[tuple[int, str, ModuleType]]:
        return [(i, k, self.module(k)) for i, k in enumerate(self.kinds)]

    def specs(self) -> list:
        return [self.module(k).Spec for k in self.kinds]


PLANTS = Stage("plant", {
    "single-link": "fjrun.blocks.plants.single_link",
})

SENSORS = Stage("sensor", {
    "ideal": "fjrun.blocks.sensors.ideal",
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

from fjrun.blocks import plugins as _plugins  # noqa: E402

_plugins.discover(CONTROLLERS)  # controller kinds of other installed packages (appended)

ACTUATORS = Stage("actuator", {
    "direct": "fjrun.blocks.actuators.direct",
    "saturation": "fjrun.blocks.actuators.saturation",
})

STAGES = (PLANTS, SENSORS, CONTROLLERS, ACTUATORS)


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


def source_files() -> list[str]:
    """Files of every registered block module (they key the compile caches)."""
    return [CONTROLLERS.module(k).__file__ for k in CONTROLLERS.kinds] + [
        s.module(k).__file__ for s in (PLANTS, SENSORS, ACTUATORS) for k in s.kinds]
