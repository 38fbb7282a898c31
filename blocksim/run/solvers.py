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
from typing import TYPE_CHECKING

import numpy as np

from blocksim.backends.interpreter import raises_for_non_finite
from blocksim.run.direct import bound_jacobian, compiled_rhs, direct_rhs
from blocksim.run.hits import nearest_rows

if TYPE_CHECKING:
    from blocksim.run.settings import RunSettings, RunTimes

FIXED_STEP = ("rk4", "euler")
ADAPTIVE = ("RK45", "RK23", "DOP853", "Radau", "BDF", "LSODA")
SOLVERS = FIXED_STEP + ADAPTIVE

Progress = Callable[[float], None]
_isfinite1 = math.isfinite


class NonFinite(Exception):
    """Raised inside an integration when a state or derivative is NaN or infinite."""

    def __init__(self, t: float, x_good: np.ndarray, t_good: float,
                 x_bad: np.ndarray | None = None, due: np.ndarray | None = None):
        super().__init__(t)
        self.t, self.x_good, self.t_good = t, x_good, t_good
        #: for a value produced at a sample hit: its due flags (``x_good``: the state before)
        self.due = due
        #: the state the failing evaluation was made at (an RK stage, a Newton iterate), if
        #: it differs from ``x_good``: the value may come from the state, not from the time
        self.x_bad = x_bad


class KernelFault(Exception):
    """A block function raised inside an integration; ``t``/``x`` say where."""

    def __init__(self, t: float, x: np.ndarray, exc: BaseException,
                 candidates: list[tuple[float, np.ndarray]] | None = None,
                 due: np.ndarray | None = None):
        super().__init__(f"{type(exc).__name__}: {exc}")
        self.t, self.x, self.exc = t, x, exc
        #: for a kernel that raised at a sample hit: its due flags (``x``: the state before)
        self.due = due
        #: (time, state) pairs at which the failing evaluation may have happened
        self.candidates = candidates or [(t, x)]


class SolverFailure(Exception):
    """scipy's solver gave up (step size too small, ...)."""

    def __init__(self, message: str, t: float, x: np.ndarray):
        super().__init__(message)
        self.t, self.x = t, x


#: Accepted steps in a row, inside a piece (not clipped at its end), below the run's time
#: resolution (:meth:`~blocksim.run.settings.RunSettings.step_floor`) after which an adaptive
#: run stops. One such step is no collapse: scipy's initial-step rule, restarting a piece at a
#: state that is zero to round-off (x' = -x(t - 1) from x = 1 reaches x(1) = 0), takes ten
#: ulps of t as its first step and then grows it tenfold a step; a step that keeps shrinking
#: stays below for thousands.
BELOW_FLOOR_STEPS = 16


def solver_raised(method: str, t: float, exc: ValueError, x: np.ndarray) -> SolverFailure:
    """The :class:`SolverFailure` for a ``ValueError`` raised inside a step of scipy's solver."""
    return SolverFailure(f"{method} failed at t = {t:.6g} s: {exc} (inside the solver's step: "
                         "its Jacobian or iteration matrix is not finite, e.g. for a tolerance "
                         "below the resolution of the numbers)", t, x)


def steps_below_floor(below: int, h: float, floor: float, inside: bool) -> int:
    """The count of accepted steps in a row below ``floor``, after a step ``h`` (``inside``:
    not clipped at the end of its piece)."""
    return below + 1 if inside and 0.0 < h < floor else 0


def budget_failure(method: str, settings: RunSettings, spent: int, t: float, h: float,
                   below: int, x: np.ndarray) -> SolverFailure | None:
    """The :class:`SolverFailure` of an adaptive run that has made more than
    ``settings.max_rhs`` right-hand-side evaluations (``spent``) or whose last ``below``
    accepted steps, the last ``h`` ending at ``t``, were all below the run's time resolution
    (:meth:`~blocksim.run.settings.RunSettings.step_floor`) inside their pieces, more than
    :data:`BELOW_FLOOR_STEPS` of them; ``None`` if neither.
    """
    floor = settings.step_floor()
    cause = ("the solution changes faster than the solver can follow (a fast oscillation, a "
             "stiff mode): check the model or choose another solver")
    if spent > settings.max_rhs:
        why = (f"it made {spent} right-hand-side evaluations, more than its budget max_rhs = "
               f"{settings.max_rhs}; its last step was {h:.3g} s. If the step keeps "
               f"shrinking, {cause}; raise max_rhs ([solver] max_rhs, --max-rhs) if the run "
               "needs more evaluations")
    elif below > BELOW_FLOOR_STEPS:
        why = (f"the step size fell to {h:.3g} s, below the time resolution of the run "
               f"({floor:.3g} s) for {below} steps in a row, after {spent} right-hand-side "
               f"evaluations: {cause}")
    else:
        return None
    return SolverFailure(f"{method} stopped at t = {t:.10g} s: {why}", t,
                         np.array(x, dtype=float))


