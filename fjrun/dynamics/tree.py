"""Compiled rigid-body dynamics of a kinematic tree of revolute joints.

Recursive Newton-Euler (RNEA, Luh, Walker and Paul 1980) gives C(q, v) v and
G(q); the composite rigid body algorithm (CRBA, Walker and Orin 1982;
Featherstone, "Rigid Body Dynamics Algorithms", 2008, ch. 6) gives D(q). Both
work on 3-vectors in each body's own frame, over one flat float64 array of
packed parameters:

    fp[po + 0]                 n (number of bodies = joints), as a float
    fp[po + 1 : po + 4]        gravity acceleration g_vec in the base frame [m/s^2]
                               (planar arm: (0, -g, 0); URDF arm: (0, 0, -g))
    fp[po + HEADER + b * BODY + k], body b = 0..n-1 (parents before children), k:
      PARENT      0            parent body index, -1 for the base
      ROT         1..9         rotation of joint b's frame in its parent's frame, row-major
      POS         10..12       origin of joint b's frame in its parent's frame [m]
      AXIS        13..15       unit joint axis in joint b's frame
      MASS        16           body mass [kg]
      COM         17..19       centre of mass in the body frame [m]
      INERTIA     20..25       inertia about the centre of mass, body frame [kg m^2]:
                               xx, xy, xz, yy, yz, zz
      ARMATURE    26           rotor inertia added to D[b, b] [kg m^2] (Pinocchio's armature)

The body frame of b is joint b's frame turned by q_b about AXIS (Pinocchio's
convention: oMi = oMparent * placement * exp(axis q)).

Every kernel takes whole arrays plus offsets (no slices, nothing allocated):
numba array views cost tens of ns, more than much of the arithmetic. ``w[ow:]``
is scratch of ``work_size(n)`` floats; matrices are flat row-major.
"""

from __future__ import annotations

import math

import numpy as np

from fjrun._jit import jit

__all__ = [
    "ARMATURE", "AXIS", "BODY", "COM", "HEADER", "INERTIA", "MASS", "PARENT", "POS", "ROT", "WB",
    "check_packed", "coriolis", "gravity", "inverse_dynamics", "kinetic_potential",
    "mass_and_bias", "mass_matrix",
    "nonlinear_effects",
    "memo_size", "pack_tree", "packed_size", "work_size",
]

HEADER = 4
BODY = 27
PARENT, ROT, POS, AXIS, MASS, COM, INERTIA, ARMATURE = 0, 1, 10, 13, 16, 17, 20, 26
WB = 24  # scratch floats per body: E (9), then per-pass 3-vectors / composite inertia (15)


def _inline(fn):
    """Like fjrun._jit.jit, inlined into its callers at numba IR level.

    A call between compiled functions passing arrays costs ~150 ns here
    (reference counting of every array argument), as much as the RNEA of one body.
    Marking only (fjrun._jit.activate compiles): importing this module does not
    import numba, so plant specs that pack through it stay cheap to read.
    """
    return jit(fn, inline=True)


def packed_size(n: int) -> int:
    """Floats of one packed arm with n joints."""
    return HEADER + BODY * n


def work_size(n: int) -> int:
    """Scratch floats every kernel here needs at w[ow:]: WB per body, then the memo of
    :func:`mass_and_bias` (memo_size)."""
    return WB * n + memo_size(n)


def memo_size(n: int) -> int:
    """The memo of mass_and_bias: the packed parameters and q it was computed for, the
    joint rotations E (9 n) and D (n^2)."""
    return packed_size(n) + n + 9 * n + n * n


