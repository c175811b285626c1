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

numba's cache goes to a user cache folder (``$NUMBA_CACHE_DIR`` if set, else
``$XDG_CACHE_HOME/fjrun/numba`` or ``~/.cache/fjrun/numba``), never into the
installed package: cache files left in ``site-packages/fjrun/`` by ``pip install .``
survive ``pip uninstall`` (pip removes only the files it installed) and that
leftover folder is then found before an editable install (``pip install -e .``)
as a namespace package, so imports from fjrun fail. numba keys the cache on the
source folder's absolute path, so every checkout gets its own.

Block kernels (those defined in ``fjrun.blocks`` and in registered plug-in
modules) are compiled without numba's reference counting (``_nrt=False``): they
allocate nothing (the block contract of docs/extending.md), so the counts numba
would otherwise update on every array argument of every call, some 100 calls to
``NRT_incref``/``NRT_decref`` per closed-loop evaluation, only cost time. Such a
kernel that allocates fails to compile (numba finds no implementation of
``np.empty`` and the like without NRT). The few block-level kernels that do allocate (``rhs``,
``signals_on_grid``) are marked ``@jit(allocates=True)``; the solvers keep
reference counting (they allocate their outputs).
"""

from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

__all__ = ["jit", "activate", "register_module", "compiled", "cache_dir", "kernel_cache_folder",
           "user_cache_root"]

_MARK = "_fjrun_kernel"
_ALLOCATES = "_fjrun_allocates"
_dispatchers: dict[int, object] = {}
_extra_modules: list[str] = []


def jit(fn=None, *, inline: bool = False, allocates: bool = False):
    """Mark ``fn`` as a kernel (compiled by :func:`activate`); returns ``fn`` itself.

    ``@jit(inline=True)``: numba inlines it into its callers (``inline="always"``):
    for the small glue of the loop (stage dispatch, plant dispatch, tiny blocks),
    where a call, passing each array as a struct, would cost more than the work.
    ``@jit(allocates=True)``: a block-level kernel that allocates arrays (compiled
    with reference counting, see the module docstring).
    """
    if fn is None:
        return lambda f: jit(f, inline=inline, allocates=allocates)
    setattr(fn, _MARK, "inline" if inline else True)
    if allocates:
        setattr(fn, _ALLOCATES, True)
    return fn


def _counted(fn) -> bool:
    """Whether ``fn`` is compiled with numba's reference counting (NRT)."""
    mod = getattr(fn, "__module__", "") or ""
    block = (mod.startswith("fjrun.blocks.") or mod.startswith("fjrun._dispatch_")
             or mod in _extra_modules)
    return not block or getattr(fn, _ALLOCATES, False)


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


def user_cache_root() -> Path:
    """fjrun's folder in the user cache (``$XDG_CACHE_HOME/fjrun`` or ``~/.cache/fjrun``)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "fjrun"


def cache_dir() -> Path:
    """numba's cache root, set in the environment before numba is imported."""
    given = os.environ.get("NUMBA_CACHE_DIR")
    if not given:
        given = str(user_cache_root() / "numba")
        os.environ["NUMBA_CACHE_DIR"] = given
        if "numba" in sys.modules:  # numba read its config already: tell it too
            from numba.core import config

            if not config.CACHE_DIR:
                config.CACHE_DIR = given
    return Path(given)


def kernel_cache_folder(source_dir: Path) -> Path:
    """Where numba keeps the caches of the kernels in ``source_dir`` (the layout of
    numba.core.caching._CacheLocator.get_suitable_cache_subpath)."""
    sub = os.path.abspath(source_dir)
    return cache_dir() / f"{os.path.basename(sub)}_{hashlib.sha1(sub.encode()).hexdigest()}"


def activate() -> None:
    """Replace every marked function in the loaded fjrun modules by its dispatcher."""
    if no_jit():
        return
    cache_dir()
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
                    opts = {"inline": "always"} if getattr(value, _MARK) == "inline" else {}
                    if not _counted(value):
                        opts["_nrt"] = False
                    disp = njit(cache=True, nogil=True, error_model="numpy", **opts)(value)
                    _dispatchers[id(value)] = disp
                d[key] = disp
