"""LAPACK's LU from compiled code: the routines ``scipy.linalg.lu_factor`` / ``lu_solve`` call.

scipy's Radau factors its iteration matrices with ``lu_factor`` (LAPACK ``dgetrf`` /
``zgetrf``) and solves with ``lu_solve`` (``dgetrs`` / ``zgetrs``). The compiled Radau loop
(:mod:`blocksim.backends.numba.radau`) calls the very same routines, the ones
``scipy.linalg.cython_lapack`` exports, through their addresses: :func:`addresses` gives them
as an int64 array the loop takes as an argument, and :data:`c_call6` / :data:`c_call9` call
an address with the data pointers of their array arguments (LAPACK takes every argument by
pointer). An address passed as an argument, not a ctypes function captured as a global,
keeps the loop cacheable by numba (a captured pointer is a "dynamic global" numba will not
cache).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic
from numba.np.arrayobj import make_array

#: The routines, in the order of :func:`addresses`.
ROUTINES = ("dgetrf", "dgetrs", "zgetrf", "zgetrs")


def _c_call(name: str, n_args: int) -> Any:
    """An intrinsic ``name(addr, a0, ..., a{n_args - 1})``: calls the C function at ``addr``
    (returning nothing) with the data pointers of the arrays ``a0 ...``."""

    def typing(addr: Any, argtys: tuple[Any, ...]) -> Any:
        if not isinstance(addr, types.Integer) or not all(
                isinstance(a, types.Array) for a in argtys):
            return None

        def codegen(context, builder, signature, args):  # noqa: ANN001, ANN202 - numba's
            i8p = ir.IntType(8).as_pointer()
            ptrs = [builder.bitcast(make_array(ty)(context, builder, value=v).data, i8p)
                    for ty, v in zip(signature.args[1:], args[1:], strict=True)]
            fnty = ir.FunctionType(ir.VoidType(), [i8p] * len(ptrs))
            fn = builder.inttoptr(args[0], fnty.as_pointer())
            builder.call(fn, ptrs)
            return context.get_dummy_value()

        return types.none(addr, *argtys), codegen

    if n_args == 6:
        def typer(typingctx, addr, a0, a1, a2, a3, a4, a5):  # noqa: ANN001, ANN202
            return typing(addr, (a0, a1, a2, a3, a4, a5))
    else:
        def typer(typingctx, addr, a0, a1, a2, a3, a4, a5, a6, a7, a8):  # noqa: ANN001, ANN202
            return typing(addr, (a0, a1, a2, a3, a4, a5, a6, a7, a8))

    typer.__name__ = typer.__qualname__ = name
    return intrinsic(typer)


#: ``c_call6(addr, m, n, a, lda, ipiv, info)``: ``?getrf``.
c_call6 = _c_call("c_call6", 6)
#: ``c_call9(addr, trans, n, nrhs, a, lda, ipiv, b, ldb, info)``: ``?getrs``.
c_call9 = _c_call("c_call9", 9)


@intrinsic
def fma(typingctx, x, y, z):
    """``x * y + z`` rounded once (LLVM's ``llvm.fma.f64``: the FMA instruction numpy's SIMD
    complex multiplication uses where the CPU has one, and a correctly rounded libm call
    where it has not)."""
    if not all(isinstance(a, types.Float) for a in (x, y, z)):
        return None

    def codegen(context, builder, signature, args):  # noqa: ANN001, ANN202 - numba's
        f64 = ir.DoubleType()
        vals = [context.cast(builder, v, ty, types.float64)
                for v, ty in zip(args, signature.args, strict=True)]
        fn = builder.module.declare_intrinsic("llvm.fma", [f64],
                                              ir.FunctionType(f64, [f64, f64, f64]))
        return builder.call(fn, vals)

    return types.float64(x, y, z), codegen


def addresses() -> np.ndarray:
    """The addresses of ``scipy.linalg.cython_lapack``'s :data:`ROUTINES` (int64)."""
    import ctypes

    from numba.extending import get_cython_function_address

    out = []
    for name in ROUTINES:
        addr = get_cython_function_address("scipy.linalg.cython_lapack", name)
        out.append(ctypes.cast(addr, ctypes.c_void_p).value if not isinstance(addr, int)
                   else addr)
    return np.array(out, dtype=np.int64)


__all__ = ["ROUTINES", "addresses", "c_call6", "c_call9", "fma"]