def pack_tree(parent, rotation, position, axis, mass, com, inertia, g_vec, armature=None) -> np.ndarray:
    """Packed parameters of a tree from per-body arrays (see the module docstring).

    parent: (n,) ints, -1 for the base, each parent before its child; rotation
    (n, 3, 3); position, axis, com (n, 3); mass (n,); inertia (n, 3, 3) about the
    centre of mass; g_vec (3,) gravity acceleration in the base frame.
    """
    parent = np.asarray(parent, dtype=np.int64)
    n = parent.shape[0]
    out = np.zeros(packed_size(n))
    out[0] = n
    out[1:4] = np.asarray(g_vec, dtype=np.float64)
    arm = np.zeros(n) if armature is None else np.asarray(armature, dtype=np.float64)
    for b in range(n):
        if not -1 <= parent[b] < b:
            raise ValueError(f"body {b}: parent {parent[b]} must be -1 or an earlier body")
        a = np.asarray(axis[b], dtype=np.float64)
        if abs(np.linalg.norm(a) - 1.0) > 1e-12:
            raise ValueError(f"body {b}: joint axis {a} is not a unit vector")
        Ic = np.asarray(inertia[b], dtype=np.float64)
        o = HEADER + b * BODY
        out[o + PARENT] = parent[b]
        out[o + ROT : o + ROT + 9] = np.asarray(rotation[b], dtype=np.float64).reshape(9)
        out[o + POS : o + POS + 3] = position[b]
        out[o + AXIS : o + AXIS + 3] = a
        out[o + MASS] = mass[b]
        out[o + COM : o + COM + 3] = com[b]
        out[o + INERTIA : o + INERTIA + 6] = (Ic[0, 0], Ic[0, 1], Ic[0, 2], Ic[1, 1], Ic[1, 2], Ic[2, 2])
        out[o + ARMATURE] = arm[b]
    return out


def check_packed(params, n: int, where: str = "plant") -> None:
    """Refuse, in one line, a packed tree the compiled walks cannot run: the header's
    body count is n, every parent index is an integer in [-1, b) (parents before
    children, so each walk to the base ends), axes are unit vectors, masses and the
    inertias' diagonals are finite and non-negative. ``pack_tree`` builds only
    such trees; this guards what reaches the kernels by any other route."""
    p = np.asarray(params, dtype=np.float64)
    if p.ndim != 1 or p.size != packed_size(n):
        raise ValueError(f"{where}: packed tree of {p.size} floats, expected "
                         f"{packed_size(n)} for {n} joints")
    if p[0] != n:
        raise ValueError(f"{where}: packed tree has {p[0]!r} bodies, expected {n}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{where}: packed tree has a non-finite entry")
    for b in range(n):
        o = HEADER + b * BODY
        par = p[o + PARENT]
        if par != int(par) or not -1 <= par < b:
            raise ValueError(f"{where}: body {b}: parent {par:g} must be -1 or an earlier "
                             f"body (0..{b - 1}): parents before children")
        if abs(np.linalg.norm(p[o + AXIS : o + AXIS + 3]) - 1.0) > 1e-9:
            raise ValueError(f"{where}: body {b}: joint axis is not a unit vector")
        diag = p[[o + INERTIA, o + INERTIA + 3, o + INERTIA + 5]]
        if p[o + MASS] < 0.0 or np.any(diag < 0.0) or p[o + ARMATURE] < 0.0:
            raise ValueError(f"{where}: body {b}: negative mass, inertia or armature")


@_inline
def _joint_rotations(fp, po, q, oq, n, w, ow):
    """w[ow + WB b : + 9] = E_b = ROT_b Rot(AXIS_b, q_b): body b's frame in its parent's frame."""
    for b in range(n):
        o = po + HEADER + b * BODY
        e = ow + WB * b
        ax = fp[o + AXIS]
        ay = fp[o + AXIS + 1]
        az = fp[o + AXIS + 2]
        c = math.cos(q[oq + b])
        s = math.sin(q[oq + b])
        t = 1.0 - c
        # Rodrigues: Rot = c I + s [a]x + (1 - c) a a^T
        r00 = c + t * ax * ax
        r01 = t * ax * ay - s * az
        r02 = t * ax * az + s * ay
        r10 = t * ay * ax + s * az
        r11 = c + t * ay * ay
        r12 = t * ay * az - s * ax
        r20 = t * az * ax - s * ay
        r21 = t * az * ay + s * ax
        r22 = c + t * az * az
        for i in range(3):
            p0 = fp[o + ROT + 3 * i]
            p1 = fp[o + ROT + 3 * i + 1]
            p2 = fp[o + ROT + 3 * i + 2]
            w[e + 3 * i] = p0 * r00 + p1 * r10 + p2 * r20
            w[e + 3 * i + 1] = p0 * r01 + p1 * r11 + p2 * r21
            w[e + 3 * i + 2] = p0 * r02 + p1 * r12 + p2 * r22


