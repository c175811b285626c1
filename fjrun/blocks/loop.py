"""The closed loop: one right-hand side for every plant, controller and feature.

    closed_loop(t, x, dx, y, w, it, fp)

is the fixed compiled signature (it: int table, fp: float table; see
:mod:`fjrun.blocks.layout`). One evaluation runs the chain

    reference -> measurement (sensor block) -> controller.output -> actuator
    -> controller.update -> disturbances -> plant

Importing this module compiles (fjrun._jit.activate). The stage dispatch is
generated from the registry (fjrun.blocks.codegen).
"""

from __future__ import annotations

import hashlib as _hashlib
import os as _os
from pathlib import Path as _Path

import numpy as np

from fjrun import _jit
from fjrun._jit import jit
from fjrun.blocks import codegen as _codegen
from fjrun.blocks import registry as _registry
from fjrun.blocks.layout import (
    IT_ACT,
    IT_CTRL,
    IT_N,
    IT_NSIG,
    IT_NW,
    IT_NY,
    IT_PLANT,
    IT_SENSOR,
    IT_SIG,
    SIG_DIST_LINK,
    SIG_DIST_MOTOR,
    SIG_REF,
    W_REF,
    Y_DQREF,
    Y_E,
    Y_QREF,
    Y_TDL,
    Y_TDR,
)
from fjrun.blocks.plants.dispatch import plant_deriv
from fjrun.blocks.signals import eval_signal, eval_signal_d2
from fjrun.kernels.borrow import borrow


def _kernel_sources() -> list[_Path]:
    root = _Path(__file__).resolve().parents[1]
    files = sorted(root.joinpath("blocks").rglob("*.py")) + sorted(
        root.joinpath("solvers").rglob("*.py")) + [root / "_jit.py",
                                                     root / "kernels" / "borrow.py"]
    files += [_Path(f) for f in _registry.source_files()]
    return sorted(set(files))


def _drop_stale_caches() -> None:
    """Delete numba's cache files of the kernels when any kernel source changed.

    numba keys a cached function on its own file's timestamp only, so editing a
    plant would leave the loop's and the integrators' cached machine code (which
    inline the old plant) in use, silently. A hash of every kernel source is kept
    beside the caches; on a mismatch they are all dropped (recompiled on next
    use). Only numba's default cache location is handled (NUMBA_CACHE_DIR unset);
    failures are ignored (read-only installs).
    """
    if _os.environ.get("NUMBA_CACHE_DIR") or _jit.no_jit():
        return
    try:
        files = _kernel_sources()
        h = _hashlib.sha1()
        for p in files:
            h.update(str(p.name).encode())
            h.update(p.read_bytes())
        digest = h.hexdigest()
        here = _Path(__file__).resolve().parent / "__pycache__"
        stamp = here / "fjrun-kernels.sha1"
        if stamp.is_file() and stamp.read_text().strip() == digest:
            return
        for cache in {p.parent / "__pycache__" for p in files}:
            if cache.is_dir():
                for f in list(cache.glob("*.nbi")) + list(cache.glob("*.nbc")):
                    f.unlink(missing_ok=True)
        here.mkdir(exist_ok=True)
        stamp.write_text(digest + "\n")
    except OSError:
        pass


_gen = _codegen.load()
sensor_measure = _gen.sensor_measure
controller_output = _gen.controller_output
controller_update = _gen.controller_update
actuator_apply = _gen.actuator_apply


@jit
def closed_loop(t, x, dx, y, w, it, fp):
    """dx = f(t, x); y = every named signal at (t, x). Pure: x is not modified.

    w is scratch of it[IT_NW] floats. The hot path of every integrator: offsets
    instead of array views (each numba view costs tens of ns), nothing allocated.
    """
    n = it[IT_N]
    so = it[IT_SIG]
    ns = it[IT_NSIG]
    # reference q_ld, dq_ld into their slots of y, ddq_ld into w[W_REF:]
    eval_signal_d2(fp, so, ns, SIG_REF, t, n, y, Y_QREF * n, y, Y_DQREF * n, w, W_REF)
    sb = it[IT_SENSOR]
    sensor_measure(it[sb], t, x, y, w, it, fp, sb)
    cb = it[IT_CTRL]
    controller_output(it[cb], t, x, dx, y, w, it, fp, cb)
    ab = it[IT_ACT]
    actuator_apply(it[ab], t, x, y, w, it, fp, ab)
    controller_update(it[cb], t, x, dx, y, w, it, fp, cb)
    eval_signal(fp, so, ns, SIG_DIST_LINK, t, 0, n, y, Y_TDL * n)
    eval_signal(fp, so, ns, SIG_DIST_MOTOR, t, 0, n, y, Y_TDR * n)
    plant_deriv(t, x, dx, y, w, it, fp, it[IT_PLANT])
    for i in range(n):
        y[Y_E * n + i] = x[i] - y[Y_QREF * n + i]


@jit
def controller_only(t, x, dx, y, w, it, fp):
    """controller.output -> actuator -> controller.update with the measurement
    (w[it[IT_WMEAS]:]) and the reference (y[q_ref], y[dq_ref], w[W_REF:]) filled in
    by the caller (for tests and inspection)."""
    cb = it[IT_CTRL]
    controller_output(it[cb], t, x, dx, y, w, it, fp, cb)
    ab = it[IT_ACT]
    actuator_apply(it[ab], t, x, y, w, it, fp, ab)
    controller_update(it[cb], t, x, dx, y, w, it, fp, cb)


@jit(allocates=True)
def rhs(t, x, it, fp):
    """dx/dt as a fresh array (for scipy's solve_ivp; x must be C-contiguous)."""
    dx = np.empty(x.shape[0])
    y = np.empty(it[IT_NY])
    w = np.empty(it[IT_NW])
    closed_loop(t, x, dx, y, w, it, fp)
    return dx


@jit(allocates=True)
def signals_on_grid(T, X, it, fp):
    """Every named signal at each stored state: Y[k] = y(T[k], X[k])."""
    Y = np.empty((T.shape[0], it[IT_NY]))
    dx = np.empty(X.shape[1])
    w = np.empty(it[IT_NW])
    _signals(T, X, Y, dx, w, it, fp)
    return Y


@jit
def _signals(T, X, Y, dx, w, it, fp):
    # borrowed views (no reference counting per call); the owners live in the caller
    X, Y, dx, w, it, fp = borrow(X), borrow(Y), borrow(dx), borrow(w), borrow(it), borrow(fp)
    for k in range(T.shape[0]):
        closed_loop(T[k], X[k], dx, Y[k], w, it, fp)


_drop_stale_caches()
_jit.activate()
