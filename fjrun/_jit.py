"""The one place fjrun's kernels are compiled.

Kernels are plain functions over flat float64 arrays. With numba installed they
are compiled with ``cache=True`` (the compile cost is paid once per machine);
``FJRUN_NO_JIT=1`` runs them as plain Python, for debugging.
"""

from __future__ import annotations

import os

__all__ = ["jit"]


def jit(fn):
    if os.environ.get("FJRUN_NO_JIT") == "1":
        return fn
    from numba import njit

    return njit(cache=True, nogil=True, error_model="numpy")(fn)
