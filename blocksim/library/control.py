"""Control blocks: a continuous :class:`PID` and a second-order :class:`Actuator`."""

from __future__ import annotations

from typing import Literal

import numpy as np

from blocksim.errors import DiagramError
from blocksim.model.block import Block
from blocksim.model.params import ParamLayout
from blocksim.model.ports import Port

#: Anti-windup codes of a :class:`PID` (``p[P_PID_AW]``).
ANTI_WINDUP = {"none": 0.0, "clamping": 1.0, "back-calculation": 2.0}

#: ``p`` of a :class:`PID`.
PID_PARAMS = ParamLayout(kp=1, ki=1, kd=1, n=1, b=1, c=1, lower=1, upper=1, anti_windup=1,
                         kb=1)
(P_PID_KP, P_PID_KI, P_PID_KD, P_PID_N, P_PID_B, P_PID_C, P_PID_LOWER, P_PID_UPPER,
 P_PID_AW, P_PID_KB) = PID_PARAMS.offsets()


def _pid_v(x, u, p):
    """The unsaturated output ``v`` and the control error ``e = r - y``."""
    r = u[0]
    ym = u[1]
    d = p[P_PID_KD] * p[P_PID_N] * (p[P_PID_C] * r - ym - x[1])
    return p[P_PID_KP] * (p[P_PID_B] * r - ym) + x[0] + d, r - ym


class PID(Block):
    """Continuous PID: setpoint weights, derivative filter, output limits, anti-windup.

    Inputs ``r`` (setpoint) and ``y`` (measurement); states ``i`` (the integral term) and
    ``d`` (the derivative filter's state)::

        v  = kp (b r - y) + i + kd n ((c r - y) - d)     d' = n ((c r - y) - d)
        u  = clip(v, lower, upper)                       i' = ki (r - y) + windup term

    so the derivative term is ``kd s / (1 + s / n)`` acting on ``c r - y``. The windup term is
    0 for ``anti_windup = "none"``; ``"clamping"`` stops the integral (``i' = 0``) while the
    output is saturated and ``ki (r - y)`` pushes it further out; ``"back-calculation"`` adds
    ``kb (u - v)``.
    """

    scalar_kernel = True
    param_layout = PID_PARAMS

    def __init__(self, kp: float = 1.0, ki: float = 0.0, kd: float = 0.0, n: float = 100.0,
                 b: float = 1.0, c: float = 1.0, lower: float = -np.inf,
                 upper: float = np.inf,
                 anti_windup: Literal["none", "clamping", "back-calculation"] = "none",
                 kb: float = 1.0, i0: float = 0.0, unit_in: str | None = None,
                 unit_out: str | None = None):
        for name, v in (("kp", kp), ("ki", ki), ("kd", kd), ("b", b), ("c", c), ("kb", kb),
                        ("i0", i0)):
            if not np.isfinite(v):
                raise DiagramError(f"PID: {name} must be a finite number, got {v!r}")
        if not (n > 0 and np.isfinite(n)):
            raise DiagramError(f"PID: n (the derivative filter's bandwidth, rad/s) must be "
                               f"positive, got {n!r}")
        if not lower < upper:
            raise DiagramError(f"PID: lower ({lower!r}) must be below upper ({upper!r})")
        if anti_windup not in ANTI_WINDUP:
            raise DiagramError(f"PID: anti_windup must be one of {', '.join(ANTI_WINDUP)}, "
                               f"got {anti_windup!r}")
        super().__init__(inputs={"r": Port(unit=unit_in), "y": Port(unit=unit_in)},
                         outputs={"u": Port(unit=unit_out)}, n_states=2,
                         params={"kp": kp, "ki": ki, "kd": kd, "n": n, "b": b, "c": c,
                                 "lower": lower, "upper": upper,
                                 "anti_windup": ANTI_WINDUP[anti_windup], "kb": kb},
                         x0=[i0, 0.0], state_names=["i", "d"])

    @staticmethod
    def outputs(t, x, u, p):
        v, e = _pid_v(x, u, p)
        return (min(max(v, p[P_PID_LOWER]), p[P_PID_UPPER]),)

    @staticmethod
    def derivatives(t, x, u, p):
        v, e = _pid_v(x, u, p)
        lo = p[P_PID_LOWER]
        hi = p[P_PID_UPPER]
        di = p[P_PID_KI] * e
        mode = p[P_PID_AW]
        if mode == 1.0:
            if (v > hi and di > 0.0) or (v < lo and di < 0.0):
                di = 0.0
        elif mode == 2.0:
            di += p[P_PID_KB] * (min(max(v, lo), hi) - v)
        return di, p[P_PID_N] * (p[P_PID_C] * u[0] - u[1] - x[1])

    def jacobian(self, t, x, u, p):
        kp, ki, kd, n, b, c = (float(p[k]) for k in range(P_PID_KP, P_PID_C + 1))
        v, e = _pid_v(x, u, p)
        lo, hi = p[P_PID_LOWER], p[P_PID_UPPER]
        g = 1.0 if lo < v < hi else 0.0
        dv_dx = np.array([1.0, -kd * n])
        dv_du = np.array([kp * b + kd * n * c, -kp - kd * n])
        di_dx, di_du = np.zeros(2), np.array([ki, -ki])
        if p[P_PID_AW] == 1.0 and ((v > hi and ki * e > 0) or (v < lo and ki * e < 0)):
            di_du = np.zeros(2)
        elif p[P_PID_AW] == 2.0:
            di_dx = di_dx + p[P_PID_KB] * (g - 1.0) * dv_dx
            di_du = di_du + p[P_PID_KB] * (g - 1.0) * dv_du
        return {"dy_dx": g * dv_dx.reshape(1, 2), "dy_du": g * dv_du.reshape(1, 2),
                "dx_dx": np.array([di_dx, [0.0, -n]]), "dx_du": np.array([di_du, [n * c, -n]])}


