"""The one place fjrun's kernels are compiled, and where their compiled code is cached.

Kernels are plain functions over flat arrays, marked with :func:`jit`. Marking
does not import numba: block modules (which also hold the pydantic spec models)
stay cheap to import, so reading specs or stored runs never loads numba.

:func:`activate` makes them compiled: every marked function in the globals of
a loaded ``fjrun`` module (or of a module registered with
:func:`register_module`, e.g. a plug-in block) is replaced there by its numba
dispatcher. Nothing is compiled then: a dispatcher compiles (or loads its
cache) on its first call, so a process compiles or loads only the kernels its
run calls. numba resolves a kernel's callees from its module globals when it
first compiles, so a kernel calls the compiled version of every other kernel.
``FJRUN_NO_JIT=1`` skips all of this: everything runs as plain Python (for
debugging and for the edit loop of a plug-in; a differential test compares
both).

Caches are keyed by content, not by path. numba's own cache is keyed on a
source file's path and time stamp, and a cached function holds the machine
code of every kernel it calls, from other files too. fjrun's cache locator
(:class:`ContentLocator`) keys each module's cache folder on a digest of the
module's source, of the sources of every fjrun (or plug-in) module it imports,
directly or not, and of numba's version. So a checkout and an installed copy
with the same sources share one cache; an edited file recompiles exactly the
modules whose code contains it; and since the compiled loop reaches the blocks
only through function pointers (:mod:`fjrun.blocks.abi`), no block's source is
part of the loop's key: a plug-in installed, edited or removed compiles that
plug-in alone. Folder: ``$NUMBA_CACHE_DIR`` if set, else
``$XDG_CACHE_HOME/fjrun/numba`` or ``~/.cache/fjrun/numba``, never the installed
package.

Block kernels (those defined in ``fjrun.blocks`` and in registered plug-in
modules) are compiled without numba's reference counting (``_nrt=False``): they
allocate nothing (the block contract of docs/extending.md), so the counts numba
would otherwise update on every array argument of every call only cost time.
Such a kernel that allocates fails to compile (numba finds no implementation of
``np.empty`` and the like without NRT). The few block-level kernels that do
allocate (``rhs``, ``signals_on_grid``) are marked ``@jit(allocates=True)``; the
solvers keep reference counting (they allocate their outputs).
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import re
import sys
import threading
import time
from pathlib import Path

__all__ = ["jit", "activate", "register_module", "compiled", "cache_dir", "user_cache_root",
           "module_key", "no_jit", "compile_notice"]

_MARK = "_fjrun_kernel"
_ALLOCATES = "_fjrun_allocates"
_dispatchers: dict[int, object] = {}
_extra_modules: list[str] = []


def jit(fn=None, *, inline: bool = False, allocates: bool = False):
    """Mark ``fn`` as a kernel (compiled by :func:`activate`); returns ``fn`` itself.

    ``@jit(inline=True)``: numba inlines it into its callers (``inline="always"``):
    for the small helpers of a block or of the loop, where a call, passing each
    array as a struct, would cost more than the work.
    ``@jit(allocates=True)``: a block-level kernel that allocates arrays (compiled
    with reference counting, see the module docstring).
    """
    if fn is None:
        return lambda f: jit(f, inline=inline, allocates=allocates)
    setattr(fn, _MARK, "inline" if inline else True)
    if allocates:
        setattr(fn, _ALLOCATES, True)
    return fn


_LOWER = "_fjrun_lower"
_lowered: dict[int, object] = {}


def lowered(factory):
    """Mark a plain-Python function as the stand-in of a numba intrinsic: ``factory()``
    builds the intrinsic, and :func:`activate` puts it in place of the stand-in (so
    importing the module that defines it never imports numba)."""

    def mark(fn):
        setattr(fn, _LOWER, factory)
        return fn

    return mark


def _ours(mod: str) -> bool:
    return mod == "fjrun" or mod.startswith("fjrun.") or mod in _extra_modules or \
        mod.startswith("fjrun_abi_")


def _counted(fn) -> bool:
    """Whether ``fn`` is compiled with numba's reference counting (NRT)."""
    mod = getattr(fn, "__module__", "") or ""
    block = mod.startswith("fjrun.blocks.") or mod in _extra_modules
    return not block or getattr(fn, _ALLOCATES, False)


