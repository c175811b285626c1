"""Named fields of a block's areas, declared once by name and size.

A block owns four areas: its parameters in ``fp`` (from its ``B_PO``), its states
in ``x`` and their rates in ``dx`` (from ``B_XO``), its signals in ``y`` (from
``B_YO``) and its scratch in ``w`` (from ``B_WO``). Its module declares what lies
in each, once, by name and size::

    LAYOUT = Layout(
        INTS,
        params={"eta1": "n", "eta2": "n"},
        states={"x2f": "n"},
        signals={"x2d": "n", "S1": "n"},
        scratch={"mass": "n * n", "rhs": "n"},
    )
    P, X, Y, W = LAYOUT.slots

A size is an expression of sums and products of whole numbers and names: ``n``
(the joints) and the block's own dimensions (``Packed.dims``, e.g. the number of
RBF centres). Fields lie one after the other in the order given.

The builder (:mod:`fjrun.build`) computes every field's offset in its array and
writes it into the block's row of ``it``, after the module's own ``INTS``; a
kernel reads it there: ``W.rhs`` is the compile-time index of that int in the row,
so ``it[b + W.rhs]`` is the offset of the field in ``w``. No kernel computes an
offset: a field that is resized or moved is moved for every kernel at once, and
:meth:`Layout.check` refuses a block whose packed sizes disagree with its
declaration.
"""

from __future__ import annotations

import ast
from collections import namedtuple

from fjrun.blocks.layout import B_EXTRA

__all__ = ["AREAS", "Layout"]

# the areas, in slot order, and the row entry holding each area's base
AREAS = ("params", "states", "signals", "scratch")


def _size_expression(area: str, name: str, expr: str):
    """The compiled size expression (whole numbers, names, + and *), or ValueError."""
    try:
        tree = ast.parse(expr, mode="eval")
    except SyntaxError:
        raise ValueError(f"{area}.{name}: size {expr!r} is not an expression") from None
    allowed = (ast.Expression, ast.BinOp, ast.Add, ast.Mult, ast.Name, ast.Load, ast.Constant)
    for node in ast.walk(tree):
        bad = not isinstance(node, allowed) or (
            isinstance(node, ast.Constant) and not isinstance(node.value, int))
        if bad:
            raise ValueError(f"{area}.{name}: size {expr!r} may use only whole numbers, "
                             "names, + and *")
    names = sorted({node.id for node in ast.walk(tree) if isinstance(node, ast.Name)})
    return compile(tree, f"<size of {area}.{name}>", "eval"), names


class Layout:
    """A block's named fields in its four areas (module docstring).

    Parameters
    ----------
    ints : sequence of str
        The module's own extra ints (its ``INTS``): the layout's slots follow them.
    params, states, signals, scratch : dict of str to str, optional
        Field name to size expression, in the order the fields lie.
    """

    def __init__(self, ints=(), *, params=None, states=None, signals=None, scratch=None):
        declared = {"params": params or {}, "states": states or {}, "signals": signals or {},
                    "scratch": scratch or {}}
        self.ints = tuple(ints)
        self.fields: dict[str, tuple[tuple[str, object, list[str]], ...]] = {}
        slots = []
        k = B_EXTRA + len(self.ints)
        for area in AREAS:
            entries = []
            for name, expr in declared[area].items():
                code, names = _size_expression(area, name, str(expr))
                entries.append((name, code, names))
            self.fields[area] = tuple(entries)
            names = [e[0] for e in entries]
            kind = namedtuple(f"{area.capitalize()}Slots", names) if names else None
            slots.append(kind(*range(k, k + len(names))) if kind else ())
            k += len(names)
        self.slots = tuple(slots)
        self.count = k - B_EXTRA - len(self.ints)
        self.dims = sorted({d for entries in self.fields.values() for e in entries
                            for d in e[2]})

    def sizes(self, area: str, **dims: int) -> dict[str, int]:
        """Each field's size for these dimensions."""
        missing = [d for d in self.dims if d not in dims]
        if missing:
            raise KeyError(f"layout sizes need the dimension(s) {', '.join(missing)}")
        out = {}
        for name, code, _ in self.fields[area]:
            size = eval(code, {"__builtins__": {}}, dict(dims))  # noqa: S307 (checked above)
            if size < 0:
                raise ValueError(f"{area}.{name}: negative size {size}")
            out[name] = int(size)
        return out

    def offsets(self, area: str, **dims: int) -> dict[str, int]:
        """Each field's offset from the start of the block's area."""
        out, o = {}, 0
        for name, size in self.sizes(area, **dims).items():
            out[name] = o
            o += size
        return out

    def size(self, area: str, **dims: int) -> int:
        """The area's length: the sum of its fields."""
        return sum(self.sizes(area, **dims).values())

    def slot_ints(self, bases: dict[str, int], **dims: int) -> list[int]:
        """The absolute offset of every field, in slot order (what the builder writes
        after the module's own ints): each area's base plus the field's offset."""
        out = []
        for area in AREAS:
            out += [bases[area] + o for o in self.offsets(area, **dims).values()]
        return out

    def check(self, where: str, packed_sizes: dict[str, int], **dims: int) -> None:
        """RuntimeError naming the block and the area where a packed size (params,
        states, signals, scratch) differs from the declared one."""
        for area, got in packed_sizes.items():
            want = self.size(area, **dims)
            if self.fields[area] and got != want:
                raise RuntimeError(f"{where}: packs {got} {area} floats, its layout declares "
                                   f"{want}")
