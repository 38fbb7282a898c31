"""Discrete-time blocks: hold, delay, state space, transfer function, integrator, rate change.

Every block here runs at a sample time ``discrete(Ts, offset)``: its hits are
``t_k = offset + k Ts``. At a hit the engine evaluates the block's outputs
``y[k] = g(t_k, x[k], u[k])`` and then its update ``x[k+1] = f(t_k, x[k], u[k])``; between
hits the outputs hold (see docs/hybrid.md, "Semantics"). ``x`` is the block's discrete state.

The discrete PID controller is in :mod:`blocksim.library.discrete_pid`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from blocksim.errors import DiagramError
from blocksim.library.state_space import (
    P_SS_A,
    STATE_SPACE_PARAMS,
    state_space_outputs_into,
    state_space_states_into,
)
from blocksim.model.block import Block
from blocksim.model.params import ParamLayout
from blocksim.model.ports import Port
from blocksim.model.sample import discrete

#: ``p`` of a :class:`DiscreteStateSpace`: the matrices row-major, sized by the instance
#: (``A`` n x n, ``B`` n x m, ``C`` q x n, ``D`` q x m); the kernels find ``B``, ``C`` and ``D``
#: from ``len(x)``, ``len(u)`` and ``len(y)``, after ``A`` at ``P_DSS_A``.
DSS_PARAMS = STATE_SPACE_PARAMS
P_DSS_A = P_SS_A
#: ``p`` of a :class:`DiscreteIntegrator`: gain, sample period, bounds, 1.0 for backward Euler.
DINT_PARAMS = ParamLayout(gain=1, Ts=1, lower=1, upper=1, backward=1)
P_DI_GAIN, P_DI_TS, P_DI_LOWER, P_DI_UPPER, P_DI_BACKWARD = DINT_PARAMS.offsets()


def port_shape(shape: Any) -> tuple[int, ...]:
    """A port shape from ``None``/``()`` (scalar), an int or a sequence of ints."""
    if shape is None:
        return ()
    if isinstance(shape, (int, np.integer)):
        return (int(shape),)
    return tuple(int(n) for n in shape)


class ZeroOrderHold(Block):
    """Samples ``u`` at every hit and holds it: ``y(t) = u(t_k)`` for ``t_k <= t < t_k+1``.

    Ports: ``u`` in, ``y`` out (same shape; ``y`` reads ``u`` at the hit). Parameters:
    ``Ts`` the period [s], ``offset`` the first hit [s], ``shape`` of the ports (scalar by
    default). No state: the engine holds the output between hits.
    """

    scalar_kernel = True

    def __init__(self, Ts: float, offset: float = 0.0, shape: Any = None,
                 unit: str | None = None):
        self.sample_time = discrete(Ts, offset)
        shp = port_shape(shape)
        super().__init__(inputs={"u": Port(shp, unit=unit)}, outputs={"y": Port(shp, unit=unit)})

    @staticmethod
    def outputs(t, x, u, p):
        return u


class UnitDelay(Block):
    """``y[k] = x[k]``, ``x[k+1] = u[k]``: the input of the previous hit (z^-1).

    Ports: ``u`` in, ``y`` out (same shape; no feedthrough, so a unit delay breaks an
    algebraic loop). Parameters: ``Ts``, ``offset``, ``x0`` the output until the first update
    (broadcast to ``shape``).
    """

    scalar_kernel = True

    def __init__(self, Ts: float, x0: Any = 0.0, offset: float = 0.0, shape: Any = None,
                 unit: str | None = None):
        self.sample_time = discrete(Ts, offset)
        v = np.asarray(x0, dtype=float)
        shp = v.shape if shape is None else port_shape(shape)
        v = np.broadcast_to(v, shp)
        super().__init__(inputs={"u": Port(shp, unit=unit)},
                         outputs={"y": Port(shp, unit=unit, reads=())},
                         n_states=int(np.prod(shp, dtype=int)), x0=v.reshape(-1))

    @staticmethod
    def outputs(t, x, u, p):
        return x

    @staticmethod
    def update_into(t, x, u, p, xn):
        for i in range(len(xn)):
            xn[i] = u[i]


def as_matrices(A: Any, B: Any, C: Any, D: Any) -> tuple[np.ndarray, ...]:
    """``A, B, C, D`` as float matrices of consistent sizes (``D`` zero when ``None``; a
    system without states, a pure gain, needs ``D``)."""
    A = np.asarray(A, dtype=float)
    A = np.zeros((0, 0)) if A.size == 0 else np.atleast_2d(A)
    n = A.shape[0]
    if A.shape != (n, n):
        raise DiagramError(f"A must be square, got shape {A.shape}")
    if n == 0:
        if D is None:
            raise DiagramError("a system without states needs D")
        D = np.atleast_2d(np.asarray(D, dtype=float))
        return A, np.zeros((0, D.shape[1])), np.zeros((D.shape[0], 0)), D
    try:
        B = np.asarray(B, dtype=float).reshape(n, -1)
        C = np.asarray(C, dtype=float).reshape(-1, n)
    except ValueError:
        raise DiagramError(f"B {np.shape(B)} and C {np.shape(C)} do not fit A {A.shape}"
                           ) from None
    m, q = B.shape[1], C.shape[0]
    if D is None:
        return A, B, C, np.zeros((q, m))
    try:
        D = np.asarray(D, dtype=float).reshape(q, m)
    except ValueError:
        raise DiagramError(f"D {np.shape(D)} must be {q} x {m}") from None
    return A, B, C, D


class DiscreteStateSpace(Block):
    """``x[k+1] = A x[k] + B u[k]``, ``y[k] = C x[k] + D u[k]`` at the period ``Ts``.

    Ports: ``u`` (scalar for one input, else a vector), ``y`` (scalar for one output, else a
    vector; it reads ``u`` only when ``D`` is not zero). Parameters: the matrices, ``Ts``,
    ``offset``, ``x0`` the initial state, or ``u0`` to start at rest for the constant input
    ``u0`` (``x0 = (I - A)^-1 B u0``). ``LTI(sys)`` of a python-control system with
    ``dt > 0`` builds this block (``from_system``).
    """

    scalar_kernel = True
    param_layout = DSS_PARAMS

    def __init__(self, A: Any, B: Any, C: Any, D: Any = None, *, Ts: float,
                 offset: float = 0.0, x0: Any = None, u0: Any = None,
                 unit_in: str | None = None, unit_out: str | None = None):
        name = type(self).__name__
        try:
            A, B, C, D = as_matrices(A, B, C, D)
        except DiagramError as e:
            raise DiagramError(f"{name}: {e}") from None
        self.sample_time = discrete(Ts, offset)
        n, m, q = A.shape[0], B.shape[1], C.shape[0]
        x0v = np.zeros(n) if x0 is None else np.asarray(x0, dtype=float).reshape(-1)
        if u0 is not None:
            if x0 is not None:
                raise DiagramError(f"{name}: give x0 or u0, not both")
            try:
                x0v = np.linalg.solve(np.eye(n) - A, B @ np.broadcast_to(
                    np.asarray(u0, dtype=float), (m,)))
            except np.linalg.LinAlgError:
                raise DiagramError(f"{name}: u0 needs I - A invertible (no pole at z = 1)"
                                   ) from None
        self._mats = (A, B, C, D)
        outs = {"y": Port(() if q == 1 else (q,), unit=unit_out,
                          reads=("u",) if np.any(D != 0) else ())}
        super().__init__(inputs={"u": Port(() if m == 1 else (m,), unit=unit_in)},
                         outputs=outs, n_states=n, x0=x0v,
                         params={"A": A, "B": B, "C": C, "D": D})

    @classmethod
    def from_system(cls, sys: Any, *, x0: Any = None, u0: Any = None, offset: float = 0.0,
                    unit_in: str | None = None,
                    unit_out: str | None = None) -> DiscreteStateSpace:
        """The block of a discrete python-control ``TransferFunction`` or ``StateSpace``
        (``sys.dt > 0``; the realisation of ``control.ss(sys)``)."""
        import control

        dt = sys.dt
        if dt is True or dt is None or not dt > 0:
            raise DiagramError(f"{cls.__name__}: the system's dt is {dt!r}; give a discrete "
                               f"system with a numeric sample time dt > 0")
        ss = control.ss(sys)
        return cls(ss.A, ss.B, ss.C, ss.D, Ts=float(dt), offset=offset, x0=x0, u0=u0,
                   unit_in=unit_in, unit_out=unit_out)

    # The affine maps shared with the continuous LTI (blocksim.library.state_space).
    outputs_into = staticmethod(state_space_outputs_into)
    update_into = staticmethod(state_space_states_into)

    def matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``A, B, C, D`` of the realisation."""
        return self._mats

    def jacobian(self, t, x, u, p):
        _, _, C, D = self._mats
        return {"dy_dx": C, "dy_du": D}