@dataclass
class Trajectory:
    """What an integrator produced: log times, states and outputs at those times."""

    t: list[float] = field(default_factory=list)
    X: list[np.ndarray] = field(default_factory=list)
    Y: list[np.ndarray] = field(default_factory=list)
    n_rhs: int = 0
    n_steps: int = 0
    #: zero-crossing events ``(t, block, guard)`` (:mod:`blocksim.run.events`)
    events: list[tuple[float, str, str]] = field(default_factory=list)


def end_hit(hit: Callable | None, hit_at: dict[float, int], times: RunTimes, x: np.ndarray,
            log: Callable[[float, np.ndarray], None]) -> None:
    """A sample hit at the end of the horizon of ``times`` (``hit_at``: the row of
    ``times.due`` by hit time): applied to ``x``, then its sample logged with ``log``; the
    adaptive loops end their last piece without it."""
    t1 = times.t1
    if t1 in hit_at:
        apply_hit(hit, t1, x, times.due[hit_at[t1]])
        if times.t_log.size and times.t_log[-1] == t1:
            log(t1, x)


def apply_hit(hit: Callable, t: float, X: np.ndarray, due: np.ndarray) -> None:
    """``hit(t, X, due)`` in place; a non-finite result or a raising kernel becomes
    :class:`NonFinite` / :class:`KernelFault` carrying ``due`` and the state before."""
    x_pre = X.copy()
    try:
        hit(t, X, due)
    except Exception as exc:
        if raises_for_non_finite(exc):
            raise NonFinite(t, x_pre, t, due=due) from exc
        raise KernelFault(t, x_pre, exc, due=due) from exc
    if not np.isfinite(X).all():
        raise NonFinite(t, x_pre, t, due=due)


def integrate_fixed(
    rhs_into: Callable,
    outputs: Callable,
    x0: np.ndarray,
    times: RunTimes,
    settings: RunSettings,
    keep: np.ndarray | None,
    progress: Progress | None = None,
    traj: Trajectory | None = None,
    hit: Callable | None = None,
) -> Trajectory:
    """Fixed-step integration with ``settings.solver`` over the grid of ``times`` (steps of
    ``settings.dt`` plus breakpoints, log times and sample hits), logging at the log times.

    Steps whose end is a breakpoint evaluate their last stage just before it. With ``hit``
    (a plan with sample rates), ``hit(t, X, due)`` is applied at each grid point that is a
    sample hit, before that point's sample is logged and the next step taken.
    """
    grid, log_mask, t_hi_of = times.fixed_grid(settings.dt)
    rows = nearest_rows(grid, times.hits) if hit is not None else None
    due_of = times.due
    method = settings.solver
    traj = traj or Trajectory()
    n = x0.size
    X = x0.copy()
    k1, k2, k3, k4, xs = (np.empty(n) for _ in range(5))
    isfinite = np.isfinite
    nsteps = len(grid) - 1
    last_report = _time.perf_counter()
    stages = 4 if method == "rk4" else 1
    t = float(grid[0])
    try:
        for i in range(nsteps):
            t = float(grid[i])
            h = float(grid[i + 1]) - t
            t_hi = float(t_hi_of[i])
            Y = None
            if rows is not None and rows[i] >= 0:
                apply_hit(hit, t, X, due_of[rows[i]])
            rhs_into(t, X, k1)
            if log_mask[i]:
                Y = outputs(t, X)
                if not isfinite(Y).all():
                    # A non-finite output (even one no state depends on) stops the run too.
                    traj.n_rhs += i * stages
                    traj.n_steps += i
                    raise NonFinite(t, X.copy(), float(grid[i - 1]) if i else t)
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
                t_bad, x_bad = first_bad_stage(rhs_into, method, t, h, t_hi, xs.copy())
                raise NonFinite(t_bad, xs.copy(), t, X.copy() if x_bad is None else x_bad)
            if progress is not None and (i & 1023) == 0:
                now = _time.perf_counter()
                if now - last_report > 0.25:
                    progress(t)
                    last_report = now
    except (NonFinite, KernelFault, KeyboardInterrupt):
        raise
    except Exception as exc:  # a block function raised: say where, keep what was computed
        # The failing call was one of this step's stages: offer each to the diagnosis.
        h = float(grid[min(i + 1, nsteps)]) - t if nsteps else 0.0
        cands = [(t, X.copy()), (t + 0.5 * h, xs.copy()), (float(t_hi_of[i]), xs.copy())]
        raise KernelFault(t, X.copy(), exc, cands) from exc
    traj.n_rhs += nsteps * stages
    traj.n_steps += nsteps
    t_end = float(grid[-1])
    if rows is not None and rows[-1] >= 0:
        apply_hit(hit, t_end, X, due_of[rows[-1]])
    Y = outputs(t_end, X)
    if not isfinite(Y).all():
        raise NonFinite(t_end, X.copy(), float(grid[-2]))
    traj.t.append(t_end)
    traj.X.append(X.copy())
    traj.Y.append(Y.copy() if keep is None else Y[keep])
    return traj


