"""Locating a guard's crossing in a step: root finding on the step's interpolant.

Used by :class:`blocksim.run.events.EventState`: a guard ``f`` (its value along the step's
dense output or Hermite interpolant) crosses its level ``level`` from side ``side`` within
``[ta, tb]``; :func:`locate_crossing` returns the event time, found by
:func:`scipy.optimize.brentq` to the time tolerance and then moved, if need be, onto the
crossed side (so that the guard, re-evaluated at the event, shows the crossing).
"""

from __future__ import annotations

from collections.abc import Callable

#: The smallest relative tolerance brentq accepts (4 eps), a little above it.
BRENTQ_RTOL = 4.5 * 2.220446049250313e-16


def locate_crossing(f: Callable[[float], float], ta: float, tb: float, level: float,
                    side: float, tol: float) -> float:
    """The time in ``[ta, tb]`` at which ``f`` crosses ``level`` from ``side`` (+1/-1),
    to the time tolerance ``tol``; at or just past the crossing, never before it.

    A guard that starts the step at its level (a re-armed guard's restart) is bracketed
    from the first point of the step on its side; none: ``ta``.
    """
    from scipy.optimize import brentq

    fa, fb = f(ta) - level, f(tb) - level
    if not fa * side > 0:
        fa = 0.0
        for frac in (0.25, 0.5, 0.75, 1e-6):
            tm = ta + frac * (tb - ta)
            if (f(tm) - level) * side > 0:
                ta, fa = tm, f(tm) - level
                break
        if fa == 0.0:
            return ta
    if fb == 0.0:
        return tb
    r = float(brentq(lambda t: f(t) - level, ta, tb, xtol=tol, rtol=BRENTQ_RTOL))
    step = tol
    while (f(r) - level) * side > 0 and r < tb:  # the event time is on the crossed side
        r = min(r + step, tb)
        step *= 2.0
    return r


__all__ = ["BRENTQ_RTOL", "locate_crossing"]
