"""Linear time-invariant blocks from python-control systems (the python-control bridge)."""

from __future__ import annotations

from typing import Any

import numpy as np

from blocksim.errors import DiagramError
from blocksim.library.discrete import DiscreteStateSpace
from blocksim.library.state_space import (
    P_SS_A,
    STATE_SPACE_PARAMS,
    state_space_outputs_into,
    state_space_states_into,
)
from blocksim.model.block import Block
from blocksim.model.ports import Port

#: ``p`` of an :class:`LTI`: the matrices row-major, sized by the instance (``A`` n x n, ``B``
#: n x m, ``C`` and ``D`` stacked for ``y``/``dy``/``ddy``): the kernels find ``B``, ``C`` and
#: ``D`` from ``len(x)``, ``len(u)`` and ``len(y)``, after ``A`` at ``P_LTI_A``.
LTI_PARAMS = STATE_SPACE_PARAMS
P_LTI_A = P_SS_A


class LTI(Block):
    """``x' = A x + B u``, ``y = C x + D u`` from a continuous ``control`` system.

    Build it from a ``control.TransferFunction`` or ``control.StateSpace`` (``LTI(sys)``), from
    ``num``/``den`` (SISO transfer function) or from ``A, B, C, D``. With ``n_derivatives=1``
    (or 2) the block also outputs ``dy = C x'`` (and ``ddy``), the exact time derivatives of
    ``y``, as long as the system's relative degree allows them without differentiating ``u``.

    SISO systems have scalar ports ``u`` and ``y``; others have vectors. ``u0`` starts the
    block at rest for a constant input ``u0`` (``x0 = -A^-1 B u0``), e.g. a reference filter
    that starts at the trim value instead of at zero.

    A discrete system (``dt > 0``, e.g. ``control.tf([0.1], [1, -0.9], 0.01)``) gives a
    ``DiscreteStateSpace`` (blocksim.library.discrete) at the period ``dt`` (same
    realisation, ``x0``/``u0``/units passed on; ``u0`` means ``x0 = (I - A)^-1 B u0``).
    """

    def __new__(cls, sys: Any = None, *args: Any, **kwargs: Any) -> Any:
        if cls is LTI and sys is not None and is_discrete_system(sys):
            if kwargs.get("n_derivatives", 0):
                raise DiagramError("LTI: n_derivatives needs a continuous system; this one is "
                                   f"discrete (dt = {sys.dt!r})")
            keep = {k: v for k, v in kwargs.items() if k in ("x0", "u0", "unit_in", "unit_out")}
            return DiscreteStateSpace.from_system(sys, **keep)
        return super().__new__(cls, sys, *args, **kwargs)

    def __init__(self, sys: Any = None, *, num: Any = None, den: Any = None, A: Any = None,
                 B: Any = None, C: Any = None, D: Any = None, x0: Any = None,
                 u0: Any = None, n_derivatives: int = 0, unit_in: str | None = None,
                 unit_out: str | None = None):
        # python-control is imported only for a control system object: a block from num/den
        # or matrices (every block of a diagram file) needs none, and importing it costs a
        # second or more of start-up.
        if sys is None:
            if num is not None or den is not None:
                if num is None or den is None:
                    raise DiagramError("LTI: give both num and den")
                A, B, C, D = tf_realisation(num, den)
            elif A is not None:
                A = np.atleast_2d(np.asarray(A, dtype=float))
                n = A.shape[0]
                if A.ndim != 2 or A.shape[1] != n:
                    raise DiagramError(f"LTI: A must be a square matrix, got shape {A.shape}")
                B = np.asarray(B, dtype=float).reshape(n, -1)
                C = np.asarray(C, dtype=float).reshape(-1, n)
                m, q = B.shape[1], C.shape[0]
                D = np.zeros((q, m)) if D is None else np.asarray(D, dtype=float).reshape(q, m)
            else:
                raise DiagramError("LTI: give a control system, num/den or A, B, C, D")
        else:
            A, B, C, D = control_realisation(sys)
        self.sys = sys
        self._abcd = (A, B, C, D)
        n, m, q = A.shape[0], B.shape[1], C.shape[0]
        if not (0 <= int(n_derivatives) <= 2):
            raise DiagramError("LTI: n_derivatives must be 0, 1 or 2")
        CB = C @ B
        if n_derivatives >= 1 and np.any(D != 0):
            # dy = C x' would miss the D u' term: the derivative is not available exactly.
            raise DiagramError("LTI: dy needs a strictly proper system (D must be 0)")
        if n_derivatives == 2 and np.any(CB != 0):
            raise DiagramError("LTI: ddy needs relative degree >= 2 (C B must be 0)")
        shp_u = () if m == 1 else (m,)
        shp_y = () if q == 1 else (q,)
        outs = {"y": Port(shp_y, unit=unit_out, reads=("u",) if np.any(D != 0) else ())}
        blocks = [C, D]
        if n_derivatives >= 1:
            outs["dy"] = Port(shp_y, reads=("u",) if np.any(CB != 0) else ())
            blocks += [C @ A, CB]
        if n_derivatives >= 2:
            outs["ddy"] = Port(shp_y, reads=("u",) if np.any(C @ A @ B != 0) else ())
            blocks += [C @ A @ A, C @ A @ B]
        # Output map stacked: [y; dy; ddy] = Cs x + Ds u
        Cs = np.vstack(blocks[0::2])
        Ds = np.vstack(blocks[1::2])
        x0v = np.zeros(n) if x0 is None else np.asarray(x0, dtype=float).reshape(-1)
        if u0 is not None:
            if x0 is not None:
                raise DiagramError("LTI: give x0 or u0, not both")
            try:
                x0v = -np.linalg.solve(A, B @ np.asarray(u0, dtype=float).reshape(m))
            except np.linalg.LinAlgError:
                raise DiagramError("LTI: u0 needs an invertible A (no pole at s = 0)") from None
        self._mats = (A, B, Cs, Ds)
        super().__init__(inputs={"u": Port(shp_u, unit=unit_in)}, outputs=outs, n_states=n,
                         params={"A": A, "B": B, "C": Cs, "D": Ds}, x0=x0v)

    scalar_kernel = True
    param_layout = LTI_PARAMS

    # The affine maps shared with the discrete state space (blocksim.library.state_space).
    outputs_into = staticmethod(state_space_outputs_into)
    derivatives_into = staticmethod(state_space_states_into)

    def jacobian(self, t, x, u, p):
        A, B, C, D = self._mats
        return {"dy_dx": C, "dy_du": D, "dx_dx": A, "dx_du": B}

    def config(self) -> dict[str, Any]:
        """Plain-data constructor arguments (A, B, C, D of the realisation used)."""
        A, B, C, D = self._abcd
        cfg = super().config()
        cfg.pop("sys", None)
        for k in ("num", "den"):
            cfg.pop(k, None)
        cfg.update(A=A.tolist(), B=B.tolist(), C=C.tolist(), D=D.tolist())
        return cfg


