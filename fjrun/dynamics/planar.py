"""The planar n-link arm (``[plant] kind = "planar"``) packed as a kinematic tree.

Convention: every joint turns about the plane's normal z, q = 0 hangs straight
down (-y), positive counter-clockwise, gravity g acts in -y. Joint i + 1 sits at
l_i along link i; link i's centre of mass is at lc_i from joint i; I_i is its
inertia about its centre of mass (about z). With n = 1 and I = D - m lc^2 this is
the single-link model D q'' + m g lc sin(q) exactly.
"""

from __future__ import annotations

import numpy as np

from fjrun.dynamics.tree import pack_tree

__all__ = ["pack_planar"]


def _joint_list(value, n: int, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:  # a number applies to every joint; a list must have one per joint
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ValueError(f"plant.{name}: expected {n} values (one per joint), got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"plant.{name}: values must be finite")
    return arr


def pack_planar(m, l, lc, I, g: float = 9.81) -> np.ndarray:
    """Packed tree parameters (``fjrun.dynamics.tree`` layout) of the planar arm.

    m [kg], l [m], lc [m], I [kg m^2] per joint (n = len(m)); g [m/s^2]. Only
    I_zz matters in the plane; I is put on every axis of the body's inertia.
    """
    m_arr = np.atleast_1d(np.asarray(m, dtype=np.float64))
    n = m_arr.shape[0]
    m_arr = _joint_list(m_arr, n, "m")
    l_arr = _joint_list(l, n, "l")
    lc_arr = _joint_list(lc, n, "lc")
    I_arr = _joint_list(I, n, "I")
    if np.any(m_arr <= 0.0):
        raise ValueError("plant.m: masses must be positive")
    if np.any(I_arr < 0.0):
        raise ValueError("plant.I: inertias must be non-negative")
    eye = np.eye(3)
    position = np.zeros((n, 3))
    for i in range(1, n):
        position[i] = (0.0, -l_arr[i - 1], 0.0)  # joint i at l_{i-1} along link i - 1 (-y at q = 0)
    com = np.zeros((n, 3))
    com[:, 1] = -lc_arr
    return pack_tree(
        parent=np.arange(n) - 1,
        rotation=np.repeat(eye[None], n, axis=0),
        position=position,
        axis=np.repeat(np.array([[0.0, 0.0, 1.0]]), n, axis=0),
        mass=m_arr,
        com=com,
        inertia=I_arr[:, None, None] * eye[None],
        g_vec=(0.0, -float(g), 0.0),
    )
