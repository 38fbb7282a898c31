"""The compiled floors of the td-ndo loop: the fused RHS and RK4 loop as one numba function,
and a numba-compiled fused RHS for ``solve_ivp``.

The equations are those of :func:`bench.tdndo.fused_rhs_tuple`, written again in numba's
subset because the floor is, by definition, one hand-fused compiled function (the point of
comparison for blocksim's generated code, which must not be hand-written). Compilation is
not cached on disk, so the first call's extra time is the compile time.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from bench import tdndo

try:  # numba is optional: without it the compiled floors are reported as not available
    import numba
except ImportError:  # pragma: no cover - depends on the environment
    numba = None

_C = (tdndo.WN2, tdndo.ZETA2, tdndo.STEP, tdndo.G, tdndo.A1, tdndo.A2, tdndo.B1, tdndo.B2,
      tdndo.G2, tdndo.K1, tdndo.K2, tdndo.U_MIN, tdndo.U_MAX)


def _make() -> tuple[Any, Any]:
    """Compile-on-first-call functions ``rk4_loop(t_end, dt, every)`` and ``rhs(t, s)``."""
    assert numba is not None
    WN2, ZETA2, STEP, G, A1, A2, B1, B2, G2, K1, K2, U_MIN, U_MAX = _C

    @numba.njit(cache=False, fastmath=False)
    def rhs_into(t: float, s: np.ndarray, out: np.ndarray) -> None:
        r0, r1, x1, x2, y1, y2, zh, dh = s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7]
        r = WN2 * r0
        x2dot = -G * G * (A1 * math.asinh(B1 * (x1 - r)) + A2 * math.asinh(B2 * x2 / G))
        dh_dot = -G2 * G2 * (A1 * math.asinh(B1 * (zh - y2)) + A2 * math.asinh(B2 * dh / G2))
        u = -K1 * (y1 - x1) - K2 * (y2 - x2) + x2dot + 0.5 * math.sin(y1) + 0.2 * y2 - dh
        u = min(max(u, U_MIN), U_MAX)
        f = -0.5 * math.sin(y1) - 0.2 * y2 + u
        d = 0.02 * math.sin(0.04 * t) + 0.04 * math.cos(0.02 * t)
        out[0] = r1
        out[1] = -WN2 * r0 - ZETA2 * r1 + STEP
        out[2] = x2
        out[3] = x2dot
        out[4] = y2
        out[5] = f + d
        out[6] = f + dh
        out[7] = dh_dot

    @numba.njit(cache=False)
    def rk4_loop(t_end: float, dt: float, every: int) -> tuple[np.ndarray, np.ndarray]:
        n = int(round(t_end / dt))
        n_log = n // every + 1
        ts = np.empty(n_log)
        ys = np.empty(n_log)
        x = np.zeros(8)
        k1, k2, k3, k4, xs = (np.empty(8), np.empty(8), np.empty(8), np.empty(8),
                              np.empty(8))
        hh = 0.5 * dt
        j = 0
        for i in range(n):
            t = i * dt
            if i % every == 0:
                ts[j] = t
                ys[j] = x[4]
                j += 1
            rhs_into(t, x, k1)
            for m in range(8):
                xs[m] = x[m] + hh * k1[m]
            rhs_into(t + hh, xs, k2)
            for m in range(8):
                xs[m] = x[m] + hh * k2[m]
            rhs_into(t + hh, xs, k3)
            for m in range(8):
                xs[m] = x[m] + dt * k3[m]
            rhs_into(t + dt, xs, k4)
            for m in range(8):
                x[m] += dt / 6.0 * (k1[m] + 2.0 * (k2[m] + k3[m]) + k4[m])
        if n % every == 0:
            ts[j] = n * dt
            ys[j] = x[4]
            j += 1
        return ts[:j], ys[:j]

    @numba.njit(cache=False)
    def rhs(t: float, s: np.ndarray) -> np.ndarray:
        out = np.empty(8)
        rhs_into(t, s, out)
        return out

    return rk4_loop, rhs


_compiled: tuple[Any, Any] | None = None
#: compile times of the first calls, measured by :func:`compile_floors`
COMPILE_S: dict[str, float] = {}


def available() -> bool:
    """Whether numba can be imported here."""
    return numba is not None


def compile_floors() -> dict[str, float]:
    """Compile both functions now (first calls on a tiny problem); return the compile times."""
    global _compiled
    if _compiled is None:
        rk4_loop, rhs = _make()
        t0 = time.perf_counter()
        rk4_loop(1e-3, 1e-3, 1)
        COMPILE_S["rk4_loop"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        rhs(0.0, np.zeros(8))
        COMPILE_S["rhs"] = time.perf_counter() - t0
        _compiled = (rk4_loop, rhs)
    return dict(COMPILE_S)


def rk4_numba(t_end: float = tdndo.T_END, dt: float = tdndo.DT) -> tuple[np.ndarray, np.ndarray]:
    """Fixed-step RK4 of the fused RHS, all in one compiled function; ``(t, y1)`` at 10 Hz."""
    compile_floors()
    assert _compiled is not None
    return _compiled[0](t_end, dt, max(1, int(round(tdndo.LOG_DT / dt))))


def numba_rhs() -> Any:
    """The compiled fused RHS ``rhs(t, s) -> ndarray`` (for ``solve_ivp``)."""
    compile_floors()
    assert _compiled is not None
    return _compiled[1]
