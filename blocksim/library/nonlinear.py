"""Nonlinearities: Saturation, DeadZone, Quantizer, MinMax, Abs, Sign (static) and the
continuous RateLimiter."""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np

from blocksim.errors import DiagramError
from blocksim.model.block import Block
from blocksim.model.params import ANY_SIZE, ParamLayout
from blocksim.model.ports import Port

#: ``p`` of a :class:`Saturation`: the lower bounds, then the upper bounds (one per element of
#: ``u``, so the upper ones start at ``P_SAT_LOWER + len(u)``).
SATURATION_PARAMS = ParamLayout(lower=ANY_SIZE, upper=ANY_SIZE)
(P_SAT_LOWER,) = SATURATION_PARAMS.offsets()


class Saturation(Block):
    """``y = clip(u, lower, upper)`` element-wise (bounds broadcast to the port shape)."""

    scalar_kernel = True
    param_layout = SATURATION_PARAMS

    def __init__(self, lower: Any = -1.0, upper: Any = 1.0, shape: Any = None,
                 unit: str | None = None):
        lo = np.asarray(lower, dtype=float)
        hi = np.asarray(upper, dtype=float)
        if shape is None:
            shp = np.broadcast_shapes(lo.shape, hi.shape)
        else:
            shp = (shape,) if isinstance(shape, int) else tuple(shape)
        lo = np.broadcast_to(lo, shp)
        hi = np.broadcast_to(hi, shp)
        if np.any(lo > hi):
            raise DiagramError(f"Saturation: lower bound {lo.tolist()} exceeds upper bound "
                               f"{hi.tolist()}")
        super().__init__(inputs={"u": Port(shp, unit=unit)}, outputs={"y": Port(shp, unit=unit)},
                         params={"lower": lo, "upper": hi})

    @staticmethod
    def outputs_into(t, x, u, p, y):
        n = len(u)
        for i in range(n):
            y[i] = min(max(u[i], p[P_SAT_LOWER + i]), p[P_SAT_LOWER + n + i])


def _elementwise_shape(shape: Any, *params: Any) -> tuple[int, ...]:
    if shape is None:
        return np.broadcast_shapes(*(np.shape(v) for v in params)) if params else ()
    return (shape,) if isinstance(shape, int) else tuple(shape)


#: ``p`` of a :class:`DeadZone`: lower bounds then upper bounds, one per element of ``u``.
DEADZONE_PARAMS = ParamLayout(lower=ANY_SIZE, upper=ANY_SIZE)
(P_DZ_LOWER,) = DEADZONE_PARAMS.offsets()


def _deadzone_rows(t, x, u, p, y):
    """:class:`DeadZone` on a batch (rows of variants; :mod:`blocksim.backends.batch.forms`)."""
    n = len(u)
    for i in range(n):
        v = u[i]
        lo = p[P_DZ_LOWER + i]
        hi = p[P_DZ_LOWER + n + i]
        y[i] = np.where(v > hi, v - hi, np.where(v < lo, v - lo, 0.0 * v))


class DeadZone(Block):
    """Dead zone: ``y = u - upper`` above ``upper``, ``u - lower`` below ``lower``, else 0.

    Element-wise; slope 1 outside the zone, 0 inside."""

    scalar_kernel = True
    param_layout = DEADZONE_PARAMS
    batch_forms = {"outputs_into": _deadzone_rows}

    def __init__(self, lower: Any = -0.5, upper: Any = 0.5, shape: Any = None,
                 unit: str | None = None):
        shp = _elementwise_shape(shape, lower, upper)
        lo = np.broadcast_to(np.asarray(lower, dtype=float), shp)
        hi = np.broadcast_to(np.asarray(upper, dtype=float), shp)
        if np.any(lo > hi):
            raise DiagramError(f"DeadZone: lower {lo.tolist()} exceeds upper {hi.tolist()}")
        super().__init__(inputs={"u": Port(shp, unit=unit)}, outputs={"y": Port(shp, unit=unit)},
                         params={"lower": lo, "upper": hi})

    @staticmethod
    def outputs_into(t, x, u, p, y):
        n = len(u)
        for i in range(n):
            v = u[i]
            lo = p[P_DZ_LOWER + i]
            hi = p[P_DZ_LOWER + n + i]
            if v > hi:
                y[i] = v - hi
            elif v < lo:
                y[i] = v - lo
            else:
                y[i] = 0.0 * v

    def jacobian(self, t, x, u, p):
        n = u.size
        outside = (u > p[n:]) | (u < p[:n])
        return {"dy_du": np.diag(outside.astype(float))}