def first_bad_stage(rhs_into: Callable, method: str, t: float, h: float, t_hi: float,
                     x: np.ndarray) -> tuple[float, np.ndarray | None]:
    """Re-run a failed fixed step from its start ``x``: where the first non-finite stage is.

    Returns that stage's (time, state), so the failure is diagnosed at the evaluation that
    produced it (a NaN caused by the state, such as the square root of a negative pressure,
    does not show at the step's start state). ``(t + h, None)`` if every stage is finite
    (the sum itself overflowed).
    """
    k = np.empty(x.size)
    if method == "rk4":
        plan = ((t, 0.0), (t + 0.5 * h, 0.5 * h), (t + 0.5 * h, 0.5 * h), (t_hi, h))
    else:
        plan = ((t, 0.0),)
    prev = np.zeros(x.size)
    for ts, c in plan:
        xs = x + c * prev
        rhs_into(ts, xs, k)
        if not (np.isfinite(xs).all() and np.isfinite(k).all()):
            return ts, xs
        prev = k.copy()
    return t + h, None


def checked_rhs(rhs: Callable, b: float, last: list, rhs_checks_finite: bool = False,
                direct: bool = True) -> Callable[[float, np.ndarray], np.ndarray]:
    """``rhs(t, x)`` for scipy's solvers inside a piece ending at ``b`` (time clamped just
    below ``b``), raising :class:`NonFinite` for a NaN/Inf state or derivative and
    :class:`KernelFault` for a raising block function. ``last``: ``[t, x]`` of the last
    accepted step (updated by the caller), the good point a failure reports. With
    ``rhs_checks_finite``, ``rhs`` itself returns ``None`` for a non-finite value.

    When ``rhs`` is a compiled run's ``rhs_checked`` (and ``direct``), the function calls
    its compiled kernel itself (:func:`blocksim.run.direct.compiled_rhs`): one Python call
    per evaluation instead of three, the same numbers."""
    b_minus = math.nextafter(b, -math.inf)
    isfinite = np.isfinite
    parts = compiled_rhs(rhs) if rhs_checks_finite and direct else None
    if parts is not None:
        def fault(t: float, x: np.ndarray, exc: Exception | None) -> None:
            if exc is None or raises_for_non_finite(exc):
                raise NonFinite(t, last[1].copy(), last[0], x.copy()) from exc
            raise KernelFault(t, x.copy(), exc) from exc
        return direct_rhs(parts, b, fault, checked_rhs(rhs, b, last, True, direct=False))

    def fun(t: float, x: np.ndarray) -> np.ndarray:
        try:
            d = rhs(t if t < b else b_minus, x)
        except Exception as exc:  # a block function raised: say where
            if raises_for_non_finite(exc):  # math.sin(inf): a value, narrowed down
                raise NonFinite(t, last[1].copy(), last[0], x.copy()) from exc
            raise KernelFault(t, x.copy(), exc) from exc
        if rhs_checks_finite:
            bad = d is None
        else:
            # One sum of squares is finite when every element is (two dot products cost
            # a third of two isfinite reductions); if it is not, the exact test decides,
            # since a sum of large finite squares may overflow too.
            bad = not (_isfinite1(d.dot(d) + x.dot(x))
                       or (isfinite(d).all() and isfinite(x).all()))
        if bad:
            raise NonFinite(t, last[1].copy(), last[0], x.copy())
        return d
    return fun


