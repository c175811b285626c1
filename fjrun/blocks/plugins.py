"""Controller kinds from other installed packages (entry-point group ``fjrun.controllers``).

A package declares, in its pyproject.toml::

    [project.entry-points."fjrun.controllers"]
    my-pd = "my_package.my_pd"      # kind name = module path

The module follows the controller-block contract of docs/extending.md (Spec
with ``kind: Literal["my-pd"]``, pack, reading, output and update marked with
``fjrun._jit.jit``; LABEL, SHORT_LABEL, STYLE, MEASURES_VELOCITY and the
optional hooks as for a built-in; KIND, where given, must be the kind). Discovery
runs once, when the registry is imported; each plug-in is checked and then
appended to the controller stage, so its spec model joins the spec union
(validated like a built-in: unknown keys refused, suggestions), its kernels are
compiled into the loop's generated dispatch, and it goes through simulate,
sweep, compare, report and the figures like a built-in.

A plug-in that fails to import or breaks the contract is skipped with a
one-line warning (fjrun keeps working); asking for its kind then says why.
``FJRUN_NO_PLUGINS=1`` switches discovery off.
"""

from __future__ import annotations

import importlib
import os
import re
import warnings
from types import ModuleType
from typing import Any

__all__ = ["GROUP", "discover", "check_module", "REJECTED"]

GROUP = "fjrun.controllers"
REQUIRED = ("Spec", "pack", "reading", "output", "update")  # docs/extending.md's contract
KIND_RE = re.compile(r"^[a-z][a-z0-9]*(-[a-z0-9]+)*$")

# kind -> why its plug-in was skipped (for the error of a spec that asks for it)
REJECTED: dict[str, str] = {}


class PluginError(Exception):
    """A plug-in module breaks the controller-block contract."""


def check_module(kind: str, mod: ModuleType) -> None:
    """Raise PluginError naming the first broken part of the contract."""
    missing = [a for a in REQUIRED if not hasattr(mod, a)]
    if missing:
        raise PluginError(f"missing {', '.join(missing)}")
    if getattr(mod, "KIND", kind) != kind:
        raise PluginError(f"module KIND is {mod.KIND!r}, the entry point names {kind!r}")
    field = getattr(mod.Spec, "model_fields", {}).get("kind")
    if field is None:
        raise PluginError("Spec has no 'kind' field")
    args = getattr(field.annotation, "__args__", ())
    if tuple(args) != (kind,):
        raise PluginError(f"Spec.kind must be Literal[{kind!r}]")
    if mod.Spec.model_config.get("extra") != "forbid":
        raise PluginError("Spec must refuse unknown keys (derive it from fjrun.blocks.types.Model)")
    for fn in ("output", "update"):
        f = getattr(mod, fn)
        if not (getattr(f, "_fjrun_kernel", False) or hasattr(f, "py_func")):
            raise PluginError(f"{fn} is not marked with fjrun._jit.jit")


def _entry_points() -> list[Any]:
    from importlib.metadata import entry_points

    return sorted(entry_points(group=GROUP), key=lambda ep: ep.name)


def discover(stage) -> list[str]:
    """Append every valid plug-in controller to ``stage``; returns the kinds added."""
    if os.environ.get("FJRUN_NO_PLUGINS") == "1":
        return []
    from fjrun import _jit

    added = []
    for ep in _entry_points():
        kind, path = ep.name, ep.value.strip()
        try:
            if not KIND_RE.match(kind):
                raise PluginError("kind names are lower-case words joined by '-'")
            if kind in stage.kinds:
                raise PluginError(f"kind {kind!r} exists already")
            if ":" in path:
                raise PluginError(f"the entry point must name a module, not {path!r}")
            mod = importlib.import_module(path)
            check_module(kind, mod)
        except Exception as exc:  # noqa: BLE001 - any failure of foreign code: skip it
            dist = getattr(getattr(ep, "dist", None), "name", "?")
            why = f"plug-in controller {kind!r} ({path}, package {dist}) skipped: {exc}"
            REJECTED[kind] = why
            warnings.warn(why, stacklevel=2)
            continue
        stage.add(kind, path)
        _jit.register_module(path)
        added.append(kind)
    return added