#: ``p`` of a :class:`Quantizer`: the quantisation interval.
QUANTIZER_PARAMS = ParamLayout(interval=1)
(P_Q_INTERVAL,) = QUANTIZER_PARAMS.offsets()


class Quantizer(Block):
    """``y = q * floor(u / q + 1/2)``: ``u`` rounded to a multiple of the interval ``q``.

    Halves round up; element-wise; slope 0 between the steps."""

    scalar_kernel = True
    param_layout = QUANTIZER_PARAMS

    def __init__(self, interval: float = 0.1, shape: Any = None, unit: str | None = None):
        if not interval > 0 or not np.isfinite(interval):
            raise DiagramError(f"Quantizer: interval must be positive, got {interval!r}")
        shp = _elementwise_shape(shape)
        super().__init__(inputs={"u": Port(shp, unit=unit)}, outputs={"y": Port(shp, unit=unit)},
                         params={"interval": interval})

    @staticmethod
    def outputs_into(t, x, u, p, y):
        q = p[P_Q_INTERVAL]
        for i in range(len(u)):
            y[i] = q * math.floor(u[i] / q + 0.5)

    def jacobian(self, t, x, u, p):
        return {"dy_du": np.zeros((u.size, u.size))}


#: ``p`` of a :class:`MinMax`: 0.0 for the minimum, 1.0 for the maximum; the number of inputs.
MINMAX_PARAMS = ParamLayout(function=1, n_inputs=1)
P_MM_FUNCTION, P_MM_N = MINMAX_PARAMS.offsets()


def _minmax_rows(t, x, u, p, y):
    """:class:`MinMax` on a batch (rows of variants)."""
    n = int(np.max(p[P_MM_N]))
    m = len(y)
    big = p[P_MM_FUNCTION] == 1.0
    for i in range(m):
        best = u[i]
        for k in range(1, n):
            v = u[k * m + i]
            best = np.where(np.where(big, v > best, v < best), v, best)
        y[i] = best


class MinMax(Block):
    """``y = min(u1, ..., un)`` or ``max(...)``, element-wise over inputs of one shape.

    The Jacobian selects the input that wins (equal ones share it)."""

    scalar_kernel = True
    param_layout = MINMAX_PARAMS
    batch_forms = {"outputs_into": _minmax_rows}

    def __init__(self, function: Literal["min", "max"] = "min", n_inputs: int = 2,
                 shape: Any = None, unit: str | None = None):
        if function not in ("min", "max"):
            raise DiagramError(f"MinMax: function must be 'min' or 'max', got {function!r}")
        if int(n_inputs) < 1:
            raise DiagramError(f"MinMax: n_inputs must be at least 1, got {n_inputs!r}")
        shp = _elementwise_shape(shape)
        ins = {f"u{k + 1}": Port(shp, unit=unit) for k in range(int(n_inputs))}
        super().__init__(inputs=ins, outputs={"y": Port(shp, unit=unit)},
                         params={"function": 1.0 if function == "max" else 0.0,
                                 "n_inputs": float(n_inputs)})

    @staticmethod
    def outputs_into(t, x, u, p, y):
        n = int(p[P_MM_N])
        m = len(y)
        big = p[P_MM_FUNCTION] == 1.0
        for i in range(m):
            best = u[i]
            for k in range(1, n):
                v = u[k * m + i]
                if (v > best) if big else (v < best):
                    best = v
            y[i] = best

    def jacobian(self, t, x, u, p):
        n = int(p[P_MM_N])
        m = u.size // n
        U = u.reshape(n, m)
        best = U.max(axis=0) if p[P_MM_FUNCTION] == 1.0 else U.min(axis=0)
        wins = (best == U).astype(float)
        wins /= wins.sum(axis=0)  # ties (no derivative): the symmetric one, shared equally
        J = np.zeros((m, n * m))
        for k in range(n):
            J[:, k * m:(k + 1) * m] = np.diag(wins[k])
        return {"dy_du": J}