class DiscreteTransferFunction(DiscreteStateSpace):
    """``Y(z)/U(z) = num(z) / den(z)`` (coefficients in descending powers of ``z``), SISO.

    Realised in controllable canonical form (``scipy.signal.tf2ss``). ``num`` must not be of
    higher degree than ``den`` (a causal system). Ports ``u``, ``y`` (scalars); ``y`` reads
    ``u`` when the degrees are equal. Parameters: ``num``, ``den``, ``Ts``, ``offset``,
    ``x0``/``u0`` as for ``DiscreteStateSpace``.
    """

    def __init__(self, num: Any, den: Any, Ts: float, offset: float = 0.0, x0: Any = None,
                 u0: Any = None, unit_in: str | None = None, unit_out: str | None = None):
        from scipy.signal import tf2ss

        b = np.trim_zeros(np.atleast_1d(np.asarray(num, dtype=float)), "f")
        a = np.trim_zeros(np.atleast_1d(np.asarray(den, dtype=float)), "f")
        if a.size == 0:
            raise DiagramError("DiscreteTransferFunction: den must not be zero")
        if b.size > a.size:
            raise DiagramError(f"DiscreteTransferFunction: num has degree {b.size - 1}, den "
                               f"{a.size - 1}: the system would not be causal")
        if b.size == 0:
            b = np.zeros(1)
        A, B, C, D = tf2ss(b, a)
        super().__init__(A, B, C, D, Ts=Ts, offset=offset, x0=x0, u0=u0, unit_in=unit_in,
                         unit_out=unit_out)