_python_depth = [0]
_activated = [False]
_activated_modules: set[str] = set()
_modules_seen = [0]
_partial = [False]  # the last scan met a module still being imported


def no_jit() -> bool:
    """``FJRUN_NO_JIT=1`` (or inside :func:`python_mode`): run kernels as plain Python."""
    return (_python_depth[0] > 0 and not _activated[0]) or os.environ.get("FJRUN_NO_JIT") == "1"


class python_mode:
    """Within it, in a process that has not activated numba yet, kernels run as plain
    Python and nothing imports numba: for the few evaluations of a check (``fjrun
    validate``), where loading the compiled code would cost more than running it.
    Where numba is active already, the compiled kernels are used."""

    def __enter__(self):
        _python_depth[0] += 1
        return self

    def __exit__(self, *exc):
        _python_depth[0] -= 1
        return False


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


# ---------------------------------------------------------------- content keys

_IMPORT_RE = re.compile(
    r"^(?:from[ \t]+([\w.]+)[ \t]+import[ \t]+(\([^)]*\)|[^\n]*)|import[ \t]+([\w.]+))", re.M)
_key_memo: dict[str, str] = {}
_file_memo: dict[str, tuple[float, int, bytes, list[str]]] = {}


def _module_file(name: str) -> str | None:
    mod = sys.modules.get(name)
    f = getattr(mod, "__file__", None) if mod is not None else None
    if f:
        return f
    try:
        spec = importlib.util.find_spec(name)
    except (ImportError, ValueError):
        return None
    return spec.origin if spec is not None and spec.origin not in (None, "built-in") else None


def _imports(name: str, path: str) -> tuple[bytes, list[str]]:
    """The digest of ``path``'s source and the modules of ours it imports at its top level (by a
    regular expression over its unindented import lines: fast, and a superset is
    harmless). An import inside a function is Python-side code (a compiled kernel
    cannot import), so it is not part of the module's compiled code."""
    st = os.stat(path)
    memo = _file_memo.get(path)
    if memo is not None and memo[0] == st.st_mtime and memo[1] == st.st_size:
        return memo[2], memo[3]
    data = Path(path).read_bytes()
    text = data.decode("utf-8", "replace")
    package = name if path.endswith("__init__.py") else name.rpartition(".")[0]
    found = []
    for m in _IMPORT_RE.finditer(text):
        base = m.group(1) or m.group(3)
        if base.startswith("."):
            dots = len(base) - len(base.lstrip("."))
            parent = package.rsplit(".", dots - 1)[0] if dots > 1 else package
            base = parent + ("." + base.lstrip(".") if base.lstrip(".") else "")
        if not _ours(base):
            continue
        found.append(base)
        base_file = _module_file(base) if m.group(2) else None
        if base_file is not None and base_file.endswith("__init__.py"):
            # from package import submodule: a module file beside the package's
            folder = os.path.dirname(base_file)
            for word in re.findall(r"\w+", m.group(2)):
                if os.path.exists(os.path.join(folder, word + ".py")) or os.path.exists(
                        os.path.join(folder, word, "__init__.py")):
                    found.append(f"{base}.{word}")
    digest = hashlib.sha256(data).digest()
    _file_memo[path] = (st.st_mtime, st.st_size, digest, found)
    return digest, found


# modules whose source is not part of any compiled code (the marking and activation
# glue): their edits keep every cache; what of them shapes the machine code (the
# compile options) is versioned by OPTIONS_VERSION instead
_NOT_CODE = {"fjrun._jit", "fjrun", "fjrun.errors"}
OPTIONS_VERSION = "1"


_numba_version_memo: list[str] = []


def _numba_version() -> str:
    """numba's version from its distribution's metadata, without importing numba (the
    module's own ``__version__`` where there is no metadata)."""
    if not _numba_version_memo:
        from importlib import metadata

        try:
            version = metadata.version("numba")
        except metadata.PackageNotFoundError:
            version = getattr(sys.modules.get("numba"), "__version__", "")
        _numba_version_memo.append(version)
    return _numba_version_memo[0]