@_inline
def _parent_motion(fp, ob, w, ow, gx, gy, gz):
    """(omega_p, alpha_p, acceleration of body ob's origin), parent axes: the parent's
    angular velocity and acceleration, and a_p + alpha_p x r + omega_p x (omega_p x r)
    at the joint's origin r; at the base, rest and the base acceleration g."""
    p = int(fp[ob + PARENT])
    if p < 0:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, gx, gy, gz
    ep = ow + WB * p
    wpx = w[ep + 9]
    wpy = w[ep + 10]
    wpz = w[ep + 11]
    apx = w[ep + 12]
    apy = w[ep + 13]
    apz = w[ep + 14]
    rx = fp[ob + POS]
    ry = fp[ob + POS + 1]
    rz = fp[ob + POS + 2]
    cx = wpy * rz - wpz * ry
    cy = wpz * rx - wpx * rz
    cz = wpx * ry - wpy * rx
    lpx = w[ep + 15] + (apy * rz - apz * ry) + (wpy * cz - wpz * cy)
    lpy = w[ep + 16] + (apz * rx - apx * rz) + (wpz * cx - wpx * cz)
    lpz = w[ep + 17] + (apx * ry - apy * rx) + (wpx * cy - wpy * cx)
    return wpx, wpy, wpz, apx, apy, apz, lpx, lpy, lpz


@_inline
def _body_motion(fp, ob, w, e, pm, vi, ai):
    """omega, alpha and the origin's acceleration of body b in its own frame, into
    w[e + 9 : e + 18], from its parent's motion ``pm`` (:func:`_parent_motion`):
    omega_b = E^T omega_p + axis v_b; alpha_b = E^T alpha_p + (E^T omega_p) x axis v_b
    + axis a_b; acc_b = E^T acc."""
    wpx, wpy, wpz, apx, apy, apz, lpx, lpy, lpz = pm
    om, al, ac = e + 9, e + 12, e + 15
    ax = fp[ob + AXIS]
    ay = fp[ob + AXIS + 1]
    az = fp[ob + AXIS + 2]
    # into body b's frame: x_b = E^T x_parent
    for k in range(3):
        w[om + k] = w[e + k] * wpx + w[e + 3 + k] * wpy + w[e + 6 + k] * wpz
        w[al + k] = w[e + k] * apx + w[e + 3 + k] * apy + w[e + 6 + k] * apz
        w[ac + k] = w[e + k] * lpx + w[e + 3 + k] * lpy + w[e + 6 + k] * lpz
    ux = w[om]
    uy = w[om + 1]
    uz = w[om + 2]
    w[al] += (uy * az - uz * ay) * vi + ax * ai
    w[al + 1] += (uz * ax - ux * az) * vi + ay * ai
    w[al + 2] += (ux * ay - uy * ax) * vi + az * ai
    w[om] += ax * vi
    w[om + 1] += ay * vi
    w[om + 2] += az * vi