class DiscreteIntegrator(Block):
    """Accumulates ``gain * Ts * u`` at each hit, optionally within ``[lower, upper]``.

    Forward Euler (``method="forward"``): ``y[k] = x[k]``,
    ``x[k+1] = clip(x[k] + gain Ts u[k])`` (``y`` does not read ``u``).
    Backward Euler (``method="backward"``): ``y[k] = clip(x[k] + gain Ts u[k])``,
    ``x[k+1] = y[k]`` (``y`` reads ``u``). ``x0`` is the initial state ``x[0]``, within the
    bounds. Ports ``u``, ``y`` of ``shape`` (scalar by default; the bounds apply to every
    element).
    """

    #: the period is also a kernel weight: structural, not settable at run time
    rate_params = ("Ts",)

    scalar_kernel = True
    param_layout = DINT_PARAMS

    def __init__(self, Ts: float, gain: float = 1.0, method: str = "forward", x0: Any = 0.0,
                 lower: float = -math.inf, upper: float = math.inf, offset: float = 0.0,
                 shape: Any = None, unit: str | None = None):
        if method not in ("forward", "backward"):
            raise DiagramError(f"DiscreteIntegrator: method must be 'forward' or 'backward', "
                               f"got {method!r}")
        if not lower <= upper:
            raise DiagramError(f"DiscreteIntegrator: lower {lower} exceeds upper {upper}")
        self.sample_time = discrete(Ts, offset)
        v = np.asarray(x0, dtype=float)
        shp = v.shape if shape is None else port_shape(shape)
        v = np.broadcast_to(v, shp).reshape(-1)
        if np.any(v < lower) or np.any(v > upper):
            raise DiagramError(f"DiscreteIntegrator: x0 {v.tolist()} lies outside "
                               f"[{lower}, {upper}]")
        backward = method == "backward"
        super().__init__(inputs={"u": Port(shp)},
                         outputs={"y": Port(shp, unit=unit, reads=("u",) if backward else ())},
                         n_states=v.size, x0=v,
                         params={"gain": gain, "Ts": Ts, "lower": lower, "upper": upper,
                                 "backward": 1.0 if backward else 0.0})

    @staticmethod
    def outputs_into(t, x, u, p, y):
        if p[P_DI_BACKWARD] > 0.5:
            kt = p[P_DI_GAIN] * p[P_DI_TS]
            for i in range(len(y)):
                y[i] = min(max(x[i] + kt * u[i], p[P_DI_LOWER]), p[P_DI_UPPER])
        else:
            for i in range(len(y)):
                y[i] = x[i]

    @staticmethod
    def update_into(t, x, u, p, xn):
        kt = p[P_DI_GAIN] * p[P_DI_TS]
        for i in range(len(xn)):
            xn[i] = min(max(x[i] + kt * u[i], p[P_DI_LOWER]), p[P_DI_UPPER])


class RateTransition(Block):
    """Passes a signal from one rate to another: ``y = u`` sampled at the output rate.

    Runs at the output rate ``discrete(Ts_out, offset_out)``. Slow to fast (``Ts_in >
    Ts_out``): a zero-order hold, each fast hit sees the slow signal's current held value.
    Fast to slow (``Ts_in < Ts_out``): a sample, each slow hit takes the fast signal's value at
    that hit (after the fast block's own outputs of the same hit, in schedule order). The
    periods must be integer multiples of each other (refused otherwise). When the model is
    built, a discrete block (or sampled subsystem) driving ``u`` directly must run at the
    declared input rate ``Ts_in``/``offset_in``, else the build is refused naming both
    (``blocksim.library.rates``); a continuous driver is sampled. Ports ``u``, ``y`` of
    ``shape``.
    """

    scalar_kernel = True

    def __init__(self, Ts_in: float, Ts_out: float, offset_in: float = 0.0,
                 offset_out: float = 0.0, shape: Any = None, unit: str | None = None):
        self.input_rate = discrete(Ts_in, offset_in)
        self.sample_time = discrete(Ts_out, offset_out)
        ratio = max(Ts_in, Ts_out) / min(Ts_in, Ts_out)
        if abs(ratio - round(ratio)) > 1e-9 * ratio:
            raise DiagramError(f"RateTransition: the periods {Ts_in} and {Ts_out} are not "
                               f"integer multiples of each other")
        shp = port_shape(shape)
        super().__init__(inputs={"u": Port(shp, unit=unit)}, outputs={"y": Port(shp, unit=unit)})

    @staticmethod
    def outputs(t, x, u, p):
        return u
