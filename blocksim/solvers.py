"""Integrators: fixed-step RK4 and Euler loops, and adaptive methods through scipy.

Known discontinuities (breakpoints) split the horizon into pieces. Inside a piece ``[a, b]``
the blocks are evaluated with time clamped just below ``b``, so a step that switches on at
``t = b`` is seen by the next piece only: the discontinuity is resolved exactly rather than
smeared over a step.
"""

from __future__ import annotations

import math
import time as _time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp

FIXED_STEP = ("rk4", "euler")
ADAPTIVE = ("RK45", "RK23", "DOP853", "Radau", "BDF", "LSODA")
SOLVERS = FIXED_STEP + ADAPTIVE

Progress = Callable[[float], None]


class NonFinite(Exception):
    """Raised inside an integration when a state or derivative is NaN or infinite."""

    def __init__(self, t: float, x_good: np.ndarray, t_good: float):
        super().__init__(t)
        self.t, self.x_good, self.t_good = t, x_good, t_good


class SolverFailure(Exception):
    """scipy's solver gave up (step size too small, ...)."""

    def __init__(self, message: str, t: float, x: np.ndarray):
        super().__init__(message)
        self.t, self.x = t, x


@dataclass
class Trajectory:
    """What an integrator produced: log times, states and outputs at those times."""

    t: list[float] = field(default_factory=list)
    X: list[np.ndarray] = field(default_factory=list)
    Y: list[np.ndarray] = field(default_factory=list)
    n_rhs: int = 0
    n_steps: int = 0


def time_grid(t0: float, t1: float, dt: float, extra: list[float]) -> np.ndarray:
    """Regular grid of step ``dt`` from ``t0`` to ``t1`` plus the ``extra`` times, sorted."""
    n = int(math.floor((t1 - t0) / dt + 1e-9))
    grid = t0 + dt * np.arange(n + 1)
    pts = [t for t in extra if t0 < t < t1]
    grid = np.concatenate([grid, pts, [t1]])
    grid = np.unique(grid)
    # Merge points closer than a tiny fraction of dt (round-off duplicates).
    keep = np.concatenate([[True], np.diff(grid) > 1e-9 * dt])
    grid = grid[keep]
    grid[-1] = t1
    return grid


def integrate_fixed(
    rhs_into: Callable,
    outputs: Callable,
    x0: np.ndarray,
    grid: np.ndarray,
    log_mask: np.ndarray,
    breakpoints: set[float],
    method: str,
    keep: np.ndarray | None,
    progress: Progress | None = None,
    traj: Trajectory | None = None,
) -> Trajectory:
    """Fixed-step integration over ``grid``; logs where ``log_mask`` is true.

    Steps whose end is a breakpoint evaluate their last stage just before it.
    """
    traj = traj or Trajectory()
    n = x0.size
    X = x0.copy()
    k1, k2, k3, k4, xs = (np.empty(n) for _ in range(5))
    isfinite = np.isfinite
    nsteps = len(grid) - 1
    last_report = _time.perf_counter()
    t_hi_of = grid[1:].copy()
    for i in range(nsteps):
        if grid[i + 1] in breakpoints:
            t_hi_of[i] = math.nextafter(grid[i + 1], -math.inf)
    stages = 4 if method == "rk4" else 1
    for i in range(nsteps):
        t = float(grid[i])
        h = float(grid[i + 1]) - t
        t_hi = float(t_hi_of[i])
        Y = None
        rhs_into(t, X, k1)
        if log_mask[i]:
            Y = outputs(t, X)
            traj.t.append(t)
            traj.X.append(X.copy())
            traj.Y.append(Y.copy() if keep is None else Y[keep])
        if method == "rk4":
            th = t + 0.5 * h
            np.multiply(k1, 0.5 * h, out=xs)
            xs += X
            rhs_into(th, xs, k2)
            np.multiply(k2, 0.5 * h, out=xs)
            xs += X
            rhs_into(th, xs, k3)
            np.multiply(k3, h, out=xs)
            xs += X
            rhs_into(t_hi, xs, k4)
            k2 += k3
            k2 *= 2.0
            k1 += k4
            k1 += k2
            k1 *= h / 6.0
            xs[:] = X
            X += k1
        else:
            xs[:] = X
            k1 *= h
            X += k1
        if not isfinite(X).all():
            traj.n_rhs += (i + 1) * stages
            traj.n_steps += i + 1
            raise NonFinite(t + h, xs.copy(), t)
        if progress is not None and (i & 1023) == 0:
            now = _time.perf_counter()
            if now - last_report > 0.25:
                progress(t)
                last_report = now
    traj.n_rhs += nsteps * stages
    traj.n_steps += nsteps
    t_end = float(grid[-1])
    Y = outputs(t_end, X)
    traj.t.append(t_end)
    traj.X.append(X.copy())
    traj.Y.append(Y.copy() if keep is None else Y[keep])
    return traj


def integrate_adaptive(
    rhs: Callable,
    outputs: Callable,
    x0: np.ndarray,
    pieces: list[tuple[float, float]],
    t_log: np.ndarray,
    method: str,
    rtol: float,
    atol: float,
    max_step: float,
    keep: np.ndarray | None,
    progress: Progress | None = None,
) -> Trajectory:
    """Adaptive integration piece by piece through ``scipy.integrate.solve_ivp``."""
    traj = Trajectory()
    X = x0.copy()
    last = [pieces[0][0], x0.copy()]
    isfinite = np.isfinite
    for j, (a, b) in enumerate(pieces):
        b_minus = math.nextafter(b, -math.inf)
        final = j == len(pieces) - 1

        def fun(t: float, x: np.ndarray, _b=b, _bm=b_minus) -> np.ndarray:
            d = rhs(t if t < _b else _bm, x)
            if not (isfinite(d).all() and isfinite(x).all()):
                raise NonFinite(t, last[1].copy(), last[0])
            return d

        mask = (t_log >= a) & ((t_log <= b) if final else (t_log < b))
        te = t_log[mask]
        # Always ask for b too: the next piece starts from the exact end state.
        te_all = te if (len(te) and te[-1] == b) else np.append(te, b)
        sol = solve_ivp(fun, (a, b), X, method=method, t_eval=te_all, rtol=rtol, atol=atol,
                        max_step=max_step)
        traj.n_rhs += int(sol.nfev)
        traj.n_steps += max(len(sol.t), 1)
        n_log = len(te)
        for k, tk in enumerate(sol.t[:n_log]):
            xk = sol.y[:, k]
            Y = outputs(float(tk) if (tk < b or final) else b_minus, xk)
            traj.t.append(float(tk))
            traj.X.append(xk.copy())
            traj.Y.append(Y.copy() if keep is None else Y[keep])
            last[0], last[1] = float(tk), xk.copy()
        if sol.status != 0 or len(sol.t) < len(te_all):
            tf = float(sol.t[-1]) if len(sol.t) else a
            raise SolverFailure(f"{method} failed at t = {tf:.6g} s: {sol.message}", tf,
                                last[1])
        X = sol.y[:, -1].copy()
        last[0], last[1] = b, X.copy()
        if progress is not None:
            progress(b)
    return traj