@_inline
def _body_wrench(fp, ob, w, e):
    """Body b's force and moment about its origin, into w[e + 18 : e + 24]:
    f = m (acc + alpha x c + omega x (omega x c)), nn = Ic alpha + omega x Ic omega + c x f."""
    om, al, ac = e + 9, e + 12, e + 15
    m = fp[ob + MASS]
    cx = fp[ob + COM]
    cy = fp[ob + COM + 1]
    cz = fp[ob + COM + 2]
    wx = w[om]
    wy = w[om + 1]
    wz = w[om + 2]
    bx = w[al]
    by = w[al + 1]
    bz = w[al + 2]
    tx = wy * cz - wz * cy
    ty = wz * cx - wx * cz
    tz = wx * cy - wy * cx
    fx = m * (w[ac] + (by * cz - bz * cy) + (wy * tz - wz * ty))
    fy = m * (w[ac + 1] + (bz * cx - bx * cz) + (wz * tx - wx * tz))
    fz = m * (w[ac + 2] + (bx * cy - by * cx) + (wx * ty - wy * tx))
    ixx = fp[ob + INERTIA]
    ixy = fp[ob + INERTIA + 1]
    ixz = fp[ob + INERTIA + 2]
    iyy = fp[ob + INERTIA + 3]
    iyz = fp[ob + INERTIA + 4]
    izz = fp[ob + INERTIA + 5]
    hx = ixx * wx + ixy * wy + ixz * wz
    hy = ixy * wx + iyy * wy + iyz * wz
    hz = ixz * wx + iyz * wy + izz * wz
    w[e + 18] = fx
    w[e + 19] = fy
    w[e + 20] = fz
    w[e + 21] = ixx * bx + ixy * by + ixz * bz + (wy * hz - wz * hy) + (cy * fz - cz * fy)
    w[e + 22] = ixy * bx + iyy * by + iyz * bz + (wz * hx - wx * hz) + (cz * fx - cx * fz)
    w[e + 23] = ixz * bx + iyz * by + izz * bz + (wx * hy - wy * hx) + (cx * fy - cy * fx)


@_inline
def _wrench_to_parent(fp, ob, w, e, ep):
    """Add body b's wrench (children included) into its parent's, in the parent frame:
    f' = E f, nn' = E nn + r x f'."""
    rx = fp[ob + POS]
    ry = fp[ob + POS + 1]
    rz = fp[ob + POS + 2]
    fx = w[e] * w[e + 18] + w[e + 1] * w[e + 19] + w[e + 2] * w[e + 20]
    fy = w[e + 3] * w[e + 18] + w[e + 4] * w[e + 19] + w[e + 5] * w[e + 20]
    fz = w[e + 6] * w[e + 18] + w[e + 7] * w[e + 19] + w[e + 8] * w[e + 20]
    nx = w[e] * w[e + 21] + w[e + 1] * w[e + 22] + w[e + 2] * w[e + 23]
    ny = w[e + 3] * w[e + 21] + w[e + 4] * w[e + 22] + w[e + 5] * w[e + 23]
    nz = w[e + 6] * w[e + 21] + w[e + 7] * w[e + 22] + w[e + 8] * w[e + 23]
    w[ep + 18] += fx
    w[ep + 19] += fy
    w[ep + 20] += fz
    w[ep + 21] += nx + (ry * fz - rz * fy)
    w[ep + 22] += ny + (rz * fx - rx * fz)
    w[ep + 23] += nz + (rx * fy - ry * fx)


@_inline
def _rnea(fp, po, q, oq, v, ov, use_v, a, oa, use_a, gs, n, out, o, w, ow, rot=True):
    """out = D(q) a + C(q, v) v + gs G(q): recursive Newton-Euler in body frames.

    v (a) is read only when use_v (use_a) is true, so a NaN velocity array is
    never touched when it is not needed. Gravity enters as a base acceleration
    -gs g_vec. Scratch per body after E: omega, alpha, acc (origin), f, nn.
    rot=False: the rotations E at q are already in the scratch (mass_and_bias).
    """
    if rot:
        _joint_rotations(fp, po, q, oq, n, w, ow)
    gx = -gs * fp[po + 1]
    gy = -gs * fp[po + 2]
    gz = -gs * fp[po + 3]
    # forward pass: velocities and accelerations, base to tips
    for b in range(n):
        ob = po + HEADER + b * BODY
        e = ow + WB * b
        pm = _parent_motion(fp, ob, w, ow, gx, gy, gz)
        vi = v[ov + b] if use_v else 0.0
        ai = a[oa + b] if use_a else 0.0
        _body_motion(fp, ob, w, e, pm, vi, ai)
        _body_wrench(fp, ob, w, e)
    # backward pass: tips to base, joint torque = axis . moment, children add into parents
    for b in range(n - 1, -1, -1):
        ob = po + HEADER + b * BODY
        e = ow + WB * b
        tq = fp[ob + AXIS] * w[e + 21] + fp[ob + AXIS + 1] * w[e + 22] + fp[ob + AXIS + 2] * w[e + 23]
        if use_a:
            tq += fp[ob + ARMATURE] * a[oa + b]
        out[o + b] = tq
        p = int(fp[ob + PARENT])
        if p >= 0:
            _wrench_to_parent(fp, ob, w, e, ow + WB * p)


