"""The Python driver of the compiled Radau loop (:mod:`blocksim.backends.numba.radau`).

:func:`integrate_radau` runs a compiled run piece by piece exactly as
:func:`blocksim.run.solvers.integrate_adaptive` drives ``scipy.integrate.Radau``: the same
pieces and hits, log times, the same narrowing restart after a non-finite evaluation (steps
of an eighth of the gap from the last accepted step, normal steps once past it), the same
failures (:class:`NonFinite`, :class:`KernelFault`, :class:`SolverFailure` with scipy's
message, the evaluation budget and the below-floor rule of
:func:`blocksim.run.solvers.budget_failure`) and the same ``n_rhs`` / ``n_steps``.

The Jacobian is computed here, when the loop asks for it (rarely: Van der Pol at mu = 1000
needs 656 against 37,504 evaluations): the diagram's (``solver_jacobian``'s function, bound
to the run's compiled outputs by ``blocksim.run.solvers.bound_jacobian``, restricted to the
continuous states of a hybrid diagram as scipy's path does) or, when the diagram has none,
scipy's own differences (``num_jac``, through a ``scipy.integrate.Radau`` on the same
right-hand side: the same arguments and step-factor state). The loop then resumes where it
stopped.
"""

from __future__ import annotations

import math
import time as _time
from typing import Any

import numpy as np

import blocksim.run.solvers as solvers
from blocksim.backends.numba import radau as R
from blocksim.backends.numba.rk45 import TOO_SMALL_STEP
from blocksim.run.partial import continuous_part
from blocksim.run.solvers import (
    KernelFault,
    NonFinite,
    Progress,
    SolverFailure,
    Trajectory,
    apply_hit,
    budget_failure,
    checked_rhs,
    end_hit,
    sample_logger,
)


class _Jacobian:
    """scipy's Radau ``self.jac`` for one solver instance (a piece, or a restart inside it):
    the diagram's function, a constant matrix, or scipy's dense differences. Those come from
    a ``scipy.integrate.Radau`` made at the instance's start on the same ``fun`` (its
    constructor's ``J`` is scipy's first Jacobian; its ``jac`` calls ``num_jac`` with the
    arguments and the step-factor state scipy's Radau keeps), so they are scipy's own."""

    def __init__(self, opts: dict[str, Any], fun: Any, b: float, rtol: float, atol: float,
                 n: int):
        self.fn = opts.get("jac")
        self.fun, self.b, self.rtol, self.atol, self.n = fun, b, rtol, atol, n
        self.solver: Any = None

    @property
    def constant(self) -> bool:
        """Whether the Jacobian is a constant matrix (scipy then never re-evaluates it)."""
        return self.fn is not None and not callable(self.fn)

    def at(self, t: float, y: np.ndarray, f: np.ndarray, out: np.ndarray) -> None:
        """``out = J(t, y)`` (``f = f(t, y)``, for the differences)."""
        if self.fn is None:
            if self.solver is None:  # the first, at the instance's start
                import scipy.integrate

                self.solver = scipy.integrate.Radau(self.fun, t, y, self.b, rtol=self.rtol,
                                                    atol=self.atol, first_step=self.b - t)
                J = self.solver.J
            else:
                J = self.solver.jac(t, y, f)
        elif callable(self.fn):
            J = np.asarray(self.fn(t, y), dtype=float)
        else:
            J = np.asarray(self.fn, dtype=float)
        if J.shape != (self.n, self.n):
            raise ValueError(f"`jac` is expected to have shape {(self.n, self.n)}, but "
                             f"actually has {J.shape}.")
        if not np.isfinite(J).all():  # what lu_factor says of it
            raise ValueError("array must not contain infs or NaNs")
        out[:, :] = J


def _restart(opts: dict[str, Any], fun: Any, b: float, rtol: float, atol: float,
             S: np.ndarray, I: np.ndarray, V: np.ndarray, J: np.ndarray,  # noqa: E741
             step_cap: float, resume_at: float) -> _Jacobian:
    """A new solver instance (scipy's constructor): its Jacobian, ``max_step`` and the time
    past which normal steps resume."""
    jacobian = _Jacobian(opts, fun, b, rtol, atol, V.shape[1])
    I[R.I_HASJAC] = 0 if jacobian.constant else 1
    if jacobian.constant:
        jacobian.at(float(S[R.S_T]), V[R.V_Y].copy(), V[R.V_F].copy(), J)
    S[R.S_MAXSTEP], S[R.S_TRES] = step_cap, resume_at
    return jacobian


