"""The interpreter: walks the plan's steps one by one, for analysis and fault location.

Slower than the generated backends and never used to integrate: it evaluates the same steps
with an explicit parameter vector, optional perturbations of block inputs (linearisation),
checks every value it produces (diagnosis of a NaN), and catches a kernel that raises or
returns the wrong number of values (fault location).
"""

from __future__ import annotations

import contextlib
from collections.abc import Mapping

import numpy as np

from blocksim.plan import ExecutionPlan, Step
from blocksim.plan.steps import DERIVATIVES


def evaluate(plan: ExecutionPlan, t: float, X: np.ndarray, P: np.ndarray, *,
             input_offset: Mapping[int, np.ndarray] | None = None,
             check: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Outputs ``Y`` and derivatives ``dX`` at (t, X) with parameter vector ``P``.

    ``input_offset`` maps a leaf index to an array added to that leaf's gathered input (for
    linearisation at input ports). With ``check=True`` the first non-finite output or
    derivative raises ``FloatingPointError`` naming the block and port.
    """
    lay = plan.layout
    Y = np.zeros(lay.n_outputs)
    dX = np.zeros(lay.n_states)
    off = input_offset or {}

    def u_of(step: Step) -> np.ndarray:
        u = Y[step.u]
        if step.leaf in off:
            u = u + off[step.leaf]
        return u

    for step in plan.output_steps:
        li = step.leaf
        y = np.asarray(step.full_kernel(t, X[step.x], u_of(step), P[step.p]),
                       dtype=float).reshape(-1)
        base = lay.leaf_out[li].start
        for p in step.ports:
            o = lay.out_offset[(li, p)]
            n = step.block.output_ports[p].size
            Y[o:o + n] = y[o - base:o - base + n]
            if check and not np.all(np.isfinite(Y[o:o + n])):
                raise FloatingPointError(f"{step.label}.{p}")
    for step in plan.derivative_steps:
        dX[step.x] = step.full_kernel(t, X[step.x], u_of(step), P[step.p])
        if check and not np.all(np.isfinite(dX[step.x])):
            raise FloatingPointError(f"{step.label} (derivative)")
    return Y, dX


def raises_for_non_finite(exc: BaseException) -> bool:
    """Whether ``exc`` is Python's float arithmetic refusing a non-finite result.

    ``math.sin(inf)`` and ``math.log(-1.0)`` raise ``ValueError: math domain error``,
    ``math.exp(1000.0)`` and ``10.0 ** 400`` raise ``OverflowError`` where the compiled path
    (and IEEE arithmetic) gives NaN or Inf: such a kernel is where a value became non-finite.
    A division by zero is not one of them: it raises on both paths.
    """
    if isinstance(exc, (OverflowError, FloatingPointError)):
        return True
    if type(exc) is ValueError:
        msg = str(exc)
        # 3.11: "math domain error"; newer: "expected a finite input, got inf" and the like.
        return msg == "math domain error" or (msg.startswith("expected a") and "input" in msg)
    return False


def step_port(step: Step) -> str:
    """The port a failure of ``step`` is reported at: its only output port, ``"outputs"``
    when it computes several, ``"derivative"`` for a derivatives step."""
    if step.kind == DERIVATIVES:
        return "derivative"
    return step.ports[0] if len(step.ports) == 1 else "outputs"


def fault_port(plan: ExecutionPlan, block: str, kind: str) -> str:
    """:func:`step_port` of the step of ``block`` whose ``kind`` (``"outputs"`` or
    ``"derivatives"``, as :func:`locate_fault` names it) failed."""
    steps = plan.derivative_steps if kind == "derivatives" else plan.output_steps
    for step in steps:
        if step.label == block:
            return step_port(step)
    return "derivative" if kind == "derivatives" else "outputs"


def diagnose(plan: ExecutionPlan, t: float, X: np.ndarray,
             P: np.ndarray) -> tuple[str, str, str] | None:
    """Where the first non-finite value appears at (t, X): (block, port, detail) or None.

    ``detail`` is the block's own explanation (:meth:`Block.explain`), or ``""``. A kernel that
    raises here (the plain Python ``math.sin(inf)`` where the compiled kernel gave NaN) is
    where the value became non-finite; its error is part of ``detail``. Never raises for a
    block's sake: the diagnosis must not hide the failure it explains.
    """
    lay = plan.layout
    for step in plan.derivative_steps:
        if not np.all(np.isfinite(X[step.x])):
            return step.label, "state", ""
    Y = np.zeros(lay.n_outputs)
    found: tuple[Step, str, str] | None = None
    for step in plan.output_steps:
        li = step.leaf
        try:
            y = np.asarray(step.full_kernel(t, X[step.x], Y[step.u], P[step.p]),
                           dtype=float).reshape(-1)
        except Exception as exc:  # noqa: BLE001 - the block that raised is the answer
            found = step, step_port(step), f"{type(exc).__name__}: {exc}"
            break
        base = lay.leaf_out[li].start
        for port in step.ports:
            o = lay.out_offset[(li, port)]
            n = step.block.output_ports[port].size
            Y[o:o + n] = y[o - base:o - base + n]
            if found is None and not np.all(np.isfinite(Y[o:o + n])):
                found = step, port, ""
        if found is not None:
            break
    for step in plan.derivative_steps if found is None else ():
        try:
            d = np.asarray(step.full_kernel(t, X[step.x], Y[step.u], P[step.p]), dtype=float)
        except Exception as exc:  # noqa: BLE001
            found = step, "derivative", f"{type(exc).__name__}: {exc}"
            break
        if not np.all(np.isfinite(d)):
            found = step, "derivative", ""
            break
    if found is None:
        return None
    step, port, error = found
    li = step.leaf
    if not error:
        # The explanation may read any input: give it every output of the point (a later
        # block that raises leaves the partial Y, which holds this block's inputs).
        with contextlib.suppress(Exception):
            Y, _ = evaluate(plan, t, X, P)
    try:
        explained = lay.blocks[li].explain(t, X[lay.leaf_x[li]], Y[lay.gather[li]],
                                           P[lay.leaf_p[li]]) or ""
    except Exception as exc:  # noqa: BLE001 - an explanation must never hide the failure
        explained = f"(explain() failed: {exc})"
    return step.label, port, "; ".join(part for part in (explained, error) if part)


def locate_fault(plan: ExecutionPlan, t: float, X: np.ndarray,
                 P: np.ndarray) -> tuple[str, str, BaseException] | None:
    """Which block function raises at (t, X): (block, "outputs"|"derivatives", error).

    Also flags a kernel that returns a bare scalar where a tuple or array is required.
    Scalar kernels get lists of Python floats, as in the run, so that they fail the same
    way (``1.0 / 0.0`` raises on floats; on numpy scalars it only warns).
    """
    lay = plan.layout
    Y = np.zeros(lay.n_outputs)

    def args(step: Step) -> tuple:
        x, u, p = X[step.x], Y[step.u], P[step.p]
        if step.scalar:
            return t, x.tolist(), u.tolist(), p.tolist()
        return t, x, u, p

    for step in plan.output_steps:
        li = step.leaf
        try:
            y = step.full_kernel(*args(step))
            if np.ndim(y) == 0:
                raise TypeError("outputs() returned a bare scalar; return a tuple such as "
                                "(value,) or an array")
            y = np.asarray(y, dtype=float).reshape(-1)
            want = step.n_full
            if y.size != want:
                raise ValueError(f"outputs() returned {y.size} values; the output ports "
                                 f"declare {want}")
            Y[lay.leaf_out[li]] = y
        except Exception as exc:
            return step.label, "outputs", exc
    for step in plan.derivative_steps:
        try:
            d = step.full_kernel(*args(step))
            if np.ndim(d) == 0:
                raise TypeError("derivatives() returned a bare scalar; return a tuple such "
                                "as (value,) or an array")
            np.asarray(d, dtype=float).reshape(step.n_values)
        except Exception as exc:
            return step.label, "derivatives", exc
    return None


def hit(plan: ExecutionPlan, t: float, X: np.ndarray, P: np.ndarray, due: np.ndarray, *,
        check: bool = False) -> np.ndarray:
    """One sample hit at ``t`` on ``X`` in place (the semantics of
    :mod:`blocksim.plan.hybrid`; ``due`` as in :mod:`blocksim.run.hits`); returns ``Y``.

    With ``check=True`` the first non-finite or raising evaluation raises
    ``FloatingPointError(block, port or "update", detail)``.
    """
    lay = plan.layout
    Y = np.zeros(lay.n_outputs)

    def run(step: Step, what: str) -> np.ndarray:
        try:
            v = np.asarray(step.full_kernel(t, X[step.x], Y[step.u], P[step.p]),
                           dtype=float).reshape(-1)
        except Exception as exc:
            if not check:
                raise
            raise FloatingPointError(step.label, what, f"{type(exc).__name__}: {exc}") from exc
        if check and not np.all(np.isfinite(v)):
            raise FloatingPointError(step.label, what, "")
        return v

    for h in plan.hit_steps:
        live = h.rate < 0 or due[h.rate] != 0
        step = h.step if live else h.held
        y = run(step, step_port(step))
        base = lay.leaf_out[step.leaf].start
        for st in step.stores:
            a = st.dst - base
            Y[st.dst:st.dst + st.size] = y[a:a + st.size]
        if live:
            for la in h.latch:
                X[la.dst:la.dst + la.size] = Y[la.src:la.src + la.size]
    new = [(up, run(up, "update")) for up in plan.update_steps if due[up.rate] == 1]
    for grp in plan.groups:
        if due[grp.rate] == 1:
            new += group_step(plan, grp, t, X, Y, P)
    for up, xn in new:
        X[up.x] = xn
    return Y


def group_step(plan: ExecutionPlan, grp: object, t: float, X: np.ndarray, Y: np.ndarray,
               P: np.ndarray) -> list[tuple[Step, np.ndarray]]:
    """One step of a sampled group (:class:`~blocksim.plan.hybrid.SampledGroup`) from
    ``(t, X)``: its outputs re-evaluated at every stage, the other signals of ``Y`` held.
    Returns ``(derivative step, new state)`` pairs."""
    lay = plan.layout
    T = grp.period  # type: ignore[attr-defined]
    Ys = Y.copy()

    def f(tt: float, xs: np.ndarray) -> np.ndarray:
        d = np.zeros(X.size)
        for st in grp.output_steps:  # type: ignore[attr-defined]
            y = np.asarray(st.full_kernel(tt, xs[st.x], Ys[st.u], P[st.p]),
                           dtype=float).reshape(-1)
            base = lay.leaf_out[st.leaf].start
            for sto in st.stores:
                a = sto.dst - base
                Ys[sto.dst:sto.dst + sto.size] = y[a:a + sto.size]
        for st in grp.derivative_steps:  # type: ignore[attr-defined]
            d[st.x] = np.asarray(st.full_kernel(tt, xs[st.x], Ys[st.u], P[st.p]),
                                 dtype=float).reshape(-1)
        return d

    x0 = X.copy()
    k1 = f(t, x0)
    if grp.method == "euler":  # type: ignore[attr-defined]
        xn = x0 + T * k1
    else:
        k2 = f(t + 0.5 * T, x0 + 0.5 * T * k1)
        k3 = f(t + 0.5 * T, x0 + 0.5 * T * k2)
        k4 = f(t + T, x0 + T * k3)
        xn = x0 + (T / 6.0) * ((k1 + k4) + (k2 + k3) * 2.0)
    return [(st, xn[st.x]) for st in grp.derivative_steps]  # type: ignore[attr-defined]


def diagnose_hit(plan: ExecutionPlan, t: float, X: np.ndarray, P: np.ndarray,
                 due: np.ndarray) -> tuple[str, str, str] | None:
    """Where a sample hit at ``t`` from state ``X`` (not changed) first produces a
    non-finite value: (block, port or ``"update"``, detail), or ``None``."""
    try:
        hit(plan, t, np.array(X, dtype=float), P, due, check=True)
    except FloatingPointError as err:
        blk, port, detail = err.args
        return blk, port, detail
    return None


__all__ = ["diagnose", "diagnose_hit", "evaluate", "fault_port", "hit", "locate_fault",
           "raises_for_non_finite", "step_port"]