@jit
def coriolis(fp, po, q, oq, v, ov, n, out, o, w, ow):
    """out[o : o + n] = C(q, v) v (no gravity): RNEA with a = 0, g = 0."""
    _rnea(fp, po, q, oq, v, ov, True, v, ov, False, 0.0, n, out, o, w, ow)


@jit
def gravity(fp, po, q, oq, n, out, o, w, ow):
    """out[o : o + n] = G(q): RNEA with v = 0, a = 0 (v is never read)."""
    _rnea(fp, po, q, oq, q, oq, False, q, oq, False, 1.0, n, out, o, w, ow)


@jit
def nonlinear_effects(fp, po, q, oq, v, ov, n, out, o, w, ow):
    """out[o : o + n] = C(q, v) v + G(q) in one RNEA pass (Pinocchio's nonLinearEffects)."""
    _rnea(fp, po, q, oq, v, ov, True, v, ov, False, 1.0, n, out, o, w, ow)


@jit
def inverse_dynamics(fp, po, q, oq, v, ov, a, oa, n, out, o, w, ow):
    """out[o : o + n] = D(q) a + C(q, v) v + G(q) (RNEA; for checks and open-loop torques)."""
    _rnea(fp, po, q, oq, v, ov, True, a, oa, True, 1.0, n, out, o, w, ow)


@jit
def mass_matrix(fp, po, q, oq, n, M, oM, w, ow):
    """M[oM : oM + n * n] = D(q), row-major: composite rigid body algorithm."""
    _joint_rotations(fp, po, q, oq, n, w, ow)
    _crba(fp, po, n, M, oM, w, ow)


@_inline
def _same_bits(a, b):
    """a and b are the same float: equal, and of the same sign when zero (NaN: never)."""
    return a == b and (a != 0.0 or math.copysign(1.0, a) == math.copysign(1.0, b))


@_inline
def _same(a, oa, b, ob, k):
    """a[oa : oa + k] and b[ob : ob + k] hold the same floats (_same_bits)."""
    for i in range(k):
        if not _same_bits(a[oa + i], b[ob + i]):
            return False
    return True


@_inline
def _copy(src, os, dst, od, k):
    """dst[od : od + k] = src[os : os + k] (offsets, no views)."""
    for i in range(k):
        dst[od + i] = src[os + i]


@jit
def mass_and_bias(fp, po, q, oq, v, ov, n, M, oM, out, o, w, ow):
    """D(q) into M[oM:] (as mass_matrix) and C(q, v) v + G(q) into out[o:] (as
    nonlinear_effects), the joint rotations computed once for both: what a
    controller or the plant needs at one (q, v), in one pass each.

    The rotations and D are remembered after the scratch (w[ow + WB n:], memo_size)
    with the parameters and the q they belong to; a call with the same parameters
    and the same q (equal bits, sign of zero included) copies them instead of
    recomputing: the plant and a controller that sees the true q, and the
    finite-difference evaluations that perturb no q, share one CRBA. The memo is
    keyed on its contents only, so stale or uninitialised scratch is never
    mistaken for a result (any difference, a NaN included, recomputes), and the
    results are the same bits as without it.
    """
    mo = ow + WB * n  # memo: parameters, q, E (9 per body), D
    np_ = HEADER + BODY * n
    oqm = mo + np_
    oe = oqm + n
    om = oe + 9 * n
    if _same(q, oq, w, oqm, n) and _same(fp, po, w, mo, np_):
        for b in range(n):
            _copy(w, oe + 9 * b, w, ow + WB * b, 9)
        _copy(w, om, M, oM, n * n)
    else:
        _joint_rotations(fp, po, q, oq, n, w, ow)
        _crba(fp, po, n, M, oM, w, ow)  # reads E, writes the scratch after it
        _copy(fp, po, w, mo, np_)
        _copy(q, oq, w, oqm, n)
        for b in range(n):
            _copy(w, ow + WB * b, w, oe + 9 * b, 9)
        _copy(M, oM, w, om, n * n)
    _rnea(fp, po, q, oq, v, ov, True, v, ov, False, 1.0, n, out, o, w, ow, False)


