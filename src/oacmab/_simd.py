"""A float64 SIMD vector for compiled code: ``VW`` lanes that Numba keeps in registers.

Numba's loop vectoriser only vectorises innermost loops and Numba leaves LLVM's SLP
vectoriser off, so an accumulator that runs over an inner reduction loop (a dot product in a
Cholesky factorisation, say) round-trips through memory once per term. This module gives
compiled code an explicit vector value instead: ``vload``/``vstore`` move ``VW`` consecutive
float64 of a C-contiguous array, ``+ - * /`` act lane by lane, and a handful of intrinsics cover
the rest. ``VW = 16`` is lowered by LLVM to four 256-bit (or two 512-bit) registers, which
gives four independent dependency chains per operation: enough to hide the latency of the
adds. Every operation is the IEEE operation of its scalar counterpart, lane by lane (no
fast-math), so a lane computes bitwise what the scalar code computes.
"""

from __future__ import annotations

import operator
from typing import Any

from llvmlite import ir
from numba import types
from numba.core import cgutils, cpu
from numba.extending import intrinsic, models, overload, register_model

#: Lanes per vector.
VW = 16

#: Options of compiled functions that allocate nothing: they run without Numba's runtime, so
#: no reference counts are taken on their array arguments at each call (two atomic operations
#: per array per call). ``_nrt`` is an option of Numba's CPU target (0.60 to 0.68 at least);
#: where a Numba release no longer has it, the functions compile with the runtime (the same
#: results, a little slower).
RUNTIME_FREE: dict[str, bool] = (
    {"_nrt": False} if hasattr(getattr(cpu, "CPUTargetOptions", None), "_nrt") else {}
)

_F64 = ir.DoubleType()
_I64 = ir.IntType(64)
_VEC = ir.VectorType(_F64, VW)
_IVEC = ir.VectorType(_I64, VW)


class F64Vec(types.Type):
    """Numba type of a vector of ``VW`` float64."""

    def __init__(self) -> None:
        super().__init__(name=f"F64Vec{VW}")


f64vec = F64Vec()


@register_model(F64Vec)
class _F64VecModel(models.PrimitiveModel):
    def __init__(self, dmm: Any, fe_type: Any) -> None:
        super().__init__(dmm, fe_type, _VEC)  # type: ignore[no-untyped-call]


def _address(context: Any, builder: Any, aryty: Any, ary: Any, offset: Any) -> Any:
    data = context.make_array(aryty)(context, builder, ary).data
    return builder.bitcast(builder.gep(data, [offset]), _VEC.as_pointer())


def _vload_typing(typingctx, arr, offset):  # type: ignore[no-untyped-def]  # pragma: no cover
    """The ``VW`` float64 at flat positions ``offset .. offset + VW - 1`` of a C-contiguous
    array (no bounds check)."""
    if not (isinstance(arr, types.Array) and arr.dtype == types.float64 and arr.layout == "C"):
        return None

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        return builder.load(
            _address(context, builder, signature.args[0], args[0], args[1]), align=8
        )

    return f64vec(arr, types.intp), codegen


vload: Any = intrinsic(_vload_typing)


def _vstore_typing(typingctx, arr, offset, value):  # type: ignore[no-untyped-def]  # pragma: no cover
    """Store ``value`` at flat positions ``offset .. offset + VW - 1`` (no bounds check)."""
    if not (
        isinstance(arr, types.Array)
        and arr.dtype == types.float64
        and arr.layout == "C"
        and value == f64vec
    ):
        return None

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        ptr = _address(context, builder, signature.args[0], args[0], args[1])
        builder.store(args[2], ptr, align=8)
        return context.get_dummy_value()

    return types.none(arr, types.intp, f64vec), codegen


vstore: Any = intrinsic(_vstore_typing)


def _vsplat_typing(typingctx, x):  # type: ignore[no-untyped-def]  # pragma: no cover
    """A vector with every lane equal to the float ``x``."""

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        value = context.cast(builder, args[0], signature.args[0], types.float64)
        vec = ir.Constant(_VEC, ir.Undefined)
        for i in range(VW):
            vec = builder.insert_element(vec, value, ir.Constant(ir.IntType(32), i))
        return vec

    return f64vec(x), codegen


vsplat: Any = intrinsic(_vsplat_typing)


def _binary(op: str) -> Any:
    @intrinsic
    def impl(typingctx, a, b):  # type: ignore[no-untyped-def]  # pragma: no cover
        if a != f64vec or b != f64vec:
            return None

        def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
            return getattr(builder, op)(args[0], args[1])

        return f64vec(f64vec, f64vec), codegen

    return impl