class Abs(Block):
    """``y = |u|`` element-wise; slope ``sign(u)`` (undefined at 0)."""

    scalar_kernel = True

    def __init__(self, shape: Any = None, unit: str | None = None):
        shp = _elementwise_shape(shape)
        super().__init__(inputs={"u": Port(shp, unit=unit)}, outputs={"y": Port(shp, unit=unit)})

    @staticmethod
    def outputs_into(t, x, u, p, y):
        for i in range(len(u)):
            y[i] = abs(u[i])

    def jacobian(self, t, x, u, p):
        return {"dy_du": np.diag(np.sign(u))}


def _sign_rows(t, x, u, p, y):
    """:class:`Sign` on a batch (rows of variants)."""
    for i in range(len(u)):
        v = u[i]
        y[i] = np.where(v > 0.0, 1.0, np.where(v < 0.0, -1.0, v * 0.0))


class Sign(Block):
    """``y = sign(u)`` element-wise: 1, -1, or 0 at 0 (NaN stays NaN); slope 0 away from 0."""

    scalar_kernel = True
    batch_forms = {"outputs_into": _sign_rows}

    def __init__(self, shape: Any = None):
        shp = _elementwise_shape(shape)
        super().__init__(inputs={"u": Port(shp)}, outputs={"y": Port(shp)})

    @staticmethod
    def outputs_into(t, x, u, p, y):
        for i in range(len(u)):
            v = u[i]
            y[i] = 1.0 if v > 0.0 else (-1.0 if v < 0.0 else v * 0.0)

    def jacobian(self, t, x, u, p):
        return {"dy_du": np.zeros((u.size, u.size))}


#: ``p`` of a :class:`RateLimiter`: the rising and falling rate limits (positive, units of
#: ``y`` per second) and the tracking time constant.
RATE_LIMITER_PARAMS = ParamLayout(rising=1, falling=1, tau=1)
P_RL_RISING, P_RL_FALLING, P_RL_TAU = RATE_LIMITER_PARAMS.offsets()


class RateLimiter(Block):
    """Continuous rate limiter: ``y' = clip((u - y) / tau, -falling, rising)``.

    From ``y(0) = y0``. The output slope never exceeds the limits (it is the clipped
    value). Far from ``u`` (``|u - y| > rate * tau``) the output is the exact ramp of the
    limit; close to it, ``y`` follows ``u`` as a first-order lag of time constant ``tau``
    (choose ``tau`` above the step of a fixed-step solver: RK4 needs ``dt < 2.78 tau``).
    ``y`` is the state: no direct feedthrough.
    """

    scalar_kernel = True
    param_layout = RATE_LIMITER_PARAMS

    def __init__(self, rising: float = 1.0, falling: float | None = None, tau: float = 0.01,
                 y0: Any = 0.0, shape: Any = None, unit: str | None = None):
        falling = rising if falling is None else falling
        for name, v in (("rising", rising), ("falling", falling), ("tau", tau)):
            if not (v > 0 and np.isfinite(v)):
                raise DiagramError(f"RateLimiter: {name} must be positive and finite, got "
                                   f"{v!r}")
        shp = _elementwise_shape(shape, y0)
        x0 = np.broadcast_to(np.asarray(y0, dtype=float), shp).reshape(-1)
        super().__init__(inputs={"u": Port(shp, unit=unit)},
                         outputs={"y": Port(shp, unit=unit, reads=())}, n_states=x0.size,
                         params={"rising": rising, "falling": falling, "tau": tau}, x0=x0,
                         state_names=["y"] if shp == () else [f"y[{i}]"
                                                              for i in range(x0.size)])

    @staticmethod
    def outputs_into(t, x, u, p, y):
        for i in range(len(x)):
            y[i] = x[i]

    @staticmethod
    def derivatives_into(t, x, u, p, dx):
        for i in range(len(x)):
            r = (u[i] - x[i]) / p[P_RL_TAU]
            dx[i] = min(max(r, -p[P_RL_FALLING]), p[P_RL_RISING])

    def jacobian(self, t, x, u, p):
        n = x.size
        r = (u - x) / p[P_RL_TAU]
        free = ((r > -p[P_RL_FALLING]) & (r < p[P_RL_RISING])).astype(float) / p[P_RL_TAU]
        return {"dy_dx": np.eye(n), "dy_du": np.zeros((n, n)), "dx_dx": -np.diag(free),
                "dx_du": np.diag(free)}