@_inline
def _body_inertia(fp, ob, w, e):
    """Body b's own mass, first moment m c and rotational inertia about its origin
    Io = Ic + m (|c|^2 1 - c c^T) (row-major 3 x 3), into w[e + 9 : e + 22]."""
    m = fp[ob + MASS]
    cx = fp[ob + COM]
    cy = fp[ob + COM + 1]
    cz = fp[ob + COM + 2]
    w[e + 9] = m
    w[e + 10] = m * cx
    w[e + 11] = m * cy
    w[e + 12] = m * cz
    c2 = cx * cx + cy * cy + cz * cz
    I = e + 13
    w[I] = fp[ob + INERTIA] + m * (c2 - cx * cx)
    w[I + 1] = fp[ob + INERTIA + 1] - m * cx * cy
    w[I + 2] = fp[ob + INERTIA + 2] - m * cx * cz
    w[I + 4] = fp[ob + INERTIA + 3] + m * (c2 - cy * cy)
    w[I + 5] = fp[ob + INERTIA + 4] - m * cy * cz
    w[I + 8] = fp[ob + INERTIA + 5] + m * (c2 - cz * cz)
    w[I + 3] = w[I + 1]
    w[I + 6] = w[I + 2]
    w[I + 7] = w[I + 5]


@_inline
def _inertia_to_parent(fp, ob, w, e, ep):
    """Add body b's composite inertia into its parent's, moved by (E, r): mass; first
    moment m r + E h; Io_parent += E Io E^T + m (|r|^2 1 - r r^T) + 2 (r . h') 1
    - r h'^T - h' r^T, with h' = E h."""
    m = w[e + 9]
    rx = fp[ob + POS]
    ry = fp[ob + POS + 1]
    rz = fp[ob + POS + 2]
    # h' = E h (child's first moment about its origin, parent axes)
    hx = w[e] * w[e + 10] + w[e + 1] * w[e + 11] + w[e + 2] * w[e + 12]
    hy = w[e + 3] * w[e + 10] + w[e + 4] * w[e + 11] + w[e + 5] * w[e + 12]
    hz = w[e + 6] * w[e + 10] + w[e + 7] * w[e + 11] + w[e + 8] * w[e + 12]
    w[ep + 9] += m
    w[ep + 10] += m * rx + hx
    w[ep + 11] += m * ry + hy
    w[ep + 12] += m * rz + hz
    I = e + 13
    Ip = ep + 13
    rr = rx * rx + ry * ry + rz * rz
    rh = rx * hx + ry * hy + rz * hz
    for i in range(3):
        for j in range(3):
            s = 0.0
            for k in range(3):
                t = 0.0
                for l in range(3):
                    t += w[I + 3 * k + l] * w[e + 3 * j + l]
                s += w[e + 3 * i + k] * t
            w[Ip + 3 * i + j] += s
    r = (rx, ry, rz)
    h = (hx, hy, hz)
    for i in range(3):
        for j in range(3):
            s = -m * r[i] * r[j] - r[i] * h[j] - h[i] * r[j]
            if i == j:
                s += m * rr + 2.0 * rh
            w[Ip + 3 * i + j] += s


