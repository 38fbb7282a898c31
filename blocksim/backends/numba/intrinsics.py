"""numba intrinsics used by the generated module (imported only on the fast path)."""

from __future__ import annotations

from typing import Any

from numba import types
from numba.core import cgutils
from numba.extending import intrinsic
from numba.np.arrayobj import make_array, populate_array


@intrinsic
def view(typingctx, arr, start, stop):
    """``arr[start:stop]`` of a contiguous 1-D array, borrowing ``arr``'s memory.

    The engine hands each kernel slices of X, P and the work array. An ordinary slice
    carries a reference to its parent's memory, counted with an atomic increment and
    decrement per slice and per call (a few dozen per right-hand side, most of which numba
    cannot prove redundant), and clamps its bounds against the parent's length at run time.
    This view has no reference (the parent outlives every call: the generated code copies
    each kernel's result out at once and never keeps a view) and a length that is a
    compile-time constant after inlining, so kernels' loops over ``len(x)`` unroll. The
    bounds are the engine's own layout, checked when the plan is generated.
    """
    if not (isinstance(arr, types.Array) and arr.ndim == 1 and arr.layout == "C"):
        return None
    if not (isinstance(start, types.Integer) and isinstance(stop, types.Integer)):
        return None

    def codegen(context, builder, signature, args):
        aryty = signature.args[0]
        src = make_array(aryty)(context, builder, value=args[0])
        out = make_array(aryty)(context, builder)
        lo = context.cast(builder, args[1], signature.args[1], types.intp)
        hi = context.cast(builder, args[2], signature.args[2], types.intp)
        itemsize = src.itemsize
        populate_array(out, data=builder.gep(src.data, [lo]), shape=[builder.sub(hi, lo)],
                       strides=[itemsize], itemsize=itemsize, meminfo=None, parent=None)
        return out._getvalue()

    return arr(arr, start, stop), codegen


def _pointer_call(name: str, expected: tuple[Any, ...]) -> Any:
    """An intrinsic ``name(addr, *args)`` calling the compiled function at address ``addr``
    with numba's own calling convention (what a linked call does, through a pointer instead
    of a symbol), for arguments of exactly the types ``expected`` (anything else does not
    type). Exceptions the callee raises propagate to the caller as from a linked call. The
    callee must be compiled for exactly these types and return nothing (the generated
    module's explicit signatures; :func:`address`)."""

    def typing(addr: Any, argtys: tuple[Any, ...]) -> Any:
        if not isinstance(addr, types.Integer) or argtys != expected:
            return None

        def codegen(context, builder, signature, args):  # noqa: ANN001, ANN202 - numba's
            fnty = context.call_conv.get_function_type(types.none, expected)
            fnptr = builder.inttoptr(args[0], fnty.as_pointer())
            status, _ = context.call_conv.call_function(builder, fnptr, types.none, expected,
                                                        args[1:])
            with cgutils.if_unlikely(builder, status.is_error):
                context.call_conv.return_status_propagate(builder, status)
            return context.get_dummy_value()

        return types.none(addr, *argtys), codegen

    if len(expected) == 5:
        def typer(typingctx, addr, a0, a1, a2, a3, a4):  # noqa: ANN001, ANN202 - numba's
            return typing(addr, (a0, a1, a2, a3, a4))
    else:
        def typer(typingctx, addr, a0, a1, a2, a3, a4, a5):  # noqa: ANN001, ANN202
            return typing(addr, (a0, a1, a2, a3, a4, a5))

    typer.__name__ = typer.__qualname__ = name
    return intrinsic(typer)


_ARR = types.Array(types.float64, 1, "C")
#: ``call_evaluate(addr, t, X, dX, P, W, mode)``: a generated module's ``evaluate``.
call_evaluate = _pointer_call("call_evaluate", (types.float64, _ARR, _ARR, _ARR, _ARR,
                                                types.int64))
#: ``call_guards(addr, t, X, P, W, G)``: a generated module's ``guards``.
call_guards = _pointer_call("call_guards", (types.float64, _ARR, _ARR, _ARR, _ARR))
#: ``call_hit(addr, t, X, P, W, D)``: a generated module's ``hit`` (``D``: int64 flags).
call_hit = _pointer_call("call_hit", (types.float64, _ARR, _ARR, _ARR,
                                      types.Array(types.int64, 1, "C")))


def address(dispatcher: Any) -> int:
    """The machine-code address of ``dispatcher``'s only compiled version (numba's calling
    convention, for :data:`call_evaluate` and its kin). The dispatcher must stay alive while the
    address is used (the compiled plan holds its module)."""
    sigs = dispatcher.signatures
    if len(sigs) != 1:
        raise RuntimeError(f"{dispatcher.py_func.__qualname__} has {len(sigs)} compiled "
                           "versions, not exactly one")
    cres = dispatcher.overloads[sigs[0]]
    return int(cres.library.get_pointer_to_function(cres.fndesc.mangled_name))