def control_realisation(sys: Any) -> tuple[np.ndarray, ...]:
    """``A, B, C, D`` of a continuous python-control ``TransferFunction`` or ``StateSpace``."""
    import control

    if not isinstance(sys, (control.TransferFunction, control.StateSpace)):
        raise DiagramError(f"LTI: expected a control.TransferFunction or StateSpace, got "
                           f"{type(sys).__name__}")
    if not sys.isctime():
        raise DiagramError("LTI: only continuous-time systems are supported (dt = 0)")
    ss = control.ss(sys)
    return tuple(np.asarray(M, dtype=float) for M in (ss.A, ss.B, ss.C, ss.D))


#: Leading numerator coefficients at most this large (after dividing by ``den[0]``) are
#: dropped, as ``scipy.signal.normalize`` does.
NUM_ZERO = 1e-14


def tf_realisation(num: Any, den: Any) -> tuple[np.ndarray, ...]:
    """``A, B, C, D`` of the SISO transfer function ``num(s) / den(s)`` in controller
    canonical form: the realisation ``control.ss(control.tf(num, den))`` gives without
    slycot (``scipy.signal.tf2ss``), computed without importing either.

    Leading zeros are dropped, a zero numerator is the gain 0, a constant denominator a
    static gain (no state); ``num`` longer than ``den`` (improper) is refused.
    """
    num = np.trim_zeros(np.atleast_1d(np.asarray(num, dtype=float)).ravel(), "f")
    den = np.trim_zeros(np.atleast_1d(np.asarray(den, dtype=float)).ravel(), "f")
    if den.size == 0:
        raise DiagramError("LTI: den must have a nonzero coefficient")
    if num.size == 0:
        num, den = np.zeros(1), np.ones(1)
    if num.size > den.size:
        raise DiagramError(f"LTI: the transfer function is improper (num has degree "
                           f"{num.size - 1}, den {den.size - 1})")
    if den.size == 1:
        return np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.array([[num[0] / den[0]]])
    num, den = num / den[0], den / den[0]
    lead = 0
    while lead < num.size - 1 and abs(num[lead]) <= NUM_ZERO:
        lead += 1
    num = num[lead:]
    k = den.size
    num = np.concatenate([np.zeros(k - num.size), num])
    A = np.vstack([-den[1:][None, :], np.eye(k - 2, k - 1)])
    B = np.eye(k - 1, 1)
    C = (num[1:] - num[0] * den[1:])[None, :]
    D = np.array([[num[0]]])
    return A, B, C, D


def is_discrete_system(sys: Any) -> bool:
    """Whether ``sys`` is a discrete-time python-control system (``dt`` not 0 or ``None``)."""
    isdtime = getattr(sys, "isdtime", None)
    return bool(isdtime(strict=True)) if callable(isdtime) else False
