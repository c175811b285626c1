"""Compiled closed-loop kernels over flat float64 arrays (the hot path).

Nothing here imports the solver front end, the store or the CLI. Every
kernel takes the same argument tuple (see :mod:`fjrun.kernels.layout`), so one
compiled integrator serves every plant and controller.
"""

import hashlib as _hashlib
import os as _os
from pathlib import Path as _Path


def _drop_stale_caches() -> None:
    """Delete numba's cache files here when any kernel source changed.

    numba keys a cached function on its own file's timestamp only, so editing
    plant.py would leave closed_loop's and the integrators' cached machine code
    (which inline the old plant) in use, silently. A hash of every kernel source
    is kept beside the caches; on a mismatch they are all dropped (recompiled on
    next use, ~30 s). The caches live in the user cache folder that
    :mod:`fjrun._jit` gives numba (never in the package); failures are ignored.
    """
    if _os.environ.get("FJRUN_NO_JIT") == "1":
        return
    from fjrun._jit import kernel_cache_folder

    here = _Path(__file__).resolve().parent
    try:
        h = _hashlib.sha1()
        for p in sorted(here.glob("*.py")) + [here.parent / "_jit.py"]:
            h.update(p.name.encode())
            h.update(p.read_bytes())
        digest = h.hexdigest()
        cache = kernel_cache_folder(here)
        stamp = cache / "fjrun-kernels.sha1"
        if stamp.is_file() and stamp.read_text().strip() == digest:
            return
        cache.mkdir(parents=True, exist_ok=True)
        for f in list(cache.glob("*.nbi")) + list(cache.glob("*.nbc")):
            f.unlink(missing_ok=True)
        stamp.write_text(digest + "\n")
    except OSError:
        pass


_drop_stale_caches()
