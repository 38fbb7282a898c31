"""One fixed step and its interpolant, for the event loops (:mod:`blocksim.run.events`).

The arithmetic of the fixed-step integrators (:func:`blocksim.run.solvers.integrate_fixed`
and the compiled loop), so that a step taken again up to an event is the step they take.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


def rk_step(rhs_into: Callable, method: str, t: float, X: np.ndarray, h: float,
            t_hi: float) -> tuple[np.ndarray, np.ndarray]:
    """One RK4 or Euler step from ``(t, X)`` (the last stage at ``t_hi``): the new state
    and ``f(t, X)``."""
    k1 = rhs_into(t, X, np.empty(X.size)).copy()
    if method != "rk4":
        return X + h * k1, k1
    k2 = rhs_into(t + 0.5 * h, X + 0.5 * h * k1, np.empty(X.size)).copy()
    k3 = rhs_into(t + 0.5 * h, X + 0.5 * h * k2, np.empty(X.size)).copy()
    k4 = rhs_into(t_hi, X + h * k3, np.empty(X.size)).copy()
    return X + (h / 6.0) * ((k1 + k4) + (k2 + k3) * 2.0), k1


def hermite(t0: float, x0: np.ndarray, f0: np.ndarray, t1: float, x1: np.ndarray,
            f1: np.ndarray) -> Callable[[float], np.ndarray]:
    """The cubic Hermite interpolant of a step from ``(t0, x0)`` with slope ``f0`` to
    ``(t1, x1)`` with slope ``f1``."""
    h = t1 - t0

    def at(t: float) -> np.ndarray:
        s = (t - t0) / h
        h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
        h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
        return h00 * x0 + h10 * h * f0 + h01 * x1 + h11 * h * f1
    return at


__all__ = ["hermite", "rk_step"]
