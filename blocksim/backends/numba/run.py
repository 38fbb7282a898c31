"""A compiled plan bound to one run: its parameters, work array and integration calls."""

from __future__ import annotations

import time as _time
from typing import TYPE_CHECKING

import numpy as np

from blocksim.backends.numba.rk45 import integrate_rk45
from blocksim.run.hits import nearest_rows
from blocksim.run.solvers import (
    KernelFault,
    NonFinite,
    Progress,
    Trajectory,
    apply_hit,
    first_bad_stage,
)

if TYPE_CHECKING:
    from blocksim.backends.numba.plan import FastPlan
    from blocksim.run.settings import RunSettings, RunTimes

#: Steps per call of the compiled loop: between calls, Python reports progress and sees
#: Ctrl-C. A few milliseconds of work for small diagrams; the call itself costs microseconds.
CHUNK_STEPS = 20_000


class FastRun:
    """The compiled functions of one run (:meth:`FastPlan.bind`).

    Holds the run's parameter vector ``P`` (a private copy) and work array ``W``; the plan's
    compiled code is shared. Not for use from two threads at once: bind once per thread.
    """

    def __init__(self, plan: FastPlan, P: np.ndarray):
        self.plan = plan
        self.module = plan.module
        self.n_states = plan.n_states
        self.n_outputs = plan.n_outputs
        self.P = np.array(P, dtype=np.float64)
        self.W = np.zeros(plan.n_work)
        self.Y = self.W[:plan.n_outputs]
        self._evaluate = plan.module.evaluate  # mode 0: the right-hand side, 1: the outputs
        #: ``hit(t, X, due)`` for a plan with sample rates, else ``None``
        self.hit = self._hit if plan.plan.hybrid else None
        #: ``guards(t, X, G) -> G`` for a plan with guards, else ``None``
        self.guards = self._guards if plan.plan.n_guards else None

    def _hit(self, t: float, X: np.ndarray, due: np.ndarray) -> np.ndarray:
        self.module.hit(t, X, self.P, self.W, np.ascontiguousarray(due, dtype=np.int64))
        return X

    def _guards(self, t: float, X: np.ndarray, G: np.ndarray) -> np.ndarray:
        self.module.guards(t, np.ascontiguousarray(X, dtype=np.float64), self.P, self.W, G)
        return G

    # -- the calls integrate_adaptive and analysis make -------------------------------------
    def rhs_into(self, t: float, x: np.ndarray, dx: np.ndarray) -> np.ndarray:
        """``dx = x'(t, x)`` in place (``x``, ``dx``: contiguous float64 arrays)."""
        self._evaluate(t, x, dx, self.P, self.W, 0)
        return dx

    def rhs(self, t: float, x: np.ndarray) -> np.ndarray:
        """``x'(t, x)`` as a new array (what scipy's solvers want)."""
        dx = np.empty(self.n_states)
        self._evaluate(t, np.ascontiguousarray(x, dtype=np.float64), dx, self.P, self.W, 0)
        return dx

    def rhs_checked(self, t: float, x: np.ndarray) -> np.ndarray | None:
        """:meth:`rhs`, or ``None`` when ``x`` or ``x'`` is not finite (checked compiled)."""
        dx = np.empty(self.n_states)
        if self.plan.prepare_finite()(t, np.ascontiguousarray(x, dtype=np.float64), dx,
                                      self.P, self.W):
            return dx
        return None

    def outputs(self, t: float, x: np.ndarray) -> np.ndarray:
        """All outputs ``Y`` at ``(t, x)``; a view of the run's buffer (copy to keep)."""
        x = np.ascontiguousarray(x, dtype=np.float64)
        self._evaluate(t, x, x, self.P, self.W, 1)
        return self.Y

    # -- the compiled loops (fixed step, RK45) ---------------------------------------------------
    def integrate_rk45(
        self,
        x0: np.ndarray,
        times: RunTimes,
        settings: RunSettings,
        keep: np.ndarray | None,
        progress: Progress | None = None,
        traj: Trajectory | None = None,
    ) -> Trajectory:
        """:func:`blocksim.run.solvers.integrate_adaptive` (``solver="RK45"``) on the compiled
        loop: scipy's RK45 step for step, the same logging, counts and exceptions; see
        :mod:`blocksim.backends.numba.rk45`."""
        return integrate_rk45(self, x0, times, settings, keep, progress, traj)

    def integrate_radau(
        self,
        x0: np.ndarray,
        times: RunTimes,
        settings: RunSettings,
        keep: np.ndarray | None,
        jac: dict | None,
        progress: Progress | None = None,
        traj: Trajectory | None = None,
    ) -> Trajectory:
        """:func:`blocksim.run.solvers.integrate_adaptive` (``solver="Radau"``, Jacobian
        options ``jac``) on the compiled loop: scipy's Radau step for step, the same
        logging, counts and exceptions; see :mod:`blocksim.backends.numba.radau`."""
        from blocksim.backends.numba.radau_driver import integrate_radau

        return integrate_radau(self, x0, times, settings, keep, jac, progress, traj)

    def integrate_fixed(
        self,
        x0: np.ndarray,
        times: RunTimes,
        settings: RunSettings,
        keep: np.ndarray | None,
        progress: Progress | None = None,
        traj: Trajectory | None = None,
    ) -> Trajectory:
        """:func:`blocksim.run.solvers.integrate_fixed` on the compiled loop: same arguments, same
        arithmetic, same logging and the same exceptions (raised here, in Python, from the
        status the loop returns), so the caller diagnoses failures as on the plain path.
        """
        grid, log_mask, t_hi_of = times.fixed_grid(settings.dt)
        method = settings.solver
        loop = self.plan.prepare_loop()
        traj = traj or Trajectory()
        n = self.n_states
        X = np.array(x0, dtype=np.float64)
        grid = np.ascontiguousarray(grid, dtype=np.float64)
        nsteps = len(grid) - 1
        mask = np.ascontiguousarray(log_mask[:nsteps], dtype=np.bool_)
        kidx = (np.arange(self.n_outputs, dtype=np.int64) if keep is None
                else np.ascontiguousarray(keep, dtype=np.int64))
        n_log = int(mask.sum())
        TLOG = np.empty(n_log)
        XLOG = np.empty((n_log, n))
        YLOG = np.empty((n_log, kidx.size))
        K = np.empty((5, n))
        ST = np.zeros(3, dtype=np.int64)
        hybrid = self.hit is not None
        rows = nearest_rows(grid, times.hits) if hybrid else None
        extra = (rows, np.ascontiguousarray(times.due, dtype=np.int64)) if hybrid else ()
        rk4 = method == "rk4"
        stages = 4 if rk4 else 1
        last_report = _time.perf_counter()

        def keep_logged() -> None:
            j = int(ST[1])
            traj.t.extend(TLOG[:j].tolist())
            traj.X.extend(XLOG[:j].copy())
            traj.Y.extend(YLOG[:j].copy())

        status = 0
        i0 = 0
        try:
            while i0 < nsteps:
                i1 = min(i0 + CHUNK_STEPS, nsteps)
                status = int(loop(grid, t_hi_of, mask, i0, i1, rk4, X, self.P, self.W, K,
                                  kidx, TLOG, XLOG, YLOG, ST, *extra))
                if status:
                    break
                i0 = i1
                if progress is not None:
                    now = _time.perf_counter()
                    if now - last_report > 0.25:
                        progress(float(grid[i1]))
                        last_report = now
        except KeyboardInterrupt:
            keep_logged()
            raise
        except Exception as exc:  # a block function raised inside the loop: say where
            keep_logged()
            i = int(ST[0])
            t = float(grid[i])
            if ST[2]:  # inside a sample hit: xs is the state before it
                raise KernelFault(t, K[4].copy(), exc, due=times.due[rows[i]]) from exc
            h = float(grid[i + 1]) - t
            xs = K[4].copy()
            cands = [(t, X.copy()), (t + 0.5 * h, xs), (float(t_hi_of[i]), xs)]
            raise KernelFault(t, X.copy(), exc, cands) from exc
        keep_logged()
        if status:
            i = int(ST[0])
            t = float(grid[i])
            if status == 3:  # not finite after the sample hit at step i; xs: before it
                traj.n_rhs += i * stages
                traj.n_steps += i
                raise NonFinite(t, K[4].copy(), t, due=times.due[rows[i]])
            if status == 1:  # a logged output is not finite; X is the step's start state
                traj.n_rhs += i * stages
                traj.n_steps += i
                raise NonFinite(t, X.copy(), float(grid[i - 1]) if i else t)
            traj.n_rhs += (i + 1) * stages
            traj.n_steps += i + 1
            h = float(grid[i + 1]) - t
            xs = K[4].copy()  # the state at the start of the failed step
            t_bad, x_bad = first_bad_stage(self.rhs_into, method, t, h, float(t_hi_of[i]),
                                           xs.copy())
            raise NonFinite(t_bad, xs, t, X.copy() if x_bad is None else x_bad)
        traj.n_rhs += nsteps * stages
        traj.n_steps += nsteps
        t_end = float(grid[-1])
        if hybrid and rows[-1] >= 0:
            apply_hit(self.hit, t_end, X, times.due[rows[-1]])
        try:
            Y = self.outputs(t_end, X)
        except Exception as exc:
            raise KernelFault(t_end, X.copy(), exc) from exc
        if not np.isfinite(Y).all():
            raise NonFinite(t_end, X.copy(), float(grid[-2]))
        traj.t.append(t_end)
        traj.X.append(X.copy())
        traj.Y.append(Y.copy() if keep is None else Y[keep])
        return traj


__all__ = ["CHUNK_STEPS", "FastRun"]
