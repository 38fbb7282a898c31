"""Zero-crossing events: guards checked after every accepted step, located, reset, logged.

A block declares guards ``g(t, x, u, p)`` (:attr:`blocksim.model.block.Block.guards`) with a
direction each (+1 rising, -1 falling, 0 either). After every accepted step the guards are
evaluated at its end (one output evaluation, then the guard kernels: the backend's
``guards(t, X, G)``); a sign change in the declared direction is located by
:func:`scipy.optimize.brentq` to ``RunSettings.event_tol`` on the step's dense output
(adaptive solvers) or on its cubic Hermite interpolant (fixed step, after which the step is
taken again up to the event). The earliest event of the step wins (guards crossing within
``event_tol`` of it fire together, in leaf order); the samples before it are logged, each
firing block's :meth:`~blocksim.model.block.Block.reset` gives its new state, and the
integration restarts at the event time. A terminal guard ends the run there (status ok).

**Re-arming.** After a reset the fired guard is normally on its crossed side. When the reset
sends it back (its value, or its motion just after the reset, points to the side it came
from, as a ball's reversed velocity does), the guard is re-armed at the level it has then:
if it crosses that level again in its direction, that is the next event. A ball whose
rebounds shrink to nothing (Zeno) then gives ever closer events, and the chattering limit
ends the run instead of letting the ball sink through the floor.

**Chattering.** More than ``RunSettings.max_chatter`` events within
``RunSettings.chatter_window`` seconds stop the run with :class:`Chattering` (the caller turns
it into a :class:`~blocksim.errors.SimulationError` naming the block, guard and time, with the
partial result).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from blocksim.errors import SimulationError
from blocksim.run.locating import BRENTQ_RTOL, locate_crossing
from blocksim.run.solvers import (
    KernelFault,
    NonFinite,
    SolverFailure,
    Trajectory,
    apply_hit,
    budget_failure,
    checked_rhs,
    narrowed,
    sample_logger,
    steps_below_floor,
)
from blocksim.run.stepping import hermite, rk_step

if TYPE_CHECKING:
    from blocksim.plan import ExecutionPlan
    from blocksim.run.settings import RunSettings, RunTimes


#: With guards, an adaptive step is at most the horizon over this.
MAX_STEP_FRACTION = 50


class Chattering(Exception):
    """Too many events in too short a time: ``t``, ``block``, ``guard``, ``count``."""

    def __init__(self, t: float, block: str, guard: str, count: int, window: float):
        super().__init__(f"chattering: {count} events within {window:g} s at t = {t:.10g} s "
                         f"(the last: block '{block}', guard '{guard}')")
        self.t, self.block, self.guard, self.count = t, block, guard, count


class EventState:
    """The guards of one run: their sides, levels and the events so far."""

    def __init__(self, plan: ExecutionPlan, P: np.ndarray, settings: RunSettings,
                 outputs: Callable, guards: Callable, rhs: Callable):
        self.plan, self.P = plan, P
        self.outputs, self._guards, self.rhs = outputs, guards, rhs
        lay = plan.layout
        rows = [(g, k) for g in plan.guards for k in range(g.n)]
        self.n = len(rows)
        self.leaf = [g.step.leaf for g, _ in rows]
        self.local = [k for _, k in rows]
        self.label = [lay.leaves[g.step.leaf] for g, _ in rows]
        self.name = [g.names[k] for g, k in rows]
        self.direction = np.array([g.directions[k] for g, k in rows], dtype=float)
        self.terminal = [g.terminal[k] for g, k in rows]
        self.tol = float(settings.event_tol)
        self.max_chatter = int(settings.max_chatter)
        self.window = float(settings.chatter_window)
        self.G = np.zeros(self.n)
        self.side = np.zeros(self.n)
        self.level = np.zeros(self.n)
        self.recent: deque[float] = deque()
        self.events: list[tuple[float, str, str]] = []

    def values(self, t: float, X: np.ndarray) -> np.ndarray:
        """The guards at ``(t, X)`` (a new array)."""
        return np.array(self._guards(t, X, self.G), dtype=float)

    def start(self, t: float, X: np.ndarray) -> np.ndarray:
        """Sides at the start (or a restart) of an integration; returns the guards."""
        g = self.values(t, X)
        self._sides(g)
        return g

    def _sides(self, g: np.ndarray) -> None:
        # in place: the compiled fixed-step loop shares these arrays
        rel = g - self.level
        s = np.sign(rel)
        self.side[:] = np.where(s != 0, s, self.side)
        back = (self.level != 0) & (self.side * g > 0)  # left the re-arm level's zone
        self.level[back] = 0.0

    def crossed(self, g_new: np.ndarray) -> np.ndarray:
        """Indices of the guards whose crossing in their direction ends in ``g_new``."""
        rel = g_new - self.level
        s, d = self.side, self.direction
        hit = (s != 0) & (s * rel <= 0) & ((d == 0) | (d == -s))
        return np.flatnonzero(hit)

    def after_step(self, g_new: np.ndarray) -> None:
        """Sides after a step without events."""
        self._sides(g_new)

    def locate(self, j: int, f: Callable[[float], float], ta: float, tb: float) -> float:
        """The time of guard ``j``'s crossing of its level in ``[ta, tb]``
        (:func:`~blocksim.run.locating.locate_crossing`)."""
        return locate_crossing(f, ta, tb, float(self.level[j]), float(self.side[j]), self.tol)

    def earliest(self, idx: np.ndarray, g_of: Callable[[float], np.ndarray], ta: float,
                 tb: float) -> tuple[float, list[int]]:
        """The earliest crossing among guards ``idx`` and every guard crossing within the
        tolerance of it (leaf order)."""
        times = [self.locate(int(j), lambda t, j=int(j): float(g_of(t)[j]), ta, tb)
                 for j in idx]
        t_ev = min(times)
        fired = sorted(int(j) for j, tj in zip(idx, times, strict=True)
                       if tj <= t_ev + self.tol)
        return t_ev, fired

    def fire(self, t: float, X: np.ndarray, fired: list[int]) -> bool:
        """Apply the resets of the ``fired`` guards at ``t`` to ``X`` (in place); log the
        events; re-arm; returns whether a terminal guard fired.

        Raises:
            Chattering: the chattering limit was passed.
            NonFinite: a reset gave a non-finite state.
        """
        lay = self.plan.layout
        x_before = X.copy()
        crossing = {j: -self.side[j] for j in fired}
        for j in fired:
            li, k = self.leaf[j], self.local[j]
            Y = np.array(self.outputs(t, X), dtype=float)
            blk = lay.blocks[li]
            sl = lay.leaf_x[li]
            new = blk.reset(t, X[sl].copy(), Y[lay.gather[li]], self.P[lay.leaf_p[li]], k)
            X[sl] = np.asarray(new, dtype=float).reshape(-1)
            self._log(t, j)
        if not np.isfinite(X).all():
            raise NonFinite(t, x_before, t)
        g0 = self.values(t, X)
        d = np.asarray(self.rhs(t, X), dtype=float)
        delta = max(self.tol, 1e-12 * max(1.0, abs(t)))
        g1 = self.values(t + delta, X + delta * d)
        for j in range(self.n):
            if j in crossing:
                c = crossing[j]
                if g0[j] != 0 and np.sign(g0[j]) == -c:
                    self.side[j], self.level[j] = -c, 0.0  # the reset sent it back
                elif (g1[j] - g0[j]) * c < 0:
                    self.side[j], self.level[j] = -c, g0[j]  # re-armed at its level
                else:
                    self.side[j], self.level[j] = c, 0.0
            elif g0[j] - self.level[j] != 0:
                self.side[j] = np.sign(g0[j] - self.level[j])
        return any(self.terminal[j] for j in fired)

    def _log(self, t: float, j: int) -> None:
        self.events.append((t, self.label[j], self.name[j]))
        self.recent.append(t)
        while self.recent and self.recent[0] < t - self.window:
            self.recent.popleft()
        if len(self.recent) > self.max_chatter:
            raise Chattering(t, self.label[j], self.name[j], len(self.recent), self.window)


def integrate_events_adaptive(fns: Any, ev: EventState, x0: np.ndarray, times: RunTimes,
                              settings: RunSettings, keep: np.ndarray | None,
                              traj: Trajectory, hit: Callable | None = None) -> Trajectory:
    """Adaptive integration with scipy's ``settings.solver`` and events (module docstring):
    ``fns`` gives ``rhs(t, x)`` and ``outputs(t, x)``; pieces end at breakpoints and hits.
    The solver integrates the continuous states only (:mod:`blocksim.run.partial`)."""
    import scipy.integrate

    from blocksim.run.partial import continuous_part

    part = continuous_part(ev.plan.layout.continuous_index)

    cls = getattr(scipy.integrate, settings.solver)
    # Guards are checked at the ends of steps: a step over which a guard crosses twice
    # would miss both crossings. As Simulink does by default, steps are at most a fiftieth
    # of the horizon (a smaller max_step is kept).
    max_step = min(settings.max_step, (times.t1 - times.t0) / MAX_STEP_FRACTION)
    tols = {"rtol": settings.rtol, "atol": settings.atol}
    opts = {**tols, "max_step": max_step}
    t_log = times.t_log
    hit_at = {float(th): r for r, th in enumerate(times.hits)} if hit is not None else {}
    X = np.array(x0, dtype=float)
    last = [times.t0, X.copy()]  # the last accepted step: where a failure is reported from
    log = sample_logger(fns.outputs, keep, traj, last)
    k = 0  # next log time
    pieces = times.pieces
    floor, below = settings.step_floor(), 0  # below: steps in a row under the floor
    for j, (a, b) in enumerate(pieces):
        final = j == len(pieces) - 1
        fun = checked_rhs(fns.rhs, b, last)
        if a in hit_at:
            apply_hit(hit, a, X, times.due[hit_at[a]])
        end_log = final and b not in hit_at
        t = a
        while k < len(t_log) and t_log[k] <= t:
            log(float(t_log[k]), X)
            k += 1
        ev.start(t, X)
        Xt, sfun = X, part.wrap(fun, X)  # the held rest of the state, the solver's rhs
        solver = cls(sfun, t, part.part(X), b, **opts)
        t_resume = -math.inf  # where a narrowed-down restart gets its normal step size back
        while solver.status == "running":
            try:
                message = solver.step()
            except NonFinite as e:  # as in integrate_adaptive: narrow down, or step around
                traj.n_rhs += int(solver.nfev)
                solver = narrowed(cls, sfun, solver, e, b, max_step, tols)
                t_resume = float(e.t)
                continue
            if solver.status == "failed":
                raise SolverFailure(f"{settings.solver} failed at t = {solver.t:.6g} s: "
                                    f"{message}", float(solver.t),
                                    part.full(solver.y, Xt).copy())
            traj.n_steps += 1
            t_old, t_new = float(solver.t_old), float(solver.t)
            x_new = part.full(solver.y, Xt)
            last[0], last[1] = t_new, x_new.copy()
            g_new = ev.values(t_new, x_new)
            idx = ev.crossed(g_new)
            dense = (part.dense(solver.dense_output(), Xt) if (idx.size or k < len(t_log))
                     else None)
            if idx.size:
                t_ev, fired = ev.earliest(idx, lambda s, _d=dense: ev.values(s, _d(s)), t_old,
                                          t_new)
                while k < len(t_log) and t_log[k] < t_ev:
                    log(float(t_log[k]), dense(float(t_log[k])))
                    k += 1
                X = np.array(dense(t_ev), dtype=float) if t_ev < t_new else x_new.copy()
                terminal = ev.fire(t_ev, X, fired)
                if terminal:
                    log(t_ev, X)
                    traj.n_rhs += int(solver.nfev)
                    return traj
                traj.n_rhs += int(solver.nfev)
                last[0], last[1] = t_ev, X.copy()
                ev.start(t_ev, X)
                Xt, sfun = X, part.wrap(fun, X)
                solver = cls(sfun, t_ev, part.part(X), b, **opts)
                continue
            while k < len(t_log) and (t_log[k] < t_new or (t_log[k] == t_new and (
                    end_log or t_new < b))):
                tk = float(t_log[k])
                log(tk, x_new if tk == t_new else dense(tk))
                k += 1
            ev.after_step(g_new)
            h = float(solver.step_size or 0.0)
            below = steps_below_floor(below, h, floor, solver.status == "running")
            stop = budget_failure(settings.solver, settings, traj.n_rhs + int(solver.nfev), t_new,
                                  h, below, x_new)
            if stop is not None:  # the evaluation budget and the smallest step
                raise stop
            if t_new > t_resume > -math.inf and solver.status == "running":
                traj.n_rhs += int(solver.nfev)  # past the trouble: normal step sizes again
                solver = cls(sfun, t_new, part.part(x_new).copy(), b, **opts)
                t_resume = -math.inf
        traj.n_rhs += int(solver.nfev)
        X = part.full(solver.y, Xt).copy()
    t1 = pieces[-1][1]
    if t1 in hit_at:
        apply_hit(hit, t1, X, times.due[hit_at[t1]])
        if k < len(t_log) and t_log[k] == t1:
            log(t1, X)
    return traj


def _finish_step(fns: Any, ev: EventState, method: str, t: float, t_end: float, t_hi: float,
                 X: np.ndarray, first: tuple[np.ndarray, np.ndarray] | None,
                 traj: Trajectory, log: Callable) -> tuple[np.ndarray, bool]:
    """Integrate ``[t, t_end]`` (one grid step) from ``X`` with events: ``first`` is the
    already taken whole step (its end state and ``f(t, X)``), if any. Returns the state at
    ``t_end`` and whether a terminal guard ended the run (then at the event's time)."""
    stages = 4 if method == "rk4" else 1
    rhs_into = fns.rhs_into
    while True:
        if first is not None:
            x_new, f0 = first
            first = None
        else:
            x_new, f0 = rk_step(rhs_into, method, t, X, t_end - t, t_hi)
            traj.n_rhs += stages
            if not np.isfinite(x_new).all():
                raise NonFinite(t, X.copy(), t)
        g_new = ev.values(t_end, x_new)
        idx = ev.crossed(g_new)
        if not idx.size:
            ev.after_step(g_new)
            return x_new, False
        f1 = rhs_into(t_end, x_new, np.empty(X.size)).copy()
        interp = hermite(t, X, f0, t_end, x_new, f1)
        t_ev, fired = ev.earliest(idx, lambda s, _i=interp: ev.values(s, _i(s)), t, t_end)
        if t_ev > t:
            X, _ = rk_step(rhs_into, method, t, X, t_ev - t, t_ev)
            traj.n_rhs += stages
        if ev.fire(t_ev, X, fired):
            log(t_ev, X)
            return X, True
        ev.start(t_ev, X)
        t = t_ev
        if t >= t_end:
            return X, False


def integrate_events_fixed(fns: Any, ev: EventState, x0: np.ndarray, times: RunTimes,
                           settings: RunSettings, keep: np.ndarray | None,
                           traj: Trajectory, hit: Callable | None = None) -> Trajectory:
    """Fixed-step integration (``rk4``/``euler``) with events (module docstring): a step
    whose end shows a crossing is interpolated (cubic Hermite), the event located, the step
    taken again up to it, the reset applied, and the rest of the step taken."""
    from blocksim.run.hits import nearest_rows

    grid, log_mask, t_hi_of = times.fixed_grid(settings.dt)
    rows = nearest_rows(grid, times.hits) if hit is not None else None
    X = np.array(x0, dtype=float)
    last = [float(grid[0]), X.copy()]
    log = sample_logger(fns.outputs, keep, traj, last)
    ev.start(float(grid[0]), X)
    for i in range(len(grid) - 1):
        t, t_end = float(grid[i]), float(grid[i + 1])
        last[0], last[1] = t, X.copy()
        if rows is not None and rows[i] >= 0:
            apply_hit(hit, t, X, times.due[rows[i]])
            ev.start(t, X)
        if log_mask[i]:
            log(t, X)
        try:
            X, terminal = _finish_step(fns, ev, settings.solver, t, t_end, float(t_hi_of[i]),
                                       X, None, traj, log)
        except (NonFinite, KernelFault, Chattering):
            raise
        except Exception as exc:  # a block function raised within the step: say where
            raise KernelFault(t, X.copy(), exc, [(t, X.copy()), (t_end, X.copy())]) from exc
        if terminal:
            return traj
        traj.n_steps += 1
    t_end = float(grid[-1])
    if rows is not None and rows[-1] >= 0:
        apply_hit(hit, t_end, X, times.due[rows[-1]])
    log(t_end, X)
    return traj


def integrate_events_compiled(run: Any, ev: EventState, x0: np.ndarray, times: RunTimes,
                              settings: RunSettings, keep: np.ndarray | None,
                              traj: Trajectory) -> Trajectory:
    """:func:`integrate_events_fixed` on the compiled fixed-step loop (``run``: a
    :class:`~blocksim.backends.numba.run.FastRun`): the loop checks the guards after every
    step and returns at a crossing; the event is located and the step finished here, then
    the loop resumes at the next grid step."""
    from blocksim.run.hits import nearest_rows

    grid, log_mask, t_hi_of = times.fixed_grid(settings.dt)
    grid = np.ascontiguousarray(grid, dtype=np.float64)
    loop = run.plan.prepare_loop()
    n, nsteps = run.n_states, len(grid) - 1
    X = np.array(x0, dtype=np.float64)
    mask = np.ascontiguousarray(log_mask[:nsteps], dtype=np.bool_)
    kidx = (np.arange(run.n_outputs, dtype=np.int64) if keep is None
            else np.ascontiguousarray(keep, dtype=np.int64))
    n_log = int(mask.sum())
    TLOG, XLOG, YLOG = np.empty(n_log), np.empty((n_log, n)), np.empty((n_log, kidx.size))
    K = np.empty((5, n))
    ST = np.zeros(3, dtype=np.int64)
    rows = nearest_rows(grid, times.hits) if run.hit is not None else None
    extra = ((rows, np.ascontiguousarray(times.due, dtype=np.int64))
             if rows is not None else ())
    G = np.zeros(ev.n)
    dirs = np.ascontiguousarray(ev.direction, dtype=np.float64)
    log = sample_logger(run.outputs, keep, traj, [float(grid[0]), X.copy()])
    stages = 4 if settings.solver == "rk4" else 1
    flushed = 0

    def flush() -> None:
        nonlocal flushed
        j = int(ST[1])
        traj.t.extend(TLOG[flushed:j].tolist())
        traj.X.extend(XLOG[flushed:j].copy())
        traj.Y.extend(YLOG[flushed:j].copy())
        flushed = j

    ev.start(float(grid[0]), X)
    i0 = 0
    try:
        while i0 < nsteps:
            try:
                status = int(loop(grid, t_hi_of, mask, i0, nsteps, settings.solver == "rk4",
                                  X, run.P, run.W, K, kidx, TLOG, XLOG, YLOG, ST, *extra,
                                  ev.side, ev.level, dirs, G))
            except Exception as exc:  # a block function raised inside the loop
                t = float(grid[int(ST[0])])
                raise KernelFault(t, K[4].copy() if ST[2] else X.copy(), exc) from exc
            i = int(ST[0])
            traj.n_rhs += (i - i0 + (status == 4)) * stages
            traj.n_steps += i - i0 + (status == 4)
            if status == 0:
                break
            flush()
            t = float(grid[i])
            if status == 4:  # a crossing in step i: locate it, finish the step here
                X_end, terminal = _finish_step(run, ev, settings.solver, t, float(grid[i + 1]),
                                               float(t_hi_of[i]), K[4].copy(),
                                               (X.copy(), K[0].copy()), traj, log)
                if terminal:
                    return traj
                X[:] = X_end
                i0 = i + 1
                continue
            if status == 3:
                raise NonFinite(t, K[4].copy(), t, due=times.due[rows[i]])
            if status == 1:
                raise NonFinite(t, X.copy(), float(grid[i - 1]) if i else t)
            raise NonFinite(t, K[4].copy(), t, X.copy())
    finally:
        flush()
    t_end = float(grid[-1])
    if rows is not None and rows[-1] >= 0:
        apply_hit(run.hit, t_end, X, times.due[rows[-1]])
    log(t_end, X)
    return traj


def run_with_events(plan: ExecutionPlan, fns: Any, P: np.ndarray, x0: np.ndarray,
                    times: RunTimes, settings: RunSettings, keep: np.ndarray | None,
                    traj: Trajectory, hit: Callable | None = None) -> Trajectory:
    """A run of a plan with guards on the bound functions ``fns`` (plain or compiled:
    ``rhs``, ``rhs_into``, ``outputs``, ``guards``); the events go to ``traj.events``."""
    ev = EventState(plan, P, settings, fns.outputs, fns.guards, fns.rhs)
    traj.events = ev.events
    try:
        if settings.fixed_step and hasattr(fns, "integrate_rk45"):  # the compiled path
            return integrate_events_compiled(fns, ev, x0, times, settings, keep, traj)
        if settings.fixed_step:
            return integrate_events_fixed(fns, ev, x0, times, settings, keep, traj, hit)
        return integrate_events_adaptive(fns, ev, x0, times, settings, keep, traj, hit)
    except (NonFinite, KernelFault, SolverFailure, Chattering):
        raise
    except Exception as exc:  # a guard or a reset raised: the usual named failure
        t = traj.t[-1] if traj.t else times.t0
        x = traj.X[-1] if traj.X else np.array(x0, dtype=float)
        raise KernelFault(t, np.array(x, dtype=float), exc) from exc


def chattering_error(source: str | None, exc: Chattering, t_kept: float) -> SimulationError:
    """The :class:`SimulationError` of a chattering run (block, guard and time named)."""
    where = f"{source}: " if source else ""
    return SimulationError(
        f"{where}block '{exc.block}' is chattering: {exc.count} events within the "
        f"chattering window at t = {exc.t:.10g} s (the last: guard '{exc.guard}'), more than "
        f"max_chatter allows (a Zeno behaviour, or a guard that keeps firing); the result up "
        f"to t = {t_kept:.6g} s is kept in err.result", time=exc.t, block=exc.block,
        port=exc.guard)


def write_events_csv(path: Any, events: list[tuple[float, str, str]]) -> None:
    """``events`` as CSV: a header ``t,block,guard`` and one row per event (``t`` with 17
    significant digits: read back exactly)."""
    import csv

    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "block", "guard"])
        for t, block, guard in events:
            w.writerow([repr(float(t)), block, guard])


__all__ = ["BRENTQ_RTOL", "MAX_STEP_FRACTION", "Chattering", "EventState", "chattering_error",
           "integrate_events_adaptive", "integrate_events_compiled", "integrate_events_fixed",
           "run_with_events",
           "write_events_csv"]