def sample_logger(outputs: Callable, keep: np.ndarray | None, traj: Trajectory, last: list,
                  b: float = math.inf) -> Callable[[float, np.ndarray], None]:
    """``log(t, x)``: append the sample ``(t, x, outputs(t, x))`` to ``traj`` (outputs
    evaluated just below ``b`` at ``t >= b``, the end of a piece that is not the last);
    a raising block function is a :class:`KernelFault`, a non-finite output a
    :class:`NonFinite` (``last``: ``[t, x]`` of the last good point)."""
    b_minus = math.nextafter(b, -math.inf) if math.isfinite(b) else b
    isfinite = np.isfinite

    def log(tk: float, xk: np.ndarray) -> None:
        try:
            Y = outputs(tk if tk < b else b_minus, xk)
        except Exception as exc:
            if raises_for_non_finite(exc):
                raise NonFinite(tk, np.array(xk, dtype=float), last[0]) from exc
            raise KernelFault(tk, np.array(xk, dtype=float), exc) from exc
        if not isfinite(Y).all():
            # A non-finite output (even one no state depends on) stops the run too.
            raise NonFinite(tk, np.array(xk, dtype=float), last[0])
        traj.t.append(tk)
        traj.X.append(np.array(xk, dtype=float))
        traj.Y.append(Y.copy() if keep is None else Y[keep])
    return log


def narrowed(solver_class: type, fun: Callable, solver: object, exc: NonFinite, b: float,
             max_step: float, opts: dict) -> object:
    """After a trial stage of ``solver`` met NaN/Inf (``exc``) somewhere in (its last
    accepted step, ``exc.t``]: a solver restarted from the last accepted state with steps an
    eighth of that gap. This locates the failure time (and logs every sample before it) in
    a few rounds, or steps around a value met only while overshooting; the caller restores
    normal steps once past ``exc.t``. Re-raises ``exc`` when the gap is negligible."""
    t_ok, gap = float(solver.t), float(exc.t) - float(solver.t)
    if not gap > 1e-9 * max(1.0, abs(t_ok)):
        raise exc
    h = gap / 8.0
    return solver_class(fun, t_ok, solver.y.copy(), b, first_step=h,
                        max_step=min(max_step, h), **opts)