_vadd, _vsub, _vmul, _vdiv = (_binary(op) for op in ("fadd", "fsub", "fmul", "fdiv"))


def _unary_intrinsic(name: str) -> Any:
    @intrinsic
    def impl(typingctx, a):  # type: ignore[no-untyped-def]  # pragma: no cover
        if a != f64vec:
            return None

        def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
            fn = cgutils.get_or_insert_function(  # type: ignore[no-untyped-call]
                builder.module, ir.FunctionType(_VEC, [_VEC]), f"llvm.{name}.v{VW}f64"
            )
            return builder.call(fn, [args[0]])

        return f64vec(f64vec), codegen

    return impl


#: Lane-wise square root (IEEE, correctly rounded).
vsqrt = _unary_intrinsic("sqrt")
#: Lane-wise absolute value.
vabs = _unary_intrinsic("fabs")


def _where(pred: str) -> Any:
    @intrinsic
    def impl(typingctx, a, b, x, y):  # type: ignore[no-untyped-def]  # pragma: no cover
        if not all(t == f64vec for t in (a, b, x, y)):
            return None

        def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
            return builder.select(builder.fcmp_ordered(pred, args[0], args[1]), args[2], args[3])

        return f64vec(f64vec, f64vec, f64vec, f64vec), codegen

    return impl


#: ``where_lt(a, b, x, y)``: lane-wise ``x if a < b else y`` (False for NaN, like Python).
where_lt = _where("<")
#: ``where_gt(a, b, x, y)``: lane-wise ``x if a > b else y``.
where_gt = _where(">")


def _vpow2_typing(typingctx, k):  # type: ignore[no-untyped-def]  # pragma: no cover
    """``2.0 ** k`` lane-wise for integer-valued ``k`` in [-1022, 1023], built from its bits:
    ``((int64(k) + 1023) << 52)`` read as a float64 (exact)."""
    if k != f64vec:
        return None

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        ki = builder.fptosi(args[0], _IVEC)
        biased = builder.add(ki, ir.Constant(_IVEC, [1023] * VW))
        bits = builder.shl(biased, ir.Constant(_IVEC, [52] * VW))
        return builder.bitcast(bits, _VEC)

    return f64vec(f64vec), codegen


vpow2: Any = intrinsic(_vpow2_typing)


@overload(operator.add)
def _add(a, b):  # type: ignore[no-untyped-def]
    if a == f64vec and b == f64vec:
        return lambda a, b: _vadd(a, b)
    return None


@overload(operator.sub)
def _sub(a, b):  # type: ignore[no-untyped-def]
    if a == f64vec and b == f64vec:
        return lambda a, b: _vsub(a, b)
    return None


@overload(operator.mul)
def _mul(a, b):  # type: ignore[no-untyped-def]
    if a == f64vec and b == f64vec:
        return lambda a, b: _vmul(a, b)
    return None


@overload(operator.truediv)
def _truediv(a, b):  # type: ignore[no-untyped-def]
    if a == f64vec and b == f64vec:
        return lambda a, b: _vdiv(a, b)
    return None


@overload(operator.neg)
def _neg(a):  # type: ignore[no-untyped-def]
    if a == f64vec:
        # 0 - a differs from -a for a = 0 (sign of zero); -1 * a is the exact negation.
        return lambda a: _vmul(vsplat(-1.0), a)
    return None


def _fma_typing(typingctx, a, b, c):  # type: ignore[no-untyped-def]  # pragma: no cover
    """``a * b + c`` lane-wise with one rounding (IEEE fused multiply-add)."""
    if not (a == f64vec and b == f64vec and c == f64vec):
        return None

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        fn = cgutils.get_or_insert_function(  # type: ignore[no-untyped-call]
            builder.module, ir.FunctionType(_VEC, [_VEC, _VEC, _VEC]), f"llvm.fma.v{VW}f64"
        )
        return builder.call(fn, [args[0], args[1], args[2]])

    return f64vec(f64vec, f64vec, f64vec), codegen


vfma: Any = intrinsic(_fma_typing)


def _fnma_typing(typingctx, a, b, c):  # type: ignore[no-untyped-def]  # pragma: no cover
    """``c - a * b`` lane-wise with one rounding (fused negated multiply-add)."""
    if not (a == f64vec and b == f64vec and c == f64vec):
        return None

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        fn = cgutils.get_or_insert_function(  # type: ignore[no-untyped-call]
            builder.module, ir.FunctionType(_VEC, [_VEC, _VEC, _VEC]), f"llvm.fma.v{VW}f64"
        )
        return builder.call(fn, [builder.fneg(args[0]), args[1], args[2]])

    return f64vec(f64vec, f64vec, f64vec), codegen


vfnma: Any = intrinsic(_fnma_typing)
