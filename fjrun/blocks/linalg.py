"""Small dense linear algebra on flat row-major matrices with offsets (hot path).

Whole arrays plus offsets, never slices: in numba every array view costs tens of
ns (reference counting), more than the arithmetic here. M[oM + i * n + j].
"""

from __future__ import annotations

from fjrun._jit import jit


@jit
def matvec(M, oM, v, ov, n, out, o):
    """out = M v."""
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += M[oM + i * n + j] * v[ov + j]
        out[o + i] = s


@jit
def solve_small(M, oM, b, ob, n, out, o, A, oA):
    """out = M^-1 b, Gaussian elimination with partial pivoting (n is small).

    M and b are not modified; A[oA : oA + n * n + n] is scratch. out must not overlap b.
    """
    if n == 1:
        out[o] = b[ob] / M[oM]
        return
    r = oA + n * n
    for i in range(n * n):
        A[oA + i] = M[oM + i]
    for i in range(n):
        A[r + i] = b[ob + i]
    for c in range(n):
        p = c
        for i in range(c + 1, n):
            if abs(A[oA + i * n + c]) > abs(A[oA + p * n + c]):
                p = i
        if p != c:
            for j in range(n):
                A[oA + c * n + j], A[oA + p * n + j] = A[oA + p * n + j], A[oA + c * n + j]
            A[r + c], A[r + p] = A[r + p], A[r + c]
        for i in range(c + 1, n):
            f = A[oA + i * n + c] / A[oA + c * n + c]
            for j in range(c, n):
                A[oA + i * n + j] -= f * A[oA + c * n + j]
            A[r + i] -= f * A[r + c]
    for i in range(n - 1, -1, -1):
        s = A[r + i]
        for j in range(i + 1, n):
            s -= A[oA + i * n + j] * out[o + j]
        out[o + i] = s / A[oA + i * n + i]
