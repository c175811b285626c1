"""``ros34pw2``: the linearly implicit Rosenbrock-W method ROS34PW2 of Rang &
Angermann (2005), "New Rosenbrock W-methods of order 3 for partial differential
algebraic equations of index 1", BIT 45, 761-787: 4 stages, order 3 with an
embedded order-2 error estimate, L-stable, stiffly accurate, and a W-method
(its order does not need the exact Jacobian), so one finite-difference Jacobian
is reused over several steps; only the small LU of I/(h gamma) - J is redone
when h changes. Implemented in the transformed form of Hairer & Wanner,
Solving ODEs II, IV.7 (no Jacobian-vector products). The problem is stiff
(filter time constants 1 ms, observer gains up to ~1e4): explicit dopri5 is
stability-limited to h ~ 2.5e-4, this method takes steps of several ms. Output
times are filled by the method's order-3 dense output (coefficients from PETSc's
TSROSWRA34PW2), so steps do not have to land on the output grid; they do land
on the sample instants TS (the step restarts there).

The trailing states coupled to the others only through the Jacobian's diagonal
(the RBF weights) are solved through a Schur complement (_w_solve).

The method runs on the solvers' adaptive loop (fjrun.solvers.common.adaptive):
its trial step is a Jacobian when one is due (_refresh_jacobian), the factors of
W when h changed (_factor_w) and the stages (_ros_stages); then its dense output,
the derivative at the accepted state and Gustafsson's controller, each a kernel
over its record (RosWork).

The finite-difference Jacobian is dense (nx + 1 evaluations) or, for a sparse
one, coloured (Curtis, Powell & Reid 1974): columns that share no row are
perturbed together, one evaluation per colour (_fd_jacobian). The pattern is
read off the dense Jacobians (non-zeros seen at any of them); a W-method keeps
its order with any matrix, so an entry the pattern misses costs steps, never
accuracy.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np

from fjrun import _jit
from fjrun._jit import jit
from fjrun.blocks.borrow import borrow
from fjrun.blocks.layout import IT_NW, IT_NY
from fjrun.blocks.loop import closed_loop
from fjrun.solvers.common import (
    STATUS_TEXT,  # noqa: F401 - re-exported
    adaptive,
    loop_scratch,
    part,
)

# ------------------------------------------------------------------ ROS34PW2
# Tableau in the standard form (HW IV.7 (7.4)): alpha (A), gamma (GAMMA, with
# the diagonal gamma), weights b and embedded b^, and the dense output
# polynomials y(t + s h) = y + sum_i (sum_p BINT[i, p] s^(p+1)) k_i.
_GD = 4.3586652150845900e-01
_A = np.array([
    [0.0, 0.0, 0.0, 0.0],
    [8.7173304301691801e-01, 0.0, 0.0, 0.0],
    [8.4457060015369423e-01, -1.1299064236484185e-01, 0.0, 0.0],
    [0.0, 0.0, 1.0, 0.0],
])
_GAMMA = np.array([
    [_GD, 0.0, 0.0, 0.0],
    [-8.7173304301691801e-01, _GD, 0.0, 0.0],
    [-9.0338057013044082e-01, 5.4180672388095326e-02, _GD, 0.0],
    [2.4212380706095346e-01, -1.2232505839045147e00, 5.4526025533510214e-01, _GD],
])
_B = np.array([2.4212380706095346e-01, -1.2232505839045147e00, 1.5452602553351020e00,
               4.3586652150845900e-01])
_BHAT = np.array([3.7810903145819369e-01, -9.6042292212423178e-02, 5.0000000000000000e-01,
                  2.1793326075422950e-01])
_BINT = np.array([
    [1.0564298455794094, -1.3864882699759573, 0.5721822314575016],
    [2.296429974281067, -8.262611700275677, 4.742931142090097],
    [-1.307599564525376, 7.250979895056055, -4.398120075195578],
    [-1.045260255335102, 2.398120075195581, -0.9169932983520199],
])
# transformed form, u_i = sum_j gamma_ij k_j (HW IV.7 (7.25)):
#   (I / (h gamma) - J) u_i = f(t + alpha_i h, y + sum_j RA_ij u_j) + sum_j RC_ij u_j / h
#                             + gamma_i h df/dt
#   y1 = y + sum_j RM_j u_j,   error = sum_j RE_j u_j
_GINV = np.linalg.inv(_GAMMA)
RA = np.ascontiguousarray(_A @ _GINV)
RC = np.ascontiguousarray(np.diag(1.0 / np.diag(_GAMMA)) - _GINV)
RM = np.ascontiguousarray(_B @ _GINV)
RE = np.ascontiguousarray((_B - _BHAT) @ _GINV)
RALPHA = np.ascontiguousarray(_A.sum(axis=1))
RGAMMA = np.ascontiguousarray(_GAMMA.sum(axis=1))
RD = np.ascontiguousarray(_GINV.T @ _BINT)  # dense output on u: y + sum_j (sum_p RD_jp s^(p+1)) u_j
RSTAGES = 4
FACMAX = 2.0  # largest step growth
REFRESH_AGE = 5  # a rejected step refreshes a Jacobian at least this many steps old
SAFE = 0.9  # step size safety factor
# Schur complements of this order and above are solved by columns on transposed
# factors (_lu_factor_t, _lu_solve_t: vectorised, 4-5x faster at order 77, the
# Panda's); smaller ones by rows, as before (_lu_solve: the paper's single-link runs
# and the two- and three-link arms keep their bits)
LARGE_M = 40
HOLD_LO = 0.9  # proposed step ratios in [HOLD_LO, hold] keep h (and the LU)
# Jacobian modes (sim.jacobian): dense always; coloured after the first (dense) one;
# structured: coloured, with the rank-one column groups (GROUP_* below) each taken as
# one column; auto: structured where the plain colouring takes at most half the
# states, else dense
JAC_DENSE, JAC_COLOURED, JAC_AUTO, JAC_STRUCTURED = 0, 1, 2, 3
JAC_MODES = {"dense": JAC_DENSE, "coloured": JAC_COLOURED, "auto": JAC_AUTO,
             "structured": JAC_STRUCTURED}
# a rank-one column group (a row of the groups table): `count` states at x[first],
# x[first + stride], ..., on which f depends only through one sum
# s = sum_k c_k x[first + k stride] (and each through its own rate), the coefficients
# c_k left in the loop's scratch at w[coef + k] by an evaluation at (t, x): an RBF
# network's output W^T psi for one joint, c = psi (fjrun.blocks.controllers.proposed)
GROUP_FIRST, GROUP_COUNT, GROUP_STRIDE, GROUP_COEF = 0, 1, 2, 3
GROUP_COLS = 4
# coloured: every 8th Jacobian is dense and widens the pattern; a dense one that finds
# no new entry doubles the interval, up to every 32nd (one that does resets it)
PATTERN_EVERY = 8
PATTERN_EVERY_MAX = 32


@jit
def _lu_factor(A, piv, n):
    """In-place LU with partial pivoting of A[:n, :n]; False if singular."""
    un = np.uint64(n)
    for c in range(n):
        p = c
        big = abs(A[c, c])
        for i in range(c + 1, n):
            if abs(A[i, c]) > big:
                big = abs(A[i, c])
                p = i
        piv[c] = p
        if big == 0.0 or not math.isfinite(big):
            return False
        if p != c:
            for j in range(n):
                A[c, j], A[p, j] = A[p, j], A[c, j]
        inv = 1.0 / A[c, c]
        for i in range(c + 1, n):
            f = A[i, c] * inv
            A[i, c] = f
            if f != 0.0:
                # unsigned index: numba emits no negative-index wraparound, so the
                # row update is vectorised (the same operations: the same bits)
                for j in range(np.uint64(c + 1), un):
                    A[i, j] -= f * A[c, j]
    return True


@jit
def _lu_factor_t(A, piv, n):
    """_lu_factor, then the n x n block transposed in place (for _lu_solve_t): row j
    then holds column j of L (right of the diagonal) and of U (up to it)."""
    if not _lu_factor(A, piv, n):
        return False
    for i in range(n):
        for j in range(i + 1, n):
            A[i, j], A[j, i] = A[j, i], A[i, j]
    return True


@jit
def _permute(piv, b, s, n):
    """b[s, :n] <- P b[s, :n]: the row interchanges of _lu_factor, in order."""
    for c in range(n):
        p = piv[c]
        if p != c:
            b[s, c], b[s, p] = b[s, p], b[s, c]


@jit
def _lu_solve_t(F, piv, b, s, n):
    """b[s, :n] <- A^-1 b[s, :n] for the factors of _lu_factor_t (P A = L U): the
    substitutions by columns of L and U, which are rows of F: each inner loop an
    independent update over one contiguous row, vectorised. (_lu_solve goes by
    rows, each row one chain of dependent additions: at order 77 that took 13-19 us
    per solve on a 2 GHz Xeon, a third of a Panda run; this takes about 3 us.)"""
    _permute(piv, b, s, n)
    un = np.uint64(n)
    for j in range(n):  # L z = P b, L unit lower: column j of L is F[j, j + 1:]
        z = b[s, j]
        for i in range(np.uint64(j + 1), un):
            b[s, i] -= F[j, i] * z
    for j in range(n - 1, -1, -1):  # U x = z: column j of U is F[j, :j + 1]
        x = b[s, j] / F[j, j]
        b[s, j] = x
        for i in range(np.uint64(j)):
            b[s, i] -= F[j, i] * x


@jit
def _lu_solve(A, piv, b, s, n):
    """b[s, :n] <- A[:n, :n]^-1 b[s, :n] for the factors of _lu_factor."""
    _permute(piv, b, s, n)
    for i in range(1, n):
        acc = b[s, i]
        for j in range(i):
            acc -= A[i, j] * b[s, j]
        b[s, i] = acc
    for i in range(n - 1, -1, -1):
        acc = b[s, i]
        for j in range(i + 1, n):
            acc -= A[i, j] * b[s, j]
        b[s, i] = acc / A[i, i]


@jit
def _w_solve(LU, piv, Jm, dinv, m, sp, b, s):
    """b[s] <- W^-1 b[s], W = I / (h gamma) - J split as [[A, B], [C, diag(d)]] at m.

    The trailing states m: (here the RBF weights) are coupled to each other only
    through the diagonal, so W is solved through the Schur complement
    S = A - B diag(d)^-1 C (factored in LU[:m, :m]) instead of a full LU. The
    blocks B = -J[:m, m:] and C = -J[m:, :m] are mostly zero (a weight enters a
    few rows; a weight's rate depends on a few states): their non-zeros are
    listed in sp (:func:`_block_pattern`), and the sums run over them in order.
    """
    nx = Jm.shape[0]
    for l in range(m, nx):
        b[s, l] *= dinv[l]  # g' = d^-1 g
    ob = sp[0]
    for i in range(m):
        acc = b[s, i]
        for p in range(sp[ob + i], sp[ob + i + 1]):
            l = sp[p]
            acc += Jm[i, l] * b[s, l]  # f - B g' with B = -J[:m, m:]
        b[s, i] = acc
    if m >= LARGE_M:
        _lu_solve_t(LU, piv, b, s, m)
    else:
        _lu_solve(LU, piv, b, s, m)
    oc = sp[1]
    for l in range(m, nx):
        acc = 0.0
        for p in range(sp[oc + l - m], sp[oc + l - m + 1]):
            j = sp[p]
            acc += Jm[l, j] * b[s, j]  # C = -J[m:, :m]
        b[s, l] += acc * dinv[l]  # v = d^-1 (g - C u) = g' + d^-1 J[m:, :m] u


@jit
def _block_pattern(Jm, m, sp):
    """The non-zeros of J[:m, m:] and J[m:, :m], row by row, into sp (CSR):
    sp[0], sp[1] the offsets of the two row-pointer arrays (m + 1 and nx - m + 1
    entries), column indices from sp[2]. Zeros skipped in _w_solve's sums change
    nothing: they add 0 * finite."""
    nx = Jm.shape[0]
    nb = 0
    for i in range(m):
        for l in range(m, nx):
            if Jm[i, l] != 0.0:
                nb += 1
    nc = 0
    for l in range(m, nx):
        for j in range(m):
            if Jm[l, j] != 0.0:
                nc += 1
    ob = 2 + nb + nc
    oc = ob + m + 1
    sp[0] = ob
    sp[1] = oc
    p = 2
    for i in range(m):
        sp[ob + i] = p
        for l in range(m, nx):
            if Jm[i, l] != 0.0:
                sp[p] = l
                p += 1
    sp[ob + m] = p
    for l in range(m, nx):
        sp[oc + l - m] = p
        for j in range(m):
            if Jm[l, j] != 0.0:
                sp[p] = j
                p += 1
    sp[oc + nx - m] = p


@jit
def _group_of(groups, nx, grp):
    """grp[j] = the rank-one group (row of the groups table) of column j; -1: none."""
    for j in range(nx):
        grp[j] = -1
    for g in range(groups.shape[0]):
        for k in range(groups[g, GROUP_COUNT]):
            grp[groups[g, GROUP_FIRST] + k * groups[g, GROUP_STRIDE]] = g


@jit
def _group_pattern(pat, grp, groups):
    """Give every column of a rank-one group the rows of all of them, outside the
    group's own rows (its columns are multiples of one vector there, whatever a
    coefficient that was 0 at a dense Jacobian hid); within them, the diagonal only."""
    nx = pat.shape[0]
    for g in range(groups.shape[0]):
        first, count, stride = groups[g, GROUP_FIRST], groups[g, GROUP_COUNT], groups[g, GROUP_STRIDE]
        for i in range(nx):
            if grp[i] == g:
                continue
            hit = False
            for k in range(count):
                if pat[i, first + k * stride] != 0:
                    hit = True
                    break
            if hit:
                for k in range(count):
                    pat[i, first + k * stride] = 1


@jit
def _colour(pat, used, rows, cc, grp, groups, grouped):
    """Greedy colouring of the columns of the pattern pat (nx x nx, non-zero where the
    Jacobian is), largest first: each unit, from the fullest, takes the first colour with
    no unit sharing a row with it (used[c, i]: row i is taken in colour c). A unit is a
    column, or (grouped) a rank-one group (grp, groups: _group_of) with the rows of all
    its columns, which then share one colour. Columns of one colour are perturbed
    together. Writes cc = [colour (nx), group pointers (ncolours + 1), the columns by
    colour (nx)]; returns the number of colours."""
    nx = pat.shape[0]
    ng = groups.shape[0] if grouped else 0
    mark = np.full(nx, -1, dtype=np.int64)
    order = _fullest_first(pat, groups, ng, mark)
    ncol = 0
    for u in order:
        nr = 0
        if u < nx:
            if ng > 0 and grp[u] >= 0:
                continue  # coloured with its group
            for i in range(nx):
                if pat[i, u] != 0:
                    rows[nr] = i
                    nr += 1
        else:
            g = u - nx
            for k in range(groups[g, GROUP_COUNT]):
                j = groups[g, GROUP_FIRST] + k * groups[g, GROUP_STRIDE]
                for i in range(nx):
                    if pat[i, j] != 0 and mark[i] != u:
                        mark[i] = u
                        rows[nr] = i
                        nr += 1
        c = _free_colour(used, rows, nr, ncol)
        if c == ncol:
            for i in range(nx):
                used[c, i] = 0
            ncol += 1
        for p in range(nr):
            used[c, rows[p]] = 1
        if u < nx:
            cc[u] = c
        else:
            g = u - nx
            for k in range(groups[g, GROUP_COUNT]):
                cc[groups[g, GROUP_FIRST] + k * groups[g, GROUP_STRIDE]] = c
    _colour_lists(cc, nx, ncol)
    return ncol


@jit(inline=True)
def _fullest_first(pat, groups, ng, mark):
    """_colour's units (the nx columns, then ng rank-one groups) in the order it takes
    them: by the rows each touches, the fullest first, ties in order (a stable
    insertion sort: what np.argsort(-rows, kind="mergesort") gives, without compiling
    numba's sort). A group's column counts nothing: it is coloured with its group.
    mark: nx ints of scratch, left at -1."""
    nx = pat.shape[0]
    nnz = np.zeros(nx + ng, dtype=np.int64)
    for i in range(nx):
        for j in range(nx):
            if pat[i, j] != 0:
                nnz[j] -= 1
    for g in range(ng):  # a group's count: its rows (a column of it counts nothing)
        for k in range(groups[g, GROUP_COUNT]):
            j = groups[g, GROUP_FIRST] + k * groups[g, GROUP_STRIDE]
            nnz[j] = 1
            for i in range(nx):
                if pat[i, j] != 0 and mark[i] != g:
                    mark[i] = g
                    nnz[nx + g] -= 1
    for i in range(nx):
        mark[i] = -1
    nu = nx + ng
    order = np.empty(nu, dtype=np.int64)
    for k in range(nu):
        key = nnz[k]
        j = k
        while j > 0 and nnz[order[j - 1]] > key:
            order[j] = order[j - 1]
            j -= 1
        order[j] = k
    return order


@jit(inline=True)
def _free_colour(used, rows, nr, ncol):
    """The first of the ncol colours none of rows[:nr] is taken in (ncol: none is)."""
    c = 0
    while c < ncol:
        clash = False
        for p in range(nr):
            if used[c, rows[p]] != 0:
                clash = True
                break
        if not clash:
            break
        c += 1
    return c


@jit(inline=True)
def _colour_lists(cc, nx, ncol):
    """From the colours cc[:nx], the columns by colour: pointers cc[nx : nx + ncol + 1],
    then the columns of each colour, in order."""
    gp = nx
    for c in range(ncol + 1):
        cc[gp + c] = 0
    for j in range(nx):
        cc[gp + cc[j] + 1] += 1
    for c in range(ncol):
        cc[gp + c + 1] += cc[gp + c]
    g = gp + ncol + 1
    for c in range(ncol):
        k = 0
        for j in range(nx):
            if cc[j] == c:
                cc[g + cc[gp + c] + k] = j
                k += 1


@jit(inline=True)
def _perturb(x, xs, j):
    """xs[j] = x[j] + sqrt(eps max(1e-5, |x[j]|)); returns the step as represented,
    xs[j] - x[j] (the finite difference divides by it)."""
    xs[j] = x[j] + math.sqrt(2.220446049250313e-16 * max(1e-5, abs(x[j])))
    return xs[j] - x[j]


@jit
def _fd_jacobian(t, x, f0, xs, fs, dcol, Jm, pat, ncol, cc, grp, groups, coef, gsum, y, w,
                 it, fp):
    """J = df/dx at (t, x) by forward differences into Jm; f0 = f(t, x). ncol = 0:
    dense (one evaluation per column); else by the colouring cc of _colour, entries
    outside the pattern pat set to 0, and the columns of each rank-one group in groups
    (grp: _group_of; none: groups has no rows) from one evaluation that perturbs them
    all: df = (sum_k c_k dx_k) v, so column k is c_k v outside the group's rows and its
    own rate's difference quotient on its diagonal. Returns the evaluations made."""
    nx = x.shape[0]
    for j in range(nx):
        xs[j] = x[j]
    if ncol == 0:
        for j in range(nx):
            dj = _perturb(x, xs, j)
            closed_loop(t, xs, fs, y, w, it, fp)
            for i in range(nx):
                Jm[i, j] = (fs[i] - f0[i]) / dj
            xs[j] = x[j]
        return nx
    nev = ncol
    ng = groups.shape[0]
    if ng > 0:  # the groups' coefficients at (t, x), left in the scratch
        closed_loop(t, x, fs, y, w, it, fp)
        nev += 1
        for g in range(ng):
            for k in range(groups[g, GROUP_COUNT]):
                coef[groups[g, GROUP_FIRST] + k * groups[g, GROUP_STRIDE]] = w[
                    groups[g, GROUP_COEF] + k]
    gp = nx
    g0 = gp + ncol + 1
    for c in range(ncol):
        for p in range(cc[gp + c], cc[gp + c + 1]):
            j = cc[g0 + p]
            dcol[j] = _perturb(x, xs, j)
        closed_loop(t, xs, fs, y, w, it, fp)
        if ng > 0:
            for p in range(cc[gp + c], cc[gp + c + 1]):
                g = grp[cc[g0 + p]]
                if g >= 0:
                    gsum[g] = 0.0
            for p in range(cc[gp + c], cc[gp + c + 1]):
                j = cc[g0 + p]
                if grp[j] >= 0:
                    gsum[grp[j]] += coef[j] * dcol[j]
        for p in range(cc[gp + c], cc[gp + c + 1]):
            j = cc[g0 + p]
            g = grp[j] if ng > 0 else -1
            if g < 0:
                for i in range(nx):
                    Jm[i, j] = (fs[i] - f0[i]) / dcol[j] if pat[i, j] != 0 else 0.0
            else:
                sg = gsum[g]
                for i in range(nx):
                    if pat[i, j] == 0:
                        Jm[i, j] = 0.0
                    elif grp[i] == g:
                        Jm[i, j] = (fs[i] - f0[i]) / dcol[j] if i == j else 0.0
                    else:
                        Jm[i, j] = coef[j] * ((fs[i] - f0[i]) / sg) if sg != 0.0 else 0.0
            xs[j] = x[j]
    return nev


@jit
def _widen_pattern(Jm, pat):
    """pat |= (Jm != 0); True if it gained an entry."""
    nx = Jm.shape[0]
    grew = False
    for i in range(nx):
        for j in range(nx):
            if Jm[i, j] != 0.0 and pat[i, j] == 0:
                pat[i, j] = 1
                grew = True
    return grew


# ------------------------------------------------------------------ on the driver

RosWork = namedtuple("RosWork", [
    "xs", "fs", "ft", "dinv", "dcol",  # vectors: stage argument and value, df/dt, W's d^-1
    "Jm", "LU", "U", "EF",  # J, W's factors, the stages u_i, the error estimate (one row)
    "piv", "sp",  # the LU's pivots, the coupling blocks' pattern (_block_pattern)
    "pat", "gpat", "used", "cc", "rows", "grp", "groups", "coef", "gsum",  # the colouring
    "jac_age", "hold", "jac_mode",  # settings (ros34pw2)
    "st", "sf",  # state between steps: ints (S_*) and floats (F_*)
])
RosWork.__doc__ = """The adaptive driver's record of ros34pw2: its work arrays (allocated in
:func:`ros34pw2`), settings and the state its kernels keep from step to step."""

# RosWork.st: the Jacobian's age in accepted steps, whether it is this step's, the
# Schur split m (_w_solve), the current colouring's colours (0: dense), coloured
# Jacobians since the last dense one, a dense one every this many, whether colouring
# is on, whether the colouring takes the groups (its pattern gpat), whether the last
# step was rejected, and the counts of Jacobians, LU factorisations and dense Jacobians
(S_AGE, S_FRESH, S_M, S_NCOL, S_SINCE_DENSE, S_EVERY, S_COLOURING, S_GROUPED, S_REJECTED,
 S_NJEV, S_NLU, S_NDENSE) = range(12)
# RosWork.sf: the step size of the LU factors (< 0: none), the last accepted step and its
# error (Gustafsson's controller)
F_LU_H, F_HACC, F_ERRACC = range(3)
Q = 1.0 / 3.0  # 1 / (embedded order + 1)
_EPS = 2.220446049250313e-16


def ros34pw2(x0, T, TS, rtol, atol, max_step, bound, max_steps, jac_age, hold, jac_mode,
             groups, it, fp):
    """Integrate from T[0] with x(T[0]) = x0; returns (X, status, t_fail, stats).

    The workspace is allocated here, in Python (numpy), and the compiled code
    (:func:`_ros34pw2` and the kernels it gives the driver) allocates nothing but its
    statistics: numba then compiles no multi-dimensional allocation, which took a
    fifth of the solver's compile time.

    atol: the absolute tolerance of each state (nx). groups: the loop's rank-one
    column groups (GROUP_COLS ints a row; no rows: none), used by the structured
    and auto Jacobians.
    stats = [nfev, naccept, nreject, njev, nlu, ncolours, ndense] (ncolours 0: every
    Jacobian dense; ndense: the dense ones). The Jacobian (finite differences, with df/dt; dense or
    coloured by ``jac_mode``, JAC_MODES) is refreshed every ``jac_age`` accepted
    steps and after a rejected step taken with an older one. Step size: Gustafsson's
    predictive controller (as in Hairer's RODAS); a proposed growth by a factor
    in [1, hold] keeps h, so that the LU of I/(h gamma) - J is reused too.
    """
    nx = x0.shape[0]
    X = np.full((T.shape[0], nx), np.nan)
    X[0] = x0
    buf = np.empty(it[IT_NY] + it[IT_NW] + 8 * nx)
    mats = np.empty((2 * nx + RSTAGES + 1, nx))
    piv = np.empty(nx, dtype=np.int64)  # the LU's pivots (_lu_factor)
    # the non-zero pattern of the blocks coupling the trailing states (_block_pattern);
    # 2 m (nx - m) <= nx^2 / 2 column indices for any m
    sp = np.empty(2 + nx * nx // 2 + 2 * nx + 4, dtype=np.int64)
    # the Jacobian's pattern, the colouring's scratch and its groups (_colour)
    ncp = nx if jac_mode != JAC_DENSE else 0
    pat = np.zeros((ncp, ncp), dtype=np.uint8)
    used = np.empty((ncp, ncp), dtype=np.uint8)
    cc = np.empty(4 * ncp + 1, dtype=np.int64)
    # rank-one column groups (structured, auto): each column's group, its coefficient
    # and each group's sum (_fd_jacobian)
    use = jac_mode == JAC_STRUCTURED or jac_mode == JAC_AUTO
    gr = groups if use else groups[:0]
    grp = np.empty(nx, dtype=np.int64)
    _group_of(gr, nx, grp)
    coef = np.zeros(nx)
    gsum = np.zeros(max(1, gr.shape[0]))
    # the pattern with each group's rows given to all its columns (_group_pattern)
    gpat = np.zeros((ncp, ncp), dtype=np.uint8) if gr.shape[0] > 0 else pat
    st = np.zeros(S_NDENSE + 1, dtype=np.int64)
    st[S_AGE] = jac_age  # forces a Jacobian on the first step
    st[S_M] = nx
    st[S_EVERY] = PATTERN_EVERY
    st[S_COLOURING] = jac_mode != JAC_DENSE
    sf = np.array([-1.0, 0.0, 1.0])  # F_LU_H, F_HACC, F_ERRACC
    status, t_fail, stats = _ros34pw2(X, buf, mats, piv, sp, pat, gpat, used, cc, grp, gr, coef,
                                      gsum, st, sf, x0, T, TS, rtol, atol, max_step, bound,
                                      max_steps, jac_age, hold, jac_mode, it, fp)
    return X, status, t_fail, stats


@jit
def _ros34pw2(X, buf, mats, piv, sp, pat, gpat, used, cc, grp, groups, coef, gsum, st, sf, x0,
              T, TS, rtol, atol, max_step, bound, max_steps, jac_age, hold, jac_mode, it, fp):
    """The adaptive driver (:func:`fjrun.solvers.common.adaptive`) on borrowed views of
    ros34pw2's arrays, with its kernels: _ros_step, _dense_output, _ros_advance,
    _ros_accepted, _ros_rejected."""
    nx = x0.shape[0]
    y, w, o = loop_scratch(buf, it)
    x = part(buf, o, nx)
    xs = part(buf, o + nx, nx)
    xn = part(buf, o + 2 * nx, nx)
    f0 = part(buf, o + 3 * nx, nx)
    fs = part(buf, o + 4 * nx, nx)
    ft = part(buf, o + 5 * nx, nx)
    dinv = part(buf, o + 6 * nx, nx)
    dcol = part(buf, o + 7 * nx, nx)
    for i in range(nx):
        x[i] = x0[i]
    EF = borrow(mats[2 * nx + RSTAGES : 2 * nx + RSTAGES + 1])
    cc = borrow(cc)
    rows = cc[3 * nx + 1:] if jac_mode != JAC_DENSE else cc  # _colour's scratch
    work = RosWork(xs, fs, ft, dinv, dcol, borrow(mats[0:nx]), borrow(mats[nx : 2 * nx]),
                   borrow(mats[2 * nx : 2 * nx + RSTAGES]), EF, borrow(piv), borrow(sp),
                   borrow(pat), borrow(gpat), borrow(used), cc, rows, borrow(grp),
                   borrow(groups), borrow(coef), borrow(gsum), jac_age, hold, jac_mode,
                   borrow(st), borrow(sf))
    it, fp = borrow(it), borrow(fp)
    status, t, nfev, naccept, nreject = adaptive(
        X, x, xn, f0, EF[0], T, TS, rtol, atol, max_step, bound, max_steps, y, w, it, fp,
        _ros_step, _dense_output, _ros_advance, _ros_accepted, _ros_rejected, False, work)
    return status, t, np.array([nfev, naccept, nreject, st[S_NJEV], st[S_NLU], st[S_NCOL],
                                st[S_NDENSE]])


@jit(inline=True)
def _ros_step(t, h, t_new, x, xn, f0, e, y, w, it, fp, work):
    """The driver's step: a Jacobian when it is due (_refresh_jacobian), the factors of
    W when h changed (_factor_w), then the stages (_ros_stages; e is work.EF[0])."""
    nev = 0
    if work.st[S_AGE] >= work.jac_age:
        nev += _refresh_jacobian(t, x, f0, y, w, it, fp, work)
    ok = True
    if h != work.sf[F_LU_H]:
        ok = _factor_w(h, work)
    if ok:
        nev += _ros_stages(t, h, x, xn, f0, y, w, it, fp, work)
    return ok, nev


@jit(inline=True)
def _refresh_jacobian(t, x, f0, y, w, it, fp, work):
    """J = df/dx and df/dt at (t, x) by finite differences (f0 = f(t, x)), the Schur
    split m and its blocks' pattern; returns the evaluations made. Coloured Jacobians
    use the pattern of the dense ones, a dense one every st[S_EVERY] (_recolour)."""
    st = work.st
    ncol = st[S_NCOL]
    dense = ncol == 0 or st[S_SINCE_DENSE] >= st[S_EVERY] - 1
    grouped = st[S_GROUPED] != 0
    jpat = work.gpat if grouped else work.pat
    jgroups = work.groups if grouped else work.groups[:0]
    nev = _fd_jacobian(t, x, f0, work.xs, work.fs, work.dcol, work.Jm, jpat, 0 if dense else ncol,
                       work.cc, work.grp, jgroups, work.coef, work.gsum, y, w, it, fp)
    if dense:
        st[S_SINCE_DENSE] = 0
        st[S_NDENSE] += 1
        _recolour(work)
    else:
        st[S_SINCE_DENSE] += 1
    dt = math.sqrt(_EPS * max(1e-5, abs(t)))
    fs, ft = work.fs, work.ft
    closed_loop(t + dt, x, fs, y, w, it, fp)
    for i in range(x.shape[0]):
        ft[i] = (fs[i] - f0[i]) / dt
    st[S_NJEV] += 1
    m = _schur_split(work.Jm)
    st[S_M] = m
    _block_pattern(work.Jm, m, work.sp)
    st[S_AGE] = 0
    st[S_FRESH] = 1
    work.sf[F_LU_H] = -1.0
    return nev + 1


@jit(inline=True)
def _recolour(work):
    """After a dense Jacobian (colouring on): widen the pattern by it; if it grew (or
    there is no colouring yet) colour afresh, the groups' columns together where there
    are groups; auto turns colouring off for good where it takes over half the states.
    A dense Jacobian that found nothing new doubles the interval to the next one."""
    st = work.st
    nx = work.Jm.shape[0]
    colouring = st[S_COLOURING] != 0
    grew = colouring and _widen_pattern(work.Jm, work.pat)
    ncol = st[S_NCOL]
    if grew:
        st[S_EVERY] = PATTERN_EVERY
    elif ncol > 0:
        st[S_EVERY] = min(2 * st[S_EVERY], PATTERN_EVERY_MAX)
    if colouring and (grew or ncol == 0):
        groups = work.groups
        # grouped is a run-time value, not a literal: both calls share one compiled
        # _colour (the first has no groups, so the flag changes nothing there)
        grouped = groups.shape[0] > 0
        ncol = _colour(work.pat, work.used, work.rows, work.cc, work.grp, groups[:0], grouped)
        if work.jac_mode == JAC_AUTO and 2 * ncol > nx:
            ncol = 0  # not worth it: dense from here on
            st[S_COLOURING] = 0
        elif grouped:  # structured (or auto): the groups
            pat, gpat = work.pat, work.gpat
            for i in range(nx):
                for j in range(nx):
                    gpat[i, j] = pat[i, j]
            _group_pattern(gpat, work.grp, groups)
            ncol = _colour(gpat, work.used, work.rows, work.cc, work.grp, groups, grouped)
            st[S_GROUPED] = 1
        st[S_NCOL] = ncol


@jit(inline=True)
def _schur_split(Jm):
    """The first of the trailing states coupled to each other only through the diagonal
    (_w_solve's m); the whole size where there are none or all are (a diagonal J)."""
    nx = Jm.shape[0]
    m = nx
    while m > 1:
        c = m - 1
        coupled = False
        for j in range(m, nx):
            if Jm[c, j] != 0.0 or Jm[j, c] != 0.0:
                coupled = True
                break
        if coupled:
            break
        m = c
    if m == 1:
        m = nx  # no structure worth using (e.g. a diagonal Jacobian)
    return m


@jit(inline=True)
def _factor_w(h, work):
    """W = I / (h gamma) - J through the Schur complement over the trailing diagonal
    block, factored in work.LU (_w_solve); False where it is singular."""
    m = work.st[S_M]
    Jm, LU, dinv, sp = work.Jm, work.LU, work.dinv, work.sp
    nx = Jm.shape[0]
    ok = True
    gi = 1.0 / (h * _GD)
    for l in range(m, nx):
        d = gi - Jm[l, l]
        dinv[l] = 1.0 / d if d != 0.0 else 0.0
        ok = ok and d != 0.0
    ob = sp[0]
    um = np.uint64(m)
    for i in range(m):
        # over the trailing columns row i depends on, in order (B's pattern);
        # skipping the zero terms keeps the sums' order. Row by row (axpy over
        # j, contiguous and vectorised), each LU[i, j] summed in that order
        for j in range(m):
            LU[i, j] = -Jm[i, j]
        for p in range(sp[ob + i], sp[ob + i + 1]):
            l = sp[p]
            a = Jm[i, l]
            d = dinv[l]
            for j in range(um):  # unsigned: no wraparound, vectorised
                LU[i, j] -= a * Jm[l, j] * d
        LU[i, i] += gi
    work.st[S_NLU] += 1
    if m >= LARGE_M:
        ok = ok and _lu_factor_t(LU, work.piv, m)
    else:
        ok = ok and _lu_factor(LU, work.piv, m)
    work.sf[F_LU_H] = h if ok else -1.0
    return ok


@jit(inline=True)
def _ros_stages(t, h, x, xn, f0, y, w, it, fp, work):
    """The four stages u_i (work.U) from (t, x), f0 = f(t, x), into xn the new solution
    and into work.EF[0] its filtered error estimate; returns the evaluations made."""
    nx = x.shape[0]
    xs, fs, ft, U, EF = work.xs, work.fs, work.ft, work.U, work.EF
    LU, piv, Jm, dinv, sp = work.LU, work.piv, work.Jm, work.dinv, work.sp
    m = work.st[S_M]
    nev = 0
    for s in range(RSTAGES):
        if s == 0:
            for i in range(nx):
                fs[i] = f0[i]
        else:
            for i in range(nx):
                acc = x[i]
                for j in range(s):
                    acc += RA[s, j] * U[j, i]
                xs[i] = acc
            closed_loop(t + RALPHA[s] * h, xs, fs, y, w, it, fp)
            nev += 1
        for i in range(nx):
            acc = fs[i] + RGAMMA[s] * h * ft[i]
            for j in range(s):
                acc += RC[s, j] / h * U[j, i]
            U[s, i] = acc
        _w_solve(LU, piv, Jm, dinv, m, sp, U, s)
    for i in range(nx):
        xi = x[i]
        e = 0.0
        for j in range(RSTAGES):
            xi += RM[j] * U[j, i]
            e += RE[j] * U[j, i]
        xn[i] = xi
        EF[0, i] = e / (h * _GD)
    # filtered error estimate (I - h gamma J)^-1 e, as in Radau5: the embedded
    # method is not L-stable (R(inf) = 0.48), so the raw estimate overstates
    # the error of the strongly damped (stiff) components and caps h by them
    _w_solve(LU, piv, Jm, dinv, m, sp, EF, np.int64(0))  # a typed 0: the stages' _w_solve
    return nev


@jit(inline=True)
def _dense_output(X, T, kout, t, t_new, h, last, is_event, x, xn, work):
    """The driver's output: every output time in (t, t_new] by the order-3 dense output
    on the stages (RD); one the step landed on, and T[-1] at the last step, gets xn."""
    nt = T.shape[0]
    nx = x.shape[0]
    U = work.U
    while kout < nt and T[kout] <= t_new + 1e-12 * abs(t_new):
        if last and not is_event and kout == nt - 1 or T[kout] == t_new:
            for i in range(nx):
                X[kout, i] = xn[i]
        else:
            th = (T[kout] - t) / h
            c0 = th
            c1 = th * th
            c2 = c1 * th
            for i in range(nx):
                acc = x[i]
                for j in range(RSTAGES):
                    acc += (RD[j, 0] * c0 + RD[j, 1] * c1 + RD[j, 2] * c2) * U[j, i]
                X[kout, i] = acc
        kout += 1
    return kout


@jit(inline=True)
def _ros_advance(t, x, f0, y, w, it, fp, work):
    """f0 = f(t, x) at the accepted state (one evaluation); the Jacobian a step older."""
    closed_loop(t, x, f0, y, w, it, fp)
    work.st[S_AGE] += 1
    work.st[S_FRESH] = 0
    return 1


@jit(inline=True)
def _ros_accepted(err, h, h_prev, last, is_event, naccept, work):
    """Gustafsson's predictive controller (as in Hairer's RODAS), the factor within
    [0.2, FACMAX], not above 1 right after a rejection; a factor in [HOLD_LO, hold]
    keeps h (and so the LU). A step cut to land on T[-1] keeps the proposal h_prev."""
    st, sf = work.st, work.sf
    e = max(err, 1e-10)
    r = SAFE * e**-Q
    if naccept > 1:  # Gustafsson's predictive control
        r = min(r, (h / sf[F_HACC]) * SAFE * (sf[F_ERRACC] / (e * e)) ** Q)
    r = min(FACMAX, max(0.2, r))
    if st[S_REJECTED] != 0:
        r = min(r, 1.0)
    if HOLD_LO <= r <= work.hold and r < FACMAX:
        r = 1.0  # keep h: the LU factors stay valid
    sf[F_HACC] = h
    sf[F_ERRACC] = max(1e-2, err)
    st[S_REJECTED] = 0
    return h * r if not last or is_event else h_prev


@jit(inline=True)
def _ros_rejected(err, h, work):
    """The retry's step size; a Jacobian at least REFRESH_AGE steps old is refreshed."""
    st = work.st
    st[S_REJECTED] = 1
    if st[S_FRESH] == 0 and st[S_AGE] >= REFRESH_AGE:
        st[S_AGE] = work.jac_age  # retry with a fresh Jacobian
    return h * max(0.2, SAFE * err**-Q)


# accepted steps one finite-difference Jacobian serves (a W-method keeps its order
# with an older Jacobian), and the step growth that keeps h (and the LU): chosen by
# measurement (docs/performance.md)
JAC_AGE = 30
HOLD = 1.5
MAX_STEPS_LIMIT = 50_000_000  # steps before a run gives up (status MAX_STEPS)


def run_ros34pw2(problem, T, TS):
    """ros34pw2 on a built problem with its spec's settings (fjrun.solvers.METHODS);
    no step limit by default (dense output fills the grid)."""
    from fjrun.solvers import SolverStats

    sim = problem.spec.sim
    max_step = sim.max_step if sim.max_step is not None else float(T[-1] - T[0])
    X, status, t_fail, st = ros34pw2(
        problem.x0, T, TS, sim.rtol, problem.atol, max_step, sim.max_abs_state,
        MAX_STEPS_LIMIT, JAC_AGE, HOLD, JAC_MODES[sim.jacobian], problem.jac_groups,
        *problem.args)
    return X, status, t_fail, SolverStats(
        "ros34pw2", nfev=int(st[0]), naccept=int(st[1]), nreject=int(st[2]), njev=int(st[3]),
        nlu=int(st[4]), jac_colours=int(st[5]), jac_dense=int(st[6]))


_jit.activate(__name__)

