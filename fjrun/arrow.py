"""Arrow arrays to and from numpy and Python values, without pandas.

pyarrow's ``pa.array``, ``Array.to_numpy`` and ``Table.group_by`` check their
input through pandas where it is installed, and so import it: 0.4 s of a run's
start-up. The store builds and reads its columns here instead, from and into
the arrays' buffers (the same values and types; no copy where numpy allows).
"""

from __future__ import annotations

from typing import Any

__all__ = ["from_numpy", "to_numpy", "from_values", "strings", "last_of_each"]


def from_numpy(a) -> Any:
    """A float64, int64 or uint64 numpy array as an Arrow array (no nulls), sharing
    its memory when it is contiguous."""
    import numpy as np
    import pyarrow as pa

    a = np.ascontiguousarray(a)
    types = {np.dtype(np.float64): pa.float64(), np.dtype(np.int64): pa.int64(),
             np.dtype(np.uint64): pa.uint64()}
    if a.dtype not in types:
        raise TypeError(f"from_numpy: unsupported dtype {a.dtype}")
    return pa.Array.from_buffers(types[a.dtype], a.size, [None, pa.py_buffer(a)])


def to_numpy(arr) -> Any:
    """A primitive Arrow array or chunked array without nulls (floats, integers,
    booleans) as a numpy array."""
    import numpy as np
    import pyarrow as pa

    if isinstance(arr, pa.ChunkedArray):
        arr = arr.combine_chunks() if arr.num_chunks != 1 else arr.chunk(0)
    if arr.null_count:
        raise ValueError("to_numpy: the array has nulls")
    n, off = len(arr), arr.offset
    buf = arr.buffers()[1]
    if pa.types.is_boolean(arr.type):
        bits = np.unpackbits(np.frombuffer(buf, dtype=np.uint8), bitorder="little")
        return bits[off:off + n].astype(bool)
    t = arr.type
    code = ("f" if pa.types.is_floating(t) else "i" if pa.types.is_signed_integer(t)
            else "u" if pa.types.is_unsigned_integer(t) else None)
    if code is None:
        raise TypeError(f"to_numpy: unsupported type {t}")
    dtype = np.dtype(f"{code}{t.bit_width // 8}")
    return np.frombuffer(buf, dtype=dtype, count=n, offset=off * dtype.itemsize)


def strings(arr) -> list:
    """A string or large_string Arrow array (or chunked array) as a list of str (None
    where null)."""
    import numpy as np
    import pyarrow as pa

    if isinstance(arr, pa.ChunkedArray):
        return [v for chunk in arr.chunks for v in strings(chunk)]
    if not (pa.types.is_large_string(arr.type) or pa.types.is_string(arr.type)):
        raise TypeError(f"strings: not a string array ({arr.type})")
    width = np.int64 if pa.types.is_large_string(arr.type) else np.int32
    n, off = len(arr), arr.offset
    validity, offsets, data = arr.buffers()
    o = np.frombuffer(offsets, dtype=width, count=n + 1, offset=off * np.dtype(width).itemsize)
    raw = data.to_pybytes() if data is not None else b""
    valid = (np.ones(n, dtype=bool) if validity is None or not arr.null_count else
             np.unpackbits(np.frombuffer(validity, dtype=np.uint8),
                           bitorder="little")[off:off + n].astype(bool))
    return [raw[o[k]:o[k + 1]].decode() if valid[k] else None for k in range(n)]


def from_values(values: list, kind: type | None) -> Any:
    """An Arrow array of Python values of one kind (str, int, float, bool; None for a
    column of nulls only), None entries null; text as ``large_string``."""
    import numpy as np
    import pyarrow as pa

    n = len(values)
    if kind is None:
        return pa.nulls(n)
    valid = np.array([v is not None for v in values], dtype=bool)
    bitmap = None if valid.all() else pa.py_buffer(np.packbits(valid, bitorder="little"))
    if kind is str:
        data = [v.encode() if v is not None else b"" for v in values]
        offsets = np.zeros(n + 1, dtype=np.int64)
        np.cumsum([len(b) for b in data], out=offsets[1:])
        return pa.Array.from_buffers(pa.large_string(), n, [
            bitmap, pa.py_buffer(offsets), pa.py_buffer(b"".join(data))])
    if kind is bool:
        bits = np.packbits(np.array([bool(v) for v in values], dtype=bool), bitorder="little")
        return pa.Array.from_buffers(pa.bool_(), n, [bitmap, pa.py_buffer(bits)])
    if kind not in (int, float):
        raise TypeError(f"from_values: unsupported kind {kind.__name__}")
    dtype, arrow = (np.int64, pa.int64()) if kind is int else (np.float64, pa.float64())
    data = np.array([v if v is not None else 0 for v in values], dtype=dtype)
    return pa.Array.from_buffers(arrow, n, [bitmap, pa.py_buffer(data)])


def last_of_each(keys) -> Any:
    """For an Arrow array of keys: the position of each key's last occurrence, in key
    order (ascending), as a numpy int64 array. Arrow sorts; no Python object per key."""
    import numpy as np
    import pyarrow as pa
    import pyarrow.compute as pc

    n = len(keys)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    pos = from_numpy(np.arange(n, dtype=np.int64))
    table = pa.Table.from_arrays([keys, pos], names=["key", "pos"])
    order = pc.sort_indices(table, sort_keys=[("key", "ascending"), ("pos", "descending")])
    ordered = pc.take(keys, order)
    if isinstance(ordered, pa.ChunkedArray):
        ordered = ordered.combine_chunks()
    first = np.ones(n, dtype=bool)  # the first of each run of equal keys: its last row
    if n > 1:
        first[1:] = to_numpy(pc.not_equal(ordered.slice(1), ordered.slice(0, n - 1)))
    return to_numpy(order).astype(np.int64)[first]