#: ``p`` of an :class:`Actuator`.
ACTUATOR_PARAMS = ParamLayout(omega=1, zeta=1, lower=1, upper=1, rate_limit=1)
P_ACT_OMEGA, P_ACT_ZETA, P_ACT_LOWER, P_ACT_UPPER, P_ACT_RATE = ACTUATOR_PARAMS.offsets()


class Actuator(Block):
    """Second-order actuator ``omega^2 / (s^2 + 2 zeta omega s + omega^2)``, rate-limited.

    With position and rate limits. States: position ``y`` and rate ``rate`` (both outputs,
    no feedthrough)::

        c = clip(u, lower, upper)                  y' = rate
        v = clip(omega / (2 zeta) (c - y), -rate_limit, rate_limit)
        rate' = 2 zeta omega (v - rate)

    Unlimited, this is the linear second-order system. The rate never exceeds
    ``rate_limit`` (it lags behind the clipped ``v``); the position limits act on the command,
    so an under-damped actuator can overshoot them by its step overshoot.
    """

    scalar_kernel = True
    param_layout = ACTUATOR_PARAMS

    def __init__(self, omega: float = 50.0, zeta: float = 0.7, lower: float = -np.inf,
                 upper: float = np.inf, rate_limit: float = np.inf, y0: float = 0.0,
                 unit: str | None = None):
        for name, v in (("omega", omega), ("zeta", zeta)):
            if not (v > 0 and np.isfinite(v)):
                raise DiagramError(f"Actuator: {name} must be positive, got {v!r}")
        if not rate_limit > 0:
            raise DiagramError(f"Actuator: rate_limit must be positive, got {rate_limit!r}")
        if not lower < upper:
            raise DiagramError(f"Actuator: lower ({lower!r}) must be below upper ({upper!r})")
        if not np.isfinite(y0):
            raise DiagramError(f"Actuator: y0 must be finite, got {y0!r}")
        rate_unit = None if unit is None else f"{unit}/s"
        super().__init__(inputs={"u": Port(unit=unit)},
                         outputs={"y": Port(unit=unit, reads=()),
                                  "rate": Port(unit=rate_unit, reads=())},
                         n_states=2, x0=[y0, 0.0], state_names=["y", "rate"],
                         params={"omega": omega, "zeta": zeta, "lower": lower, "upper": upper,
                                 "rate_limit": rate_limit})

    @staticmethod
    def outputs(t, x, u, p):
        return x[0], x[1]

    @staticmethod
    def derivatives(t, x, u, p):
        w = p[P_ACT_OMEGA]
        z = p[P_ACT_ZETA]
        c = min(max(u[0], p[P_ACT_LOWER]), p[P_ACT_UPPER])
        r = p[P_ACT_RATE]
        v = min(max(w / (2.0 * z) * (c - x[0]), -r), r)
        return x[1], 2.0 * z * w * (v - x[1])

    def jacobian(self, t, x, u, p):
        w, z, lo, hi, r = (float(v) for v in p)
        c = min(max(u[0], lo), hi)
        g_pos = 1.0 if lo < u[0] < hi else 0.0
        g_rate = 1.0 if abs(w / (2 * z) * (c - x[0])) < r else 0.0
        k = 2 * z * w
        return {"dy_dx": np.eye(2), "dy_du": np.zeros((2, 1)),
                "dx_dx": np.array([[0.0, 1.0], [-k * g_rate * w / (2 * z), -k]]),
                "dx_du": np.array([[0.0], [k * g_rate * g_pos * w / (2 * z)]])}


__all__ = ["ANTI_WINDUP", "PID", "Actuator"]