def integrate_adaptive(
    rhs: Callable,
    outputs: Callable,
    x0: np.ndarray,
    times: RunTimes,
    settings: RunSettings,
    keep: np.ndarray | None,
    progress: Progress | None = None,
    traj: Trajectory | None = None,
    rhs_checks_finite: bool = False,
    hit: Callable | None = None,
    jac: dict | None = None,
    continuous: np.ndarray | None = None,
) -> Trajectory:
    """Adaptive integration with scipy's solver ``settings.solver`` (the ones ``solve_ivp``
    uses: ``rtol``, ``atol``, ``max_step`` from ``settings``), piece by piece between the
    breakpoints of ``times``, logging at its log times.

    The solver object is stepped here rather than through ``solve_ivp`` so that the samples
    of every accepted step are already in ``traj`` when a later evaluation fails: the caller
    passes ``traj`` in and keeps everything computed up to the failure.

    With ``rhs_checks_finite``, ``rhs(t, x)`` itself returns ``None`` when ``x`` or ``x'`` is
    not finite (the compiled path checks in its own loop, for a fraction of the cost of two
    numpy reductions per evaluation).

    With ``hit`` (a plan with sample rates) the sample hits are ends of pieces and
    ``hit(t, X, due)`` is applied at each before its sample is logged.

    ``jac``: the implicit solvers' Jacobian options (``jac``, ``jac_sparsity``), passed to
    the solver class as they are.

    ``continuous``: the indices of the continuous states of a hybrid diagram
    (:attr:`~blocksim.plan.layout.Layout.continuous_index`): the solver integrates those
    only and measures its error over them (:mod:`blocksim.run.partial`); ``None``: all.
    """
    from blocksim.run.partial import continuous_part

    part = continuous_part(continuous)
    pieces, t_log = times.pieces, times.t_log
    hit_at = ({float(th): r for r, th in enumerate(times.hits)} if hit is not None else {})
    method, rtol, atol, max_step = settings.solver, settings.rtol, settings.atol, settings.max_step
    traj = traj if traj is not None else Trajectory()
    X = x0.copy()
    last = [pieces[0][0], x0.copy()]
    import scipy.integrate  # here, not at import: loading a diagram need not load scipy

    solver_class = getattr(scipy.integrate, method)
    jac = bound_jacobian(jac, outputs, rhs_checks_finite)
    floor, max_rhs = settings.step_floor(), settings.max_rhs
    below = 0  # accepted steps in a row below the floor (BELOW_FLOOR_STEPS)
    last_report = _time.perf_counter()
    for j, (a, b) in enumerate(pieces):
        final = j == len(pieces) - 1
        if a in hit_at:
            apply_hit(hit, a, X, times.due[hit_at[a]])
        # a hit at the end: its sample is logged after the loop, once the hit is applied
        final_log = final and b not in hit_at

        fun = part.wrap(checked_rhs(rhs, b, last, rhs_checks_finite), X)
        log = sample_logger(outputs, keep, traj, last, b if not final else math.inf)

        mask = (t_log >= a) & ((t_log <= b) if final_log else (t_log < b))
        te = t_log[mask]
        k = 0
        while k < len(te) and te[k] <= a:
            log(float(te[k]), X)
            k += 1
        next_log = float(te[k]) if k < len(te) else math.inf
        opts = {"rtol": rtol, "atol": atol, **part.jac(jac, X)}
        solver = solver_class(fun, a, part.part(X), b, max_step=max_step, **opts)
        nfev_done = 0
        t_resume = -math.inf  # where a narrowed-down restart gets its normal step size back
        try:
            while solver.status == "running":
                try:
                    message = solver.step()
                except NonFinite as e:
                    solver, nfev_done = (narrowed(solver_class, fun, solver, e, b, max_step, opts),
                                         nfev_done + int(solver.nfev))  # (once if it raises)
                    t_resume = float(e.t)
                    continue
                except ValueError as e:  # scipy's own checks: lu_factor of a non-finite matrix
                    raise solver_raised(method, float(solver.t), e,
                                        part.full(solver.y, X).copy()) from e
                if solver.status == "failed":
                    raise SolverFailure(f"{method} failed at t = {solver.t:.6g} s: {message}",
                                        float(solver.t), part.full(solver.y, X).copy())
                traj.n_steps += 1
                if progress is not None:
                    now = _time.perf_counter()
                    if now - last_report > 0.25:
                        progress(float(solver.t))
                        last_report = now
                t_new = float(solver.t)
                y_new = part.full(solver.y, X)
                last[0], last[1] = t_new, y_new.copy()
                if t_new >= next_log:
                    k_end = int(np.searchsorted(te, t_new, side="right"))
                    dense = solver.dense_output()
                    for tk in te[k:k_end]:
                        tk = float(tk)
                        log(tk, y_new if tk == t_new else part.full(np.asarray(dense(tk)), X))
                    k = k_end
                    next_log = float(te[k]) if k < len(te) else math.inf
                # budget_failure's two tests, made here without a call per step
                spent = traj.n_rhs + nfev_done + int(solver.nfev)
                h = float(solver.step_size or 0.0)
                below = below + 1 if 0.0 < h < floor and solver.status == "running" else 0
                if spent > max_rhs or below > BELOW_FLOOR_STEPS:
                    stop = budget_failure(method, settings, spent, t_new, h, below, y_new)
                    if stop is not None:
                        raise stop
                if t_new > t_resume > -math.inf and solver.status == "running":
                    # Past the trouble without meeting it again: normal step sizes again.
                    nfev_done += int(solver.nfev)
                    solver = solver_class(fun, t_new, solver.y.copy(), b, max_step=max_step,
                                          **opts)
                    t_resume = -math.inf
        finally:
            traj.n_rhs += nfev_done + int(solver.nfev)
        X = part.full(solver.y, X).copy()
        last[0], last[1] = b, X.copy()
        if progress is not None:
            progress(b)
    end_hit(hit, hit_at, times, X, log)
    return traj

