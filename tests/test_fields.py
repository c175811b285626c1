"""Named layouts (fjrun.blocks.fields): every declared field of every block of a built
problem lies inside its block's area, no two fields overlap (within a block or
across blocks), and a block whose packed sizes disagree with its declaration is
refused. Built in plain-Python mode (nothing compiled)."""

import ast
import re
import tomllib

import pytest
from conftest import ROOT, spec_dict

import fjrun
from fjrun._jit import python_mode
from fjrun.blocks.fields import AREAS, Layout
from fjrun.blocks.layout import (
    B_EXTRA,
    B_PN,
    B_PO,
    B_WN,
    B_WO,
    B_XN,
    B_XO,
    B_YN,
    B_YO,
    IT_ACT,
    IT_CTRL,
    IT_PLANT,
    IT_SENSOR,
)
from fjrun.blocks.plants import flexible
from fjrun.build import build
from fjrun.spec import spec_from_dict

SPECS = [
    ("paper-nominal-proposed", []),
    ("paper-robust-dsc", []),
    ("two-link-nominal-proposed", []),
    ("two-link-robust-dsc", []),
    ("panda-dsc", []),
    ("paper-nominal-proposed", ["implementation.rate_hz=1000", "controller.rbf.nodes=3"]),
]
CONTROLLERS = ["pd", "open-loop", "backstepping", "cf-backstepping", "singular-perturbation",
               "dsc", "proposed"]
BOUNDS = {"params": (B_PO, B_PN), "states": (B_XO, B_XN), "signals": (B_YO, B_YN),
          "scratch": (B_WO, B_WN)}


def _problems():
    for name, sets in SPECS:
        yield name, fjrun.load_spec(ROOT / "experiments" / f"{name}.toml", sets)
    two_link = tomllib.loads((ROOT / "experiments" / "two-link-robust-dsc.toml").read_text())
    for kind in CONTROLLERS:  # every controller on one and on two joints
        yield kind, spec_from_dict(spec_dict(kind, "robust"))
        yield f"two-link-{kind}", spec_from_dict({**two_link, "controller": {"kind": kind}})


def _fields(problem):
    """(stage, area, name, start, stop) of every declared field of the built problem."""
    it = problem.it
    n = problem.n
    out = []
    for stage, head in (("plant", IT_PLANT), ("sensor", IT_SENSOR), ("controller", IT_CTRL),
                        ("actuator", IT_ACT)):
        b = int(it[head])
        block = problem.blocks[stage]
        module = flexible if stage == "plant" else block.module
        layout = getattr(module, "LAYOUT", None)
        if layout is None:
            continue
        dims = {"n": n, **block.packed.dims}
        for area, slots in zip(AREAS, layout.slots, strict=True):
            sizes = layout.sizes(area, **dims)
            for name in getattr(slots, "_fields", ()):
                start = int(it[b + getattr(slots, name)])
                out.append((stage, area, name, start, start + sizes[name], b))
    return out


@pytest.mark.parametrize("name,spec", list(_problems()), ids=lambda v: v if isinstance(v, str) else "")
def test_fields_lie_in_their_areas_and_never_overlap(name, spec):
    with python_mode():
        problem = build(spec)
    it = problem.it
    fields = _fields(problem)
    assert fields, "no block of this problem declares a layout"
    for stage, area, fname, start, stop, b in fields:
        o_key, n_key = BOUNDS[area]
        lo, size = int(it[b + o_key]), int(it[b + n_key])
        assert lo <= start <= stop <= lo + size, (
            f"{stage} {area}.{fname} at [{start}, {stop}) outside its area [{lo}, {lo + size})")
    arrays = {"params": "fp", "states": "x", "signals": "y", "scratch": "w"}
    for area in AREAS:
        spans = sorted((f[3], f[4], f"{f[0]}.{f[2]}") for f in fields
                       if f[1] == area and f[4] > f[3])
        for (a0, a1, an), (b0, b1, bn) in zip(spans, spans[1:]):  # noqa: B905
            assert a1 <= b0, f"{arrays[area]}: {an} [{a0}, {a1}) overlaps {bn} [{b0}, {b1})"


