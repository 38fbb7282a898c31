"""What went wrong in a run, in words: the block, port and time of a failure.

The integrators raise :class:`~blocksim.run.solvers.NonFinite` (a NaN or Inf), or
:class:`~blocksim.run.solvers.KernelFault` (a block function raised), or
:class:`~blocksim.run.solvers.SolverFailure` (scipy's solver gave up); here each becomes a
:class:`~blocksim.errors.SimulationError` naming where it happened, found by the interpreter
(:mod:`blocksim.backends.interpreter`) at the candidate points the integrator reports.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from blocksim.backends.interpreter import diagnose_hit, fault_port, raises_for_non_finite
from blocksim.errors import SimulationError
from blocksim.run.solvers import KernelFault, NonFinite, SolverFailure

if TYPE_CHECKING:
    from blocksim.compile import CompiledModel


def explain_failure(model: CompiledModel, P: np.ndarray, exc: Exception,
                    t_kept: float) -> SimulationError:
    """The :class:`SimulationError` for integrator exception ``exc`` of a run with parameter
    vector ``P`` whose result is kept up to ``t_kept``.

    Never raises for the model's sake: a diagnosis that fails itself still gives a
    :class:`SimulationError` (block ``"?"``), so the partial result is kept and saved.
    """
    where_file = f"{model.source}: " if model.source else ""
    kept = f"; the result up to t = {t_kept:.6g} s is kept in err.result"
    if isinstance(exc, (NonFinite, KernelFault)) and exc.due is not None:
        # produced at a sample hit: walk the hit with the interpreter from the state before
        x = exc.x_good if isinstance(exc, NonFinite) else exc.x
        try:
            where = diagnose_hit(model.plan, exc.t, x, P, exc.due)
        except Exception as e:  # noqa: BLE001 - the diagnosis must not hide the failure
            where = ("?", "?", f"the diagnosis failed: {type(e).__name__}: {e}")
        if where is not None or isinstance(exc, NonFinite):
            blk, port, detail = where if where else ("?", "update", "")
            if isinstance(exc, KernelFault) and not raises_for_non_finite(exc.exc):
                return SimulationError(
                    f"{where_file}block '{blk}' failed in {port} at the sample hit t = "
                    f"{exc.t:.6g} s: {type(exc.exc).__name__}: {exc.exc}{kept}",
                    time=exc.t, block=blk, port=port)
            return _non_finite(where_file, blk, port, exc.t, detail, kept)
    if isinstance(exc, NonFinite):
        try:
            where = _locate_non_finite(model, P, exc)
        except Exception as e:  # noqa: BLE001 - the diagnosis must not hide the failure
            where = ("?", "?", f"the diagnosis failed: {type(e).__name__}: {e}")
        blk, port, detail = where if where else ("?", "?", "")
        return _non_finite(where_file, blk, port, exc.t, detail, kept)
    if isinstance(exc, KernelFault):
        found, t_fail = None, exc.t
        try:
            for tc, xc in exc.candidates:
                found = model.locate_fault(tc, xc, P)
                if found:
                    t_fail = tc
                    break
        except Exception:  # noqa: BLE001 - the diagnosis must not hide the failure
            found, t_fail = None, exc.t
        if found:
            blk, kind, err = found
            if raises_for_non_finite(err):
                # Python's math refusing NaN/Inf (the compiled path gives them): a
                # non-finite value, named as on the compiled path.
                port = fault_port(model.plan, blk, kind)
                return _non_finite(where_file, blk, port, t_fail,
                                   f"{type(err).__name__}: {err}", kept)
            what = (f"block '{blk}' failed in {kind}() at t = {t_fail:.6g} s: "
                    f"{type(err).__name__}: {err}")
        else:
            blk, kind = "?", "?"
            what = f"a block function failed at t = {exc.t:.6g} s: {exc}"
        return SimulationError(f"{where_file}{what}{kept}", time=t_fail, block=blk, port=kind)
    if isinstance(exc, SolverFailure):
        return SimulationError(f"{where_file}{exc}", time=exc.t)
    raise TypeError(f"not an integrator failure: {exc!r}")


def _locate_non_finite(model: CompiledModel, P: np.ndarray,
                       exc: NonFinite) -> tuple[str, str, str] | None:
    """The first of the failure's candidate points where the interpreter finds the value."""
    return (model.diagnose(exc.t, exc.x_good, P)
            or (model.diagnose(exc.t, exc.x_bad, P) if exc.x_bad is not None else None)
            or model.diagnose(exc.t_good, exc.x_good, P))


def _non_finite(where_file: str, blk: str, port: str, t: float, detail: str,
                kept: str) -> SimulationError:
    detail = f" ({detail})" if detail else ""
    msg = (f"{where_file}non-finite value (NaN or Inf) in block '{blk}', {port}, at "
           f"t = {t:.6g} s{detail}{kept}")
    return SimulationError(msg, time=t, block=blk, port=port)


#: The integrator exceptions :func:`explain_failure` turns into words.
RUN_FAILURES = (NonFinite, KernelFault, SolverFailure)

__all__ = ["RUN_FAILURES", "explain_failure"]