@_inline
def _mass_column(fp, po, n, M, oM, w, ow, b):
    """Row and column b of D: the composite body b turning about its axis exerts
    (f, nn) = (a x h, Io a); carried to each ancestor j it gives D[b, j] = axis_j . nn."""
    ob = po + HEADER + b * BODY
    e = ow + WB * b
    ax = fp[ob + AXIS]
    ay = fp[ob + AXIS + 1]
    az = fp[ob + AXIS + 2]
    I = e + 13
    fx = ay * w[e + 12] - az * w[e + 11]
    fy = az * w[e + 10] - ax * w[e + 12]
    fz = ax * w[e + 11] - ay * w[e + 10]
    nx = w[I] * ax + w[I + 1] * ay + w[I + 2] * az
    ny = w[I + 3] * ax + w[I + 4] * ay + w[I + 5] * az
    nz = w[I + 6] * ax + w[I + 7] * ay + w[I + 8] * az
    M[oM + b * n + b] = ax * nx + ay * ny + az * nz + fp[ob + ARMATURE]
    j = b
    oj = ob
    p = int(fp[oj + PARENT])
    while p >= 0:
        ej = ow + WB * j
        rx = fp[oj + POS]
        ry = fp[oj + POS + 1]
        rz = fp[oj + POS + 2]
        gx = w[ej] * fx + w[ej + 1] * fy + w[ej + 2] * fz
        gy = w[ej + 3] * fx + w[ej + 4] * fy + w[ej + 5] * fz
        gz = w[ej + 6] * fx + w[ej + 7] * fy + w[ej + 8] * fz
        mx = w[ej] * nx + w[ej + 1] * ny + w[ej + 2] * nz + (ry * gz - rz * gy)
        my = w[ej + 3] * nx + w[ej + 4] * ny + w[ej + 5] * nz + (rz * gx - rx * gz)
        mz = w[ej + 6] * nx + w[ej + 7] * ny + w[ej + 8] * nz + (rx * gy - ry * gx)
        fx, fy, fz = gx, gy, gz
        nx, ny, nz = mx, my, mz
        j = p
        oj = po + HEADER + j * BODY
        val = fp[oj + AXIS] * nx + fp[oj + AXIS + 1] * ny + fp[oj + AXIS + 2] * nz
        M[oM + b * n + j] = val
        M[oM + j * n + b] = val
        p = int(fp[oj + PARENT])


@_inline
def _crba(fp, po, n, M, oM, w, ow):
    """The composite rigid body algorithm on the rotations E already in the scratch.

    Per body, after E: composite mass, first moment h = sum m c and rotational
    inertia Io about the body origin (row-major 3 x 3), all in the body frame.
    """
    for b in range(n):
        _body_inertia(fp, po + HEADER + b * BODY, w, ow + WB * b)
    for i in range(n * n):
        M[oM + i] = 0.0
    # composite inertias, tips to base: parent += child moved by (E, r)
    for b in range(n - 1, -1, -1):
        ob = po + HEADER + b * BODY
        p = int(fp[ob + PARENT])
        if p >= 0:
            _inertia_to_parent(fp, ob, w, ow + WB * b, ow + WB * p)
    for b in range(n):
        _mass_column(fp, po, n, M, oM, w, ow, b)


@jit
def kinetic_potential(fp, po, q, v, n, w):
    """(0.5 v^T D(q) v, potential energy -sum m g_vec . c) of the rigid arm (checks, not hot).

    q, v are length-n arrays; w holds work_size(n) + n * n floats.
    """
    o_m = WB * n
    mass_matrix(fp, po, q, 0, n, w, o_m, w, 0)
    kin = 0.0
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += w[o_m + i * n + j] * v[j]
        kin += 0.5 * v[i] * s
    # forward kinematics: R0 (9) and origin P (3) per body at w[WB b + 9 :]
    _joint_rotations(fp, po, q, 0, n, w, 0)
    pot = 0.0
    for b in range(n):
        ob = po + HEADER + b * BODY
        e = WB * b
        R = e + 9
        P = e + 18
        p = int(fp[ob + PARENT])
        if p < 0:
            for k in range(9):
                w[R + k] = w[e + k]
            for k in range(3):
                w[P + k] = fp[ob + POS + k]
        else:
            Rp = WB * p + 9
            Pp = WB * p + 18
            for i in range(3):
                s = 0.0
                for k in range(3):
                    s += w[Rp + 3 * i + k] * fp[ob + POS + k]
                w[P + i] = w[Pp + i] + s
                for j in range(3):
                    s = 0.0
                    for k in range(3):
                        s += w[Rp + 3 * i + k] * w[e + 3 * k + j]
                    w[R + 3 * i + j] = s
        m = fp[ob + MASS]
        for i in range(3):
            ci = w[P + i]
            for k in range(3):
                ci += w[R + 3 * i + k] * fp[ob + COM + k]
            pot -= m * fp[po + 1 + i] * ci
    return kin, pot
