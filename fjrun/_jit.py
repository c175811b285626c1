"""The one place fjrun's kernels are compiled.

Kernels are plain functions over flat arrays, marked with :func:`jit`. Marking
does not import numba: block modules (which also hold the pydantic spec models)
stay cheap to import, so reading specs or stored runs never loads numba.

:func:`activate` compiles: every marked function found in the globals of a
loaded ``fjrun`` module (or of a module registered with :func:`register_module`,
e.g. a plug-in block) is replaced there by its numba dispatcher
(``cache=True``: the compile cost is paid once per machine). Because numba
resolves a kernel's callees from its module globals when it first compiles, a
kernel calls the compiled version of every other kernel. The compiled loop
(:mod:`fjrun.blocks.loop`) and the integrators call :func:`activate` when they
are imported. ``FJRUN_NO_JIT=1`` skips it: everything runs as plain Python
(for debugging; the differential test compares both).
"""

from __future__ import annotations

import os
import sys

__all__ = ["jit", "activate", "register_module", "compiled"]

_MARK = "_fjrun_kernel"
_dispatchers: dict[int, object] = {}
_extra_modules: list[str] = []


def jit(fn):
    """Mark ``fn`` as a kernel (compiled by :func:`activate`); returns ``fn`` itself."""
    setattr(fn, _MARK, True)
    return fn


def no_jit() -> bool:
    return os.environ.get("FJRUN_NO_JIT") == "1"


def register_module(name: str) -> None:
    """Have :func:`activate` also compile the kernels of module ``name`` (a plug-in)."""
    if name not in _extra_modules:
        _extra_modules.append(name)


def compiled(fn):
    """The dispatcher of a marked function (``fn`` itself without numba or before
    :func:`activate`)."""
    return _dispatchers.get(id(fn), fn)


def activate() -> None:
    """Replace every marked function in the loaded fjrun modules by its dispatcher."""
    if no_jit():
        return
    from numba import njit

    for name, mod in list(sys.modules.items()):
        if mod is None or not (name == "fjrun" or name.startswith("fjrun.")
                               or name in _extra_modules):
            continue
        d = getattr(mod, "__dict__", None)
        if d is None:
            continue
        for key, value in list(d.items()):
            if callable(value) and getattr(value, _MARK, False) and not hasattr(value, "py_func"):
                disp = _dispatchers.get(id(value))
                if disp is None:
                    disp = njit(cache=True, nogil=True, error_model="numpy")(value)
                    _dispatchers[id(value)] = disp
                d[key] = disp
