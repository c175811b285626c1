"""LAPACK's LU factorisation (dgetrf) for the compiled solvers.

Called through numba's own binding of scipy's LAPACK (the one numba's
``numpy.linalg`` uses: ``numba.np.linalg._LAPACK``, an external symbol resolved
when the code is loaded, so the callers stay cacheable). With ``FJRUN_NO_JIT=1``
the same routine is called through ``scipy.linalg.lu_factor``.

The matrix is given row-major in ``A[:n, :n]`` (row length ``A.shape[1]``);
LAPACK reads that buffer column-major, so it factors the transpose:
A^T = P L U, with U on and above the diagonal and L (unit diagonal) below, both
of A^T, and the 1-based row interchanges in ``ipiv[:n]``. :func:`factor` calls it
and transposes the factors in place; :func:`solve` solves A x = b with them.
"""

from __future__ import annotations

import numpy as np

from fjrun import _jit
from fjrun._jit import jit

KIND_DOUBLE = 100  # ord("d"): numba's helper takes LAPACK's type letter

if _jit.no_jit():

    def getrf(A, ipiv, n):
        """Factor A[:n, :n]^T in place (see the module docstring); LAPACK's info."""
        from scipy.linalg import lu_factor

        lu, piv = lu_factor(np.array(A[:n, :n]).T, check_finite=False)
        A[:n, :n] = lu.T
        ipiv[:n] = piv + 1
        return 0

else:
    from numba import types as _types
    from numba.np.linalg import _LAPACK
    from numba.np.linalg import F_INT_nbtype as _F_INT

    _LAPACK()  # loads scipy's LAPACK for numba's helpers (raises if scipy is missing)
    if _F_INT != _types.int32:  # ros34pw2 allocates ipiv as int32
        raise ImportError(f"numba's LAPACK integer is {_F_INT}, fjrun expects int32")
    _xxgetrf = _types.ExternalFunction(
        "numba_xxgetrf",
        _types.intc(_types.char, _types.intp, _types.intp, _types.CPointer(_types.float64),
                    _types.intp, _types.CPointer(_F_INT)),
    )

    @jit
    def getrf(A, ipiv, n):
        """Factor A[:n, :n]^T in place (see the module docstring); LAPACK's info."""
        return _xxgetrf(KIND_DOUBLE, n, n, A.ctypes, A.shape[1], ipiv.ctypes)


@jit
def factor(A, ipiv, n):
    """LU of A[:n, :n] for :func:`solve`: LAPACK's factors of A^T (:func:`getrf`),
    then the n x n block transposed in place, so that row j holds row j of L
    (left of the diagonal) and of U (from it). Returns LAPACK's info (0: done)."""
    info = getrf(A, ipiv, n)
    for i in range(n):
        for j in range(i + 1, n):
            A[i, j], A[j, i] = A[j, i], A[i, j]
    return info


@jit
def solve(F, ipiv, b, s, n):
    """b[s, :n] <- A^-1 b[s, :n] for the factors of :func:`factor`: A^T = P L U, so
    A = U^T L^T P^T; U^T z = b (forward), L^T y = z (backward), x = P y.

    Both substitutions go by columns of U^T and L^T, which are the rows of U and L
    here: each inner loop is an independent update over one contiguous row, which
    the compiler vectorises. (By rows, each row is one chain of dependent additions:
    at order 77 that took 13-19 us per solve on a 2 GHz Xeon, a third of a Panda
    run.)"""
    # unsigned inner indices: numba then emits no negative-index wraparound, which
    # kept these loops from being vectorised (about 2x)
    un = np.uint64(n)
    for j in range(n):
        z = b[s, j] / F[j, j]
        b[s, j] = z
        for i in range(np.uint64(j + 1), un):
            b[s, i] -= F[j, i] * z
    for j in range(n - 1, 0, -1):
        yj = b[s, j]
        for i in range(np.uint64(j)):
            b[s, i] -= F[j, i] * yj
    for c in range(n - 1, -1, -1):
        p = ipiv[c] - 1
        if p != c:
            b[s, c], b[s, p] = b[s, p], b[s, c]


_jit.activate()
