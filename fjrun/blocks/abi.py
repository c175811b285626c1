"""The fixed binary interface between the compiled loop and the blocks.

The loop and the integrators are compiled once, whatever the blocks; each
block's kernels are compiled on their own, cached on their own (keyed by the
block module's content, :mod:`fjrun._jit`), and reached from the loop through
C function pointers of one fixed signature per hook. The pointers live in the
block's row of the int table (``it[b + B_FN + k]``, hook k of the stage's
``HOOKS``), written by :func:`bind` in each process. So adding, editing or
removing a kind never touches the loop's compiled code, and a run loads only
the kernels of the blocks it uses.

Hooks, by stage (each a function of the kind's module):

    sensor      measure(t, x, y, w, it, fp, b)
    controller  output(t, x, dx, y, w, it, fp, b), update(t, x, dx, y, w, it, fp, b)
    actuator    apply(t, x, y, w, it, fp, b)
    plant       mass_matrix(fp, po, q, oq, n, M, oM, w, ow)
                coriolis(fp, po, q, oq, v, ov, n, out, o, w, ow)
                gravity(fp, po, q, oq, n, out, o, w, ow)
                mass_and_bias(fp, po, q, oq, v, ov, n, M, oM, C, oc, G, og, w, ow)
                (deriv: the plant's derivative, the flexible-joint model of
                fjrun.blocks.plants.dispatch with the kind's mass_and_bias inlined)

For each hook a small wrapper module is generated (once per content of the
block module, in fjrun's cache folder) with a ``numba.cfunc`` of the hook's C
signature: every array is passed as (data pointer, length) and rebuilt with
a borrowed view (no reference counting), then the kernel is called. The
callers use :func:`call_stage` and the ``call_*`` of the plant hooks (numba
intrinsics: a call through the address, no Python). Under ``FJRUN_NO_JIT=1``
the "addresses" are indices in a table of the plain Python functions.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
import tempfile
from pathlib import Path
from types import ModuleType

from fjrun import _jit
from fjrun.blocks.layout import B_FN, FN_SLOTS

__all__ = ["HOOKS", "bind_block", "call_stage", "call_mass_matrix", "call_coriolis",
           "call_gravity", "call_mass_and_bias", "wrapper_module"]

# argument kinds: f = float64, i = int64, a = float64 array, n = int64 array
_STAGE = "f a a a a n a i"  # t, x, dx, y, w, it, fp, b
HOOKS: dict[str, tuple[tuple[str, str, str], ...]] = {
    # stage -> (hook, argument kinds, argument names)
    "sensor": (("measure", _STAGE, "t, x, dx, y, w, it, fp, b"),),
    "controller": (("output", _STAGE, "t, x, dx, y, w, it, fp, b"),
                   ("update", _STAGE, "t, x, dx, y, w, it, fp, b")),
    "actuator": (("apply", _STAGE, "t, x, dx, y, w, it, fp, b"),),
    # the sampled-data loop's entry points (fjrun.blocks.sampled), in the it header
    "sampled": (("loop_entry", _STAGE, "t, x, dx, y, w, it, fp, b"),
                ("update_entry", _STAGE, "t, x, dx, y, w, it, fp, b"),
                ("plant_only_entry", _STAGE, "t, x, dx, y, w, it, fp, b")),
    "plant": (("mass_matrix", "a i a i i a i a i", "fp, po, q, oq, n, M, oM, w, ow"),
              ("coriolis", "a i a i a i i a i a i", "fp, po, q, oq, v, ov, n, out, o, w, ow"),
              ("gravity", "a i a i i a i a i", "fp, po, q, oq, n, out, o, w, ow"),
              ("mass_and_bias", "a i a i a i i a i a i a i a i",
               "fp, po, q, oq, v, ov, n, M, oM, C, oc, G, og, w, ow"),
              ("deriv", _STAGE, "t, x, dx, y, w, it, fp, b")),
}
# the stage hooks without dx in the kind's own signature
_NO_DX = {("sensor", "measure"), ("actuator", "apply")}
if max(len(h) for h in HOOKS.values()) > FN_SLOTS:  # a block row holds FN_SLOTS addresses
    raise ImportError("fjrun.blocks.layout.FN_SLOTS is smaller than a stage's hook count")

# ---------------------------------------------------------------- no-JIT table

_py_table: list = [None]  # index 0: no function


def _py_address(fn) -> int:
    for i, f in enumerate(_py_table):
        if f is fn:
            return i
    _py_table.append(fn)
    return len(_py_table) - 1


# ---------------------------------------------------------------- the calls

def _make_intrinsic(kinds: str):
    """A numba intrinsic ``call(addr, *args)`` through a C function pointer whose
    arguments are ``kinds`` (arrays as data pointer and length)."""
    from llvmlite import ir
    from numba.core import types
    from numba.core.errors import TypingError
    from numba.extending import intrinsic

    ks = kinds.split()
    names = [f"a{i}" for i in range(len(ks))]

    def typer(typingctx, addr, *args):
        for k, a in zip(ks, args, strict=True):
            if k in "an":
                want = types.float64 if k == "a" else types.int64
                if not (isinstance(a, types.Array) and a.ndim == 1 and a.dtype == want
                        and a.layout == "C"):
                    raise TypingError(f"expected a contiguous 1-d {want} array, got {a}")
        sig = types.void(addr, *args)

        def codegen(context, builder, signature, llargs):
            f64, i64 = ir.DoubleType(), ir.IntType(64)
            params, values = [], []
            for k, a, v in zip(ks, signature.args[1:], llargs[1:], strict=True):
                if k == "f":
                    params.append(f64)
                    values.append(context.cast(builder, v, a, types.float64))
                elif k == "i":
                    params.append(i64)
                    values.append(context.cast(builder, v, a, types.int64))
                else:
                    ary = context.make_array(a)(context, builder, value=v)
                    params += [(f64 if k == "a" else i64).as_pointer(), i64]
                    values += [ary.data, builder.extract_value(ary.shape, 0)]
            fnty = ir.FunctionType(ir.VoidType(), params)
            target = context.cast(builder, llargs[0], signature.args[0], types.int64)
            fn = builder.inttoptr(target, fnty.as_pointer())
            builder.call(fn, values)
            return context.get_dummy_value()

        return sig, codegen

    # an intrinsic of fixed arity (numba's intrinsics take no *args)
    src = (f"def call(typingctx, addr, {', '.join(names)}):\n"
           f"    return typer(typingctx, addr, {', '.join(names)})\n")
    scope = {"typer": typer}
    exec(src, scope)  # noqa: S102 - generated from the fixed signatures above
    call = intrinsic(scope["call"])
    return call


def _make_view():
    """A numba intrinsic ``view(ptr, n)``: the 1-d C array of n items at ptr, without a
    reference-counted owner (the caller's arrays outlive the call)."""
    from numba.core import cgutils, types
    from numba.extending import intrinsic

    @intrinsic
    def view(typingctx, ptr, n):
        arr = types.Array(ptr.dtype, 1, "C")
        sig = arr(ptr, n)

        def codegen(context, builder, signature, args):
            out = context.make_array(arr)(context, builder)
            itemsize = context.get_constant(types.intp, context.get_abi_sizeof(
                context.get_data_type(ptr.dtype)))
            count = context.cast(builder, args[1], signature.args[1], types.intp)
            context.populate_array(out, data=args[0], shape=[count], strides=[itemsize],
                                   itemsize=itemsize, meminfo=None)
            out.parent = cgutils.get_null_value(out.parent.type)
            return out._getvalue()

        return sig, codegen

    return view


# Plain-Python stand-ins; fjrun._jit.activate replaces each by its intrinsic (numba
# is imported only then).

@_jit.lowered(lambda: _make_intrinsic(_STAGE))
def call_stage(addr, t, x, dx, y, w, it, fp, b):
    """Call a stage hook (sensor, controller, actuator) through its address."""
    _py_table[addr](t, x, dx, y, w, it, fp, b)


@_jit.lowered(lambda: _make_intrinsic(HOOKS["plant"][0][1]))
def call_mass_matrix(addr, *args):
    _py_table[addr](*args)


@_jit.lowered(lambda: _make_intrinsic(HOOKS["plant"][1][1]))
def call_coriolis(addr, *args):
    _py_table[addr](*args)


@_jit.lowered(lambda: _make_intrinsic(HOOKS["plant"][2][1]))
def call_gravity(addr, *args):
    _py_table[addr](*args)


@_jit.lowered(lambda: _make_intrinsic(HOOKS["plant"][3][1]))
def call_mass_and_bias(addr, *args):
    _py_table[addr](*args)


@_jit.lowered(_make_view)
def view(ptr, n):
    """The 1-d array of n items at ptr (compiled code only)."""
    raise RuntimeError("abi.view runs only in compiled code")


# ---------------------------------------------------------------- the wrappers

def _folder() -> Path:
    """Where the generated wrapper modules are written (fjrun's user cache, else the
    temp folder; never inside the package)."""
    env = os.environ.get("FJRUN_CACHE_DIR")
    here = Path(env) if env else _jit.user_cache_root() / "abi"
    try:
        here.mkdir(parents=True, exist_ok=True)
        if os.access(here, os.W_OK):
            return here
    except OSError:
        pass
    return Path(tempfile.gettempdir()) / f"fjrun-abi-{os.getuid() if hasattr(os, 'getuid') else 0}"


_C = {"f": "types.float64", "i": "types.int64", "a": "types.CPointer(types.float64), types.int64",
      "n": "types.CPointer(types.int64), types.int64"}


def _wrapper_source(stage: str, module: str) -> str:
    lines = [f'"""Generated by fjrun.blocks.abi: C entry points of {module} ({stage} hooks)."""',
             "", "from numba import cfunc, njit, types", "",
             f"import {module} as _block", "from fjrun.blocks.abi import view", "",
             "# each hook inlined into its entry point (no call with exploded arrays inside)",
             "_inline = njit(inline='always', _nrt=False, error_model='numpy')", ""]
    if stage == "plant":
        lines[5:5] = ["from fjrun.blocks.plants.flexible import deriv_for as _deriv_for"]
    for hook, kinds, names in HOOKS[stage]:
        ks, ns = kinds.split(), [s.strip() for s in names.split(",")]
        cparams, inner = [], []
        for k, nm in zip(ks, ns, strict=True):
            if k in "an":
                cparams += [f"{nm}_p", f"{nm}_n"]
                inner.append(f"view({nm}_p, {nm}_n)")
            else:
                cparams.append(nm)
                inner.append(nm)
        if (stage, hook) in _NO_DX:
            inner.pop(ns.index("dx"))
        sig = ", ".join(_C[k] for k in ks)
        source = ("_deriv_for(_block)" if (stage, hook) == ("plant", "deriv") else
                  f"getattr(_block.{hook}, 'py_func', _block.{hook})")
        lines += [f"_{hook} = _inline({source})", "",
                  f"@cfunc(types.void({sig}), cache=True, error_model='numpy', _nrt=False)",
                  f"def {hook}({', '.join(cparams)}):",
                  f"    _{hook}({', '.join(inner)})", ""]
    return "\n".join(lines)


def wrapper_module(stage: str, module: ModuleType) -> ModuleType:
    """The generated C entry points of a block module (written once per its content)."""
    key = _jit.module_key(module.__name__)
    name = f"fjrun_abi_{stage}_{module.__name__.replace('.', '_')}_{key}"
    mod = sys.modules.get(name)
    if mod is not None:
        return mod
    # the block, the helpers it calls and the intrinsics they use
    _jit.activate(module.__name__, __name__, "fjrun.blocks.plants.flexible")
    text = _wrapper_source(stage, module.__name__)
    folder = _folder()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.py"
    if not path.is_file() or path.read_text() != text:
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(text)
        os.replace(tmp, path)
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


_addresses: dict[tuple[str, str], tuple[int, ...]] = {}


def addresses(stage: str, module: ModuleType) -> tuple[int, ...]:
    """The hook addresses of a block module in this process (compiled on first use)."""
    python = _jit.no_jit()
    key = (stage, module.__name__, python)
    got = _addresses.get(key)
    if got is not None:
        return got
    noop = {hook for hook, _, _ in HOOKS[stage] if (stage, hook) in _OPTIONAL
            and _is_noop(getattr(module, hook))}
    if python:
        got = tuple(0 if hook in noop else _py_address(_no_dx_adapter(
            stage, hook, _hook(stage, hook, module))) for hook, _, _ in HOOKS[stage])
    else:
        wrap = wrapper_module(stage, module)
        with _jit.compile_notice(f"the {stage} block {module.__name__}", 10.0):
            got = tuple(0 if hook in noop else int(getattr(wrap, hook).address)
                        for hook, _, _ in HOOKS[stage])
    _addresses[key] = got
    return got


def _hook(stage: str, hook: str, module: ModuleType):
    """The plain function of a hook (the plant's derivative is made from its model)."""
    if (stage, hook) == ("plant", "deriv"):
        from fjrun.blocks.plants.flexible import deriv_for

        return deriv_for(module)
    return getattr(module, hook)


# hooks the loop skips when their address is 0: a controller's update that does nothing
_OPTIONAL = {("controller", "update")}


def _is_noop(fn) -> bool:
    """Whether ``fn`` (a kernel or its dispatcher) only returns None (its body is a
    docstring and ``return``): then the loop need not call it."""
    import dis

    fn = getattr(fn, "py_func", fn)
    code = getattr(fn, "__code__", None)
    if code is None:
        return False
    ops = [i for i in dis.get_instructions(code) if i.opname not in ("RESUME", "NOP")]
    if len(ops) == 1 and ops[0].opname == "RETURN_CONST":
        return ops[0].argval is None
    return (len(ops) == 2 and ops[0].opname == "LOAD_CONST" and ops[0].argval is None
            and ops[1].opname == "RETURN_VALUE")


_adapters: dict[int, object] = {}


def _no_dx_adapter(stage, hook, fn):
    """``fn`` with the stage signature (a sensor's measure and an actuator's apply take
    no dx): what the plain-Python table calls."""
    if (stage, hook) not in _NO_DX:
        return fn
    adapted = _adapters.get(id(fn))
    if adapted is None:
        def adapted(t, x, dx, y, w, it, fp, b):
            fn(t, x, y, w, it, fp, b)

        _adapters[id(fn)] = adapted
    return adapted


def bind_hooks(it, first: int, stage: str, module: ModuleType) -> None:
    """Write a module's hook addresses (HOOKS[stage] order) into it[first:]."""
    for k, addr in enumerate(addresses(stage, module)):
        it[first + k] = addr


def bind_block(it, base: int, stage: str, module: ModuleType) -> None:
    """Write the block's hook addresses into its row of ``it`` (at ``base``)."""
    bind_hooks(it, base + B_FN, stage, module)


def source_digest(module: ModuleType) -> str:
    """A digest of a block module's own source (what a run's identity records)."""
    path = getattr(module, "__file__", None)
    if not path:
        return ""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]
