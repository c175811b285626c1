"""The one place fjrun's kernels are compiled.

Kernels are plain functions over flat float64 arrays. With numba installed they
are compiled with ``cache=True`` (the compile cost is paid once per machine);
``FJRUN_NO_JIT=1`` runs them as plain Python, for debugging.

numba's cache goes to a user cache folder (``$NUMBA_CACHE_DIR`` if set, else
``$XDG_CACHE_HOME/fjrun/numba`` or ``~/.cache/fjrun/numba``), never into the
installed package: cache files left in ``site-packages/fjrun/`` by ``pip install .``
survive ``pip uninstall`` (pip removes only the files it installed) and that
leftover folder is then found before an editable install (``pip install -e .``)
as a namespace package, so ``from fjrun.kernels import dsc`` fails. numba keys
the cache on the source folder's absolute path, so every checkout gets its own.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

__all__ = ["jit", "cache_dir", "kernel_cache_folder"]


def cache_dir() -> Path:
    """numba's cache root, set in the environment before numba is imported."""
    given = os.environ.get("NUMBA_CACHE_DIR")
    if not given:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        given = os.path.join(base, "fjrun", "numba")
        os.environ["NUMBA_CACHE_DIR"] = given
        import sys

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


def jit(fn):
    if os.environ.get("FJRUN_NO_JIT") == "1":
        return fn
    cache_dir()
    from numba import njit

    return njit(cache=True, nogil=True, error_model="numpy")(fn)
