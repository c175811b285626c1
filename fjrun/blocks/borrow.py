"""``borrow(a)``: the same array without a reference-counted owner (hot-path helper).

Numba increments and decrements the reference count of every array argument on
every call of a compiled function that cannot be fully pruned; each such atomic
operation costs ~10-20 ns, and one closed-loop evaluation passes arrays some 40
times. A borrowed array has a null meminfo, so those operations are skipped.
Only use it on arrays that outlive every use of the borrowed view (locals of
the calling integrator). Importing this module does not import numba: the
intrinsic replaces the plain-Python stand-in when fjrun._jit activates.
"""

from __future__ import annotations

from fjrun import _jit

__all__ = ["borrow"]


def _make_borrow():
    from numba.core import cgutils
    from numba.extending import intrinsic

    @intrinsic
    def borrow(typingctx, arr):
        sig = arr(arr)

        def codegen(context, builder, signature, args):
            src = context.make_array(arr)(context, builder, value=args[0])
            out = context.make_array(arr)(context, builder)
            for name in ("nitems", "itemsize", "data", "shape", "strides"):
                setattr(out, name, getattr(src, name))
            out.meminfo = cgutils.get_null_value(out.meminfo.type)
            out.parent = cgutils.get_null_value(out.parent.type)
            return out._getvalue()

        return sig, codegen

    return borrow


@_jit.lowered(_make_borrow)
def borrow(a):
    """``a`` itself (compiled: ``a`` without its owner)."""
    return a
