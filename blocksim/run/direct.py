"""The adaptive solvers' right-hand side and Jacobian on a compiled run, without detours.

scipy's solvers call ``fun(t, x)`` tens of thousands of times a run (Van der Pol at
mu = 1000, Radau, rtol 1e-9: 37,504 calls), so each Python call level between the solver and
the compiled kernel costs about a microsecond per evaluation. :func:`direct_rhs` is the whole
wrapper: the time clamped below the piece's end, the compiled kernel, which checks the
finiteness of ``x`` and ``x'`` itself, and the failures passed to the solver loop's ``fault``.
:func:`bound_jacobian` hands a Jacobian that can take the run's own signals (the compiled
``outputs``, one call instead of one Python kernel call per block) those outputs.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

#: ``(kernel, P, W, n)``: ``kernel(t, x, dx, P, W)`` writes ``x'`` into ``dx`` (``n``
#: values) and returns whether ``x`` and ``dx`` are all finite.
CompiledRhs = tuple[Callable[..., bool], np.ndarray, np.ndarray, int]


def compiled_rhs(rhs: Callable) -> CompiledRhs | None:
    """The parts of ``rhs`` when it is the ``rhs_checked`` method of a compiled run
    (:class:`~blocksim.backends.numba.run.FastRun`: ``plan.prepare_finite()`` with the
    run's ``P`` and ``W``), else ``None``."""
    if getattr(getattr(rhs, "__func__", None), "__name__", "") != "rhs_checked":
        return None
    run = getattr(rhs, "__self__", None)
    plan = getattr(run, "plan", None)
    if not (hasattr(plan, "prepare_finite") and hasattr(run, "P") and hasattr(run, "W")):
        return None
    return plan.prepare_finite(), run.P, run.W, int(run.n_states)


def direct_rhs(parts: CompiledRhs, b: float,
               fault: Callable[[float, np.ndarray, Exception | None], None],
               general: Callable[[float, np.ndarray], np.ndarray]
               ) -> Callable[[float, np.ndarray], np.ndarray]:
    """``fun(t, x) -> x'`` (a new array) for scipy's solvers inside a piece ending at ``b``
    (time clamped just below ``b``) on the compiled kernel ``parts``
    (:func:`compiled_rhs`). A non-finite value or a raising kernel calls ``fault(t, x,
    exc)`` (``exc`` is ``None`` for a non-finite value), which raises. A strided state is
    copied first; one that is not float64 goes through ``general``."""
    kernel, P, W, n = parts
    b_minus = math.nextafter(b, -math.inf)
    empty = np.empty
    f64 = np.float64
    # scipy's num_jac (BDF, Radau without a Jacobian) passes the columns of its perturbed
    # states, strided views: as they are, each failed the kernel's signature (about a
    # millisecond of numba's dispatch) before the general path took it. A contiguous array
    # comes back as it is (tens of nanoseconds); a strided one is copied.
    contiguous = np.ascontiguousarray

    def fun(t: float, x: np.ndarray) -> np.ndarray:
        dx = empty(n)
        x = contiguous(x)
        try:
            ok = kernel(t if t < b else b_minus, x, dx, P, W)
        except Exception as exc:
            if not (isinstance(x, np.ndarray) and x.dtype == f64 and x.flags.c_contiguous):
                return general(t, x)
            fault(t, x, exc)
            raise
        if not ok:
            fault(t, x, None)
        return dx
    return fun


def bound_jacobian(jac: dict[str, Any] | None, outputs: Callable[[float, np.ndarray],
                                                                 np.ndarray],
                   compiled: bool) -> dict[str, Any]:
    """The implicit solvers' Jacobian options ``jac`` (``jac``, ``jac_sparsity``) with a
    Jacobian function that can take the run's signals (a ``with_outputs`` method, as
    :class:`~blocksim.analysis.coupling.StateJacobian` has) bound to the run's
    ``outputs(t, x) -> Y`` (of a ``compiled`` run: its elimination compiled too)."""
    opts = dict(jac or {})
    bind = getattr(opts.get("jac"), "with_outputs", None)
    if bind is not None:
        opts["jac"] = bind(outputs, compiled)
    return opts


__all__ = ["CompiledRhs", "bound_jacobian", "compiled_rhs", "direct_rhs"]