def _closure(name: str) -> dict[str, bytes]:
    """Module ``name`` and every module of ours it imports at top level, directly or
    not, each with the digest of its source (empty where it has no .py file)."""
    seen: dict[str, bytes] = {}
    todo = [name]
    while todo:
        mod = todo.pop()
        if mod in seen:
            continue
        path = _module_file(mod)
        if path is None or not path.endswith(".py"):
            seen[mod] = b""
            continue
        data, deps = _imports(mod, path)
        seen[mod] = data
        todo.extend(d for d in deps if d not in _NOT_CODE)
    return seen


def module_key(name: str) -> str:
    """Digest of module ``name``'s source, of every module of ours it imports (directly
    or not) and of numba's version: what its compiled code depends on."""
    key = _key_memo.get(name)
    if key is not None:
        return key
    seen = _closure(name)
    h = hashlib.sha256()
    h.update(_numba_version().encode() + OPTIONS_VERSION.encode())
    for mod in sorted(seen):
        h.update(mod.encode() + b"\0" + seen[mod])
    key = _key_memo[name] = h.hexdigest()[:20]
    return key


def _install_locator() -> None:
    """Put :class:`ContentLocator` first in numba's list of cache locators."""
    from numba.core import caching

    impl = getattr(caching, "CacheImpl", None) or caching._CacheImpl
    if any(getattr(c, "__name__", "") == "ContentLocator" for c in impl._locator_classes):
        return

    class ContentLocator(caching._CacheLocator):
        """Cache folder and freshness stamp of a kernel of ours from its module's content."""

        def __init__(self, py_func, module: str):
            self._lineno = py_func.__code__.co_firstlineno
            self._key = module_key(module)
            self._path = str(cache_dir() / f"{module}-{self._key}")

        def get_cache_path(self):
            return self._path

        def get_source_stamp(self):
            return self._key

        def get_disambiguator(self):
            return str(self._lineno)

        @classmethod
        def from_function(cls, py_func, py_file):
            module = getattr(py_func, "__module__", None) or ""
            if not _ours(module) or not os.path.isfile(py_file):
                return None
            self = cls(py_func, module)
            try:
                self.ensure_cache_path()
            except OSError:
                return None
            return self

    impl._locator_classes.insert(0, ContentLocator)


# ---------------------------------------------------------------- activation

def _preload_blas() -> None:
    """Load scipy's ``scipy.linalg.cython_blas`` extension module, under its own name,
    without ``scipy.linalg``'s Python API.

    numba checks at start-up that a BLAS is there by importing that module, and
    Python imports its parent package first: all of scipy.linalg (0.2-0.3 s on 2
    cores), which no kernel of fjrun uses. Loaded here first, the same module
    object is what numba's check (and any later ``scipy.linalg`` import) finds,
    so numba's BLAS support is unchanged. Nothing is done when scipy.linalg is
    already imported or the extension cannot be found (numba then imports it as
    usual).
    """
    name = "scipy.linalg.cython_blas"
    if name in sys.modules or "scipy.linalg" in sys.modules:
        return
    try:
        import importlib.machinery

        spec = importlib.util.find_spec("scipy")
        if spec is None or not spec.submodule_search_locations:
            return
        folder = os.path.join(list(spec.submodule_search_locations)[0], "linalg")
        for suffix in importlib.machinery.EXTENSION_SUFFIXES:
            path = os.path.join(folder, "cython_blas" + suffix)
            if os.path.isfile(path):
                break
        else:
            return
        loader = importlib.machinery.ExtensionFileLoader(name, path)
        ext = importlib.util.spec_from_file_location(name, path, loader=loader)
        mod = importlib.util.module_from_spec(ext)
        sys.modules[name] = mod
        try:
            loader.exec_module(mod)
        except BaseException:
            sys.modules.pop(name, None)
            raise
    except Exception:  # noqa: BLE001 - numba imports it the usual way
        return