def integrate_radau(
    run: Any,
    x0: np.ndarray,
    times: Any,
    settings: Any,
    keep: np.ndarray | None,
    jac: dict[str, Any] | None,
    progress: Progress | None = None,
    traj: Trajectory | None = None,
) -> Trajectory:
    """:func:`blocksim.run.solvers.integrate_adaptive` with ``solver="Radau"`` on the compiled
    loop. ``run``: a :class:`~blocksim.backends.numba.run.FastRun`; ``times``, ``settings``:
    the run's :class:`~blocksim.run.settings.RunTimes` and
    :class:`~blocksim.run.settings.RunSettings`; ``jac``: the Jacobian options
    (``solver_jacobian``'s, dense: :func:`blocksim.backends.numba.radau.applies`)."""
    pieces, t_log = times.pieces, times.t_log
    rtol, atol, max_step = float(settings.rtol), float(settings.atol), float(settings.max_step)
    traj = traj if traj is not None else Trajectory()
    loop = run.plan.prepare_radau()
    nf = run.n_states
    cidx = run.plan.plan.layout.continuous_index
    part = continuous_part(cidx)
    CI = (np.arange(nf, dtype=np.int64) if cidx is None
          else np.ascontiguousarray(cidx, dtype=np.int64))
    n = CI.size
    V = np.zeros((R.N_V, n))
    M = np.zeros((R.N_M, 3, n))
    Q = np.zeros((2, n, 3))
    PM, PV, R3 = np.zeros((3, 3)), np.zeros(3), np.zeros(3 * n)
    XB = np.zeros((3, nf))
    J, LR = np.zeros((n, n)), np.zeros((n, n))
    LC, BC, FC = (np.zeros((n, n), dtype=np.complex128), np.zeros(n, dtype=np.complex128),
                  np.zeros((3, n), dtype=np.complex128))
    PIV = np.zeros((2, n), dtype=np.int32)
    IW = np.zeros(8, dtype=np.int32)
    CH = np.array([ord("N")], dtype=np.uint8)
    kidx = (np.arange(run.n_outputs, dtype=np.int64) if keep is None
            else np.ascontiguousarray(keep, dtype=np.int64))
    S = np.zeros(R.N_S)
    I = np.zeros(R.N_I, dtype=np.int64)  # noqa: E741 (the loop's name for it)
    I[R.I_FMA] = 1 if R.numpy_fuses_complex_products() else 0
    S[R.S_RTOL], S[R.S_ATOL] = rtol, atol
    S[R.S_SQN], S[R.S_SQ3N] = n ** 0.5, (3 * n) ** 0.5  # scipy's norm divisors
    S[R.S_NTOL] = max(10 * float(np.finfo(float).eps) / rtol, min(0.03, rtol ** 0.5))
    S[R.S_FLOOR] = settings.step_floor()
    jac_opts = solvers.bound_jacobian(jac, run.outputs, True)
    X = np.array(x0, dtype=np.float64)
    last = [pieces[0][0], X.copy()]
    last_report = _time.perf_counter()
    hit = run.hit
    hit_at = ({float(th): r for r, th in enumerate(times.hits)} if hit is not None else {})

    def full(y: np.ndarray) -> np.ndarray:
        out = XB[0].copy()
        out[CI] = y
        return out

    for j, (a, b) in enumerate(pieces):
        final = j == len(pieces) - 1
        if a in hit_at:  # a sample hit: applied before the piece (and its sample at a)
            apply_hit(hit, a, X, times.due[hit_at[a]])
        final_log = final and b not in hit_at
        mask = (t_log >= a) & ((t_log <= b) if final_log else (t_log < b))
        te = np.ascontiguousarray(t_log[mask], dtype=np.float64)
        TLOG, XLOG, YLOG = np.empty(te.size), np.empty((te.size, nf)), np.empty((te.size,
                                                                                  kidx.size))
        XB[0] = X
        V[R.V_Y] = X[CI]
        last[0], last[1] = a, X.copy()
        fun = part.wrap(checked_rhs(run.rhs_checked, b, last, True), X)
        opts = part.jac(jac_opts, X)
        S[R.S_T], S[R.S_B], S[R.S_BM] = a, b, math.nextafter(b, -math.inf)
        S[R.S_MAXSTEP], S[R.S_TRES] = max_step, -math.inf
        I[R.I_LOGGED] = I[R.I_NEXT] = 0
        nfev0, steps0 = int(I[R.I_NFEV]), int(I[R.I_NSTEPS])
        I[R.I_BUDGET] = min(int(settings.max_rhs) - traj.n_rhs + nfev0, 2 ** 62)
        start, first = 1, 0.0
        flushed = 0
        jacobian = _restart(opts, fun, b, rtol, atol, S, I, V, J, max_step, -math.inf)
        try:
            while True:
                try:
                    status = int(loop(te, final, start, first, R.RADAU_CHUNK_STEPS, S, I, V, M,
                                      Q, PM, PV, R3, XB, CI, J, LR, LC, BC, FC, PIV, IW, CH,
                                      kidx, TLOG, XLOG, YLOG, run.P, run.W))
                except Exception as exc:  # a block function raised: at that evaluation
                    # at the state of that evaluation: XF, or YD for a logged sample
                    raise KernelFault(float(S[R.S_TF]), XB[int(I[R.I_BUF])].copy(),
                                      exc) from exc
                finally:
                    logged = int(I[R.I_LOGGED])
                    if logged > flushed:
                        traj.t.extend(TLOG[flushed:logged].tolist())
                        traj.X.extend(XLOG[flushed:logged].copy())
                        traj.Y.extend(YLOG[flushed:logged].copy())
                        flushed = logged
                start, first = 0, 0.0
                t_ok = float(S[R.S_T])
                if status == R.ST_NEED_JAC:
                    last[0], last[1] = t_ok, full(V[R.V_Y])
                    post = I[R.I_RESUME] == R.RES_POST
                    t_j = float(S[R.S_TNEW]) if post else t_ok
                    y_j = V[R.V_YN] if post else V[R.V_Y]
                    f_j = V[R.V_FNEW] if post else V[R.V_F]
                    try:
                        jacobian.at(t_j, y_j.copy(), f_j.copy(), J)
                    except NonFinite as err:  # scipy's differences met NaN/Inf
                        if I[R.I_PHASE] == 0:
                            raise
                        status, t_bad = R.ST_NONFINITE, float(err.t)
                        nonfinite = err
                    except ValueError as err:  # a non-finite J: what scipy's lu_factor says
                        raise solvers.solver_raised("Radau", t_ok, err,
                                                    full(V[R.V_Y])) from err
                    else:
                        continue
                else:
                    t_bad = float(S[R.S_TF])
                    nonfinite = None
                if status == R.ST_RUNNING:
                    if progress is not None:
                        now = _time.perf_counter()
                        if now - last_report > 0.25:
                            progress(t_ok)
                            last_report = now
                    continue
                if status == R.ST_DONE:
                    break
                if status == R.ST_NONFINITE:
                    err = nonfinite or NonFinite(t_bad, full(V[R.V_Y]), t_ok, XB[0].copy())
                    gap = t_bad - t_ok
                    if I[R.I_PHASE] == 0 or not gap > 1e-9 * max(1.0, abs(t_ok)):
                        raise err  # at a (re)start scipy's constructor raises it, too
                    # integrate_adaptive's narrowing: from the last accepted step, steps of
                    # an eighth of the gap, until past the trouble
                    h = gap / 8.0
                    jacobian = _restart(opts, fun, b, rtol, atol, S, I, V, J, min(max_step, h),
                                        t_bad)
                    start, first = 2, h
                elif status == R.ST_PAST_TROUBLE:
                    jacobian = _restart(opts, fun, b, rtol, atol, S, I, V, J, max_step,
                                        -math.inf)
                    start = 2
                elif status == R.ST_LOG_NONFINITE:
                    raise NonFinite(float(S[R.S_TF]), XB[2].copy(), t_ok)
                elif status in (R.ST_BELOW_FLOOR, R.ST_BUDGET):
                    stop = budget_failure("Radau", settings,
                                          traj.n_rhs + int(I[R.I_NFEV]) - nfev0, t_ok,
                                          float(S[R.S_T] - S[R.S_TOLD]), int(I[R.I_BELOW]),
                                          full(V[R.V_Y]))
                    if stop is None:  # pragma: no cover - the loop tested the same bounds
                        raise RuntimeError("compiled Radau stopped within its bounds")
                    raise stop
                elif status == R.ST_TOO_SMALL:
                    raise SolverFailure(f"Radau failed at t = {t_ok:.6g} s: {TOO_SMALL_STEP}",
                                        t_ok, full(V[R.V_Y]))
                else:  # pragma: no cover - the loop returns only the statuses above
                    raise RuntimeError(f"compiled Radau returned status {status}")
        finally:
            traj.n_rhs += int(I[R.I_NFEV]) - nfev0
            traj.n_steps += int(I[R.I_NSTEPS]) - steps0
        X = full(V[R.V_Y])
        if progress is not None:
            progress(b)
    # a hit at the end: applied, then its sample logged as the plain path logs it
    end_hit(hit, hit_at, times, X, sample_logger(run.outputs, keep, traj, [times.t1, X]))
    return traj


__all__ = ["integrate_radau"]