def test_fields_cover_each_declared_area_exactly():
    layout = Layout((), scratch={"a": "n * n", "b": "2 * n + 1", "c": "m"})
    assert layout.offsets("scratch", n=3, m=4) == {"a": 0, "b": 9, "c": 16}
    assert layout.size("scratch", n=3, m=4) == 20
    assert layout.slot_ints({"params": 0, "states": 0, "signals": 0, "scratch": 100},
                            n=3, m=4) == [100, 109, 116]
    # slots follow the module's own ints in the block's row
    with_ints = Layout(("x", "y"), params={"k": "n"}, scratch={"a": "n"})
    assert with_ints.slots[0].k == B_EXTRA + 2
    assert with_ints.slots[3].a == B_EXTRA + 3


def test_layout_refuses_bad_sizes_and_disagreeing_packs():
    with pytest.raises(ValueError, match=r"scratch.a: size 'n \*\* 2'"):
        Layout((), scratch={"a": "n ** 2"})
    with pytest.raises(ValueError, match="scratch.a: size 'n /' is not an expression"):
        Layout((), scratch={"a": "n /"})
    layout = Layout((), states={"s": "n"}, scratch={"a": "n * n"})
    with pytest.raises(KeyError, match="dimension"):
        layout.size("scratch")
    with pytest.raises(RuntimeError, match="block demo: packs 5 scratch floats, its layout "
                       "declares 4"):
        layout.check("block demo", {"states": 2, "scratch": 5}, n=2)
    layout.check("block demo", {"states": 2, "scratch": 4}, n=2)


def test_the_builder_refuses_a_block_that_packs_other_sizes(monkeypatch):
    from fjrun.blocks.controllers import dsc

    spec = fjrun.load_spec(ROOT / "experiments" / "paper-nominal-dsc.toml")
    real = dsc.pack

    def short(spec, n, x0):
        p = real(spec, n, x0)
        p.work -= 1
        return p

    monkeypatch.setattr(dsc, "pack", short)
    with python_mode(), pytest.raises(RuntimeError, match="fjrun.blocks.controllers.dsc: "
                                      "packs 4 scratch floats, its layout declares 5"):
        build(spec)


# an offset computed in a kernel: "+ 3 * n", "+ n * n", "+ n" (not "n * K" rows of a
# named constant, such as om + M_DQ_LINK * n or po_nom + P_K * n)
LITERAL_OFFSET = re.compile(r"[+-]\s*(\d+\s*\*\s*)?n\s*\*\s*n\b|[+-]\s*\d+\s*\*\s*n\b"
                            r"|[+-]\s*n\b(?!\s*\*)")
# fjrun.blocks.linalg's routines carve their own documented workspace (an LU copy and
# a row), as a LAPACK routine does; every block's fields are named
NOT_BLOCKS = {"linalg.py"}


def _kernel_lines(path):
    src = path.read_text(encoding="utf-8")
    lines = src.splitlines()
    for node in ast.walk(ast.parse(src)):
        if not isinstance(node, ast.FunctionDef):
            continue
        marks = [d.func if isinstance(d, ast.Call) else d for d in node.decorator_list]
        if not any(getattr(m, "id", "") in ("jit", "_inline") for m in marks):
            continue
        doc = node.body[0] if node.body and isinstance(node.body[0], ast.Expr) else None
        skip = range(doc.lineno, doc.end_lineno + 1) if doc is not None else range(0)
        for ln in range(node.lineno, node.end_lineno + 1):
            if ln not in skip:
                yield ln, lines[ln - 1].split("#", 1)[0]


def test_no_block_kernel_computes_an_offset():
    blocks = ROOT / "fjrun" / "blocks"
    hits = [f"{path.relative_to(ROOT)}:{ln}: {code.strip()}"
            for path in sorted(blocks.rglob("*.py")) if path.name not in NOT_BLOCKS
            for ln, code in _kernel_lines(path)
            if LITERAL_OFFSET.search(code) and "range(" not in code]
    assert not hits, "offsets computed in kernels (declare a field in LAYOUT):\n" + "\n".join(hits)


def test_the_offset_pattern():
    for bad in ("o + 5 * n", "yc + 12 * n", "ow + n * n", "om + n", "x[xo + 2 * n + i]"):
        assert LITERAL_OFFSET.search(bad), bad
    for ok in ("om + M_DQ_LINK * n", "po_nom + P_K * n + i", "it[b + W.mass]", "range(n)"):
        assert not LITERAL_OFFSET.search(ok) or "range(" in ok, ok