def activate(*roots: str) -> None:
    """Replace every marked function in the loaded modules of ours by its dispatcher.
    Idempotent and cheap: nothing is compiled here, and a call with nothing imported
    since the last (and nothing half imported then) returns at once.

    With ``roots`` (module names), only the modules their compiled code can reach
    (each root and what it imports at top level, directly or not): a run makes
    dispatchers for the kernels of its own blocks and solver only, not for every
    kind the spec's models imported.
    """
    if no_jit():
        return
    if roots:
        names = [n for r in roots for n in _closure(r)
                 if n in sys.modules and n not in _activated_modules]
        if not names:
            return
    elif len(sys.modules) == _modules_seen[0] and not _partial[0]:
        return
    cache_dir()
    if "numba" not in sys.modules:
        _preload_blas()
    _activated[0] = True
    _install_locator()
    if not roots:
        _modules_seen[0] = len(sys.modules)
        _partial[0] = False
        names = [n for n in list(sys.modules) if _ours(n) and n not in _activated_modules]
    _activate_modules(dict.fromkeys(names))


def _activate_modules(module_names) -> None:
    """Replace the marked functions and intrinsic stand-ins of these modules."""
    from numba import njit

    for name in module_names:
        mod = sys.modules.get(name)
        d = getattr(mod, "__dict__", None)
        if d is None:
            continue
        if getattr(getattr(mod, "__spec__", None), "_initializing", False):
            _partial[0] = True  # still being imported: its later kernels come next time
        else:
            _activated_modules.add(name)  # a module's kernels are replaced once
        for key, value in list(d.items()):
            factory = getattr(value, _LOWER, None)
            if factory is not None:
                low = _lowered.get(id(value))
                if low is None:
                    low = _lowered[id(value)] = factory()
                d[key] = low
                continue
            if callable(value) and getattr(value, _MARK, False) and not hasattr(value, "py_func"):
                disp = _dispatchers.get(id(value))
                if disp is None:
                    opts = {"inline": "always"} if getattr(value, _MARK) == "inline" else {}
                    if not _counted(value):
                        opts["_nrt"] = False
                    disp = njit(cache=True, nogil=True, error_model="numpy", **opts)(value)
                    _dispatchers[id(value)] = disp
                d[key] = disp


# ---------------------------------------------------------------- saying so

NOTICE_AFTER = 1.0  # s: a compile still running after this says so on stderr
_compile_depth = [0]  # outermost numba compiles in progress (any thread)
_listener_installed = False


def _install_listener() -> None:
    """Count numba's compiles in progress (numba's event API, ``numba:compile``)."""
    global _listener_installed
    if _listener_installed:
        return
    from numba.core import event

    class _Depth(event.Listener):
        def on_start(self, ev):
            _compile_depth[0] += 1

        def on_end(self, ev):
            _compile_depth[0] = max(0, _compile_depth[0] - 1)

    event.register("numba:compile", _Depth())
    _listener_installed = True


class compile_notice:
    """Context manager around a call that may compile. If numba is still compiling
    :data:`NOTICE_AFTER` seconds after entry, one line goes to stderr saying what is
    compiled and for about how long, instead of minutes of silence. Nothing is
    printed when everything comes from the cache. One watcher thread serves every
    notice (started on first use; entering a notice only records a deadline)."""

    def __init__(self, what: str, estimate_s: float, stream=None):
        self.what = what
        self.estimate = estimate_s
        self.stream = stream
        self.said = False
        self.deadline: float | None = None

    def _say(self):
        self.said = True
        print(f"fjrun: compiling {self.what} (first use on this machine or after an "
              f"edit, about {self.estimate:.0f} s; cached after)",
              file=self.stream or sys.stderr, flush=True)

    def __enter__(self):
        if no_jit():
            return self
        _install_listener()
        _start_watcher()
        self.deadline = time.monotonic() + NOTICE_AFTER
        _pending.append(self)
        return self

    def __exit__(self, *exc):
        self.deadline = None
        try:
            _pending.remove(self)
        except ValueError:
            pass
        return False


_pending: list[compile_notice] = []
_watcher: list[threading.Thread] = []


def _start_watcher() -> None:
    if _watcher:
        return

    def watch():
        while True:
            time.sleep(0.2)
            now = time.monotonic()
            for n in list(_pending):
                d = n.deadline
                if d is not None and not n.said and now >= d and _compile_depth[0] > 0:
                    n._say()

    t = threading.Thread(target=watch, name="fjrun-compile-notice", daemon=True)
    t.start()
    _watcher.append(t)
