"""scipy's RK45 (Dormand–Prince 5(4)) compiled once per machine, and its Python driver.

The AHV main job takes ~27 000 RK45 steps per 300 s run; through ``scipy.integrate.RK45`` each
step costs ~80 µs of Python (array temporaries, method calls, the dense-output object) around
six compiled right-hand-side calls of 1-5 µs. :func:`rk45_source` is that solver written for
numba, part of the shared loop module (:mod:`blocksim.backends.numba.loops`: it calls a
diagram's ``rhs`` and ``outputs`` by address),
and :func:`integrate_rk45` drives it piece by piece exactly as
:func:`blocksim.run.solvers.integrate_adaptive` drives scipy's solver:

* the same tableau (copied from ``scipy.integrate.RK45`` when the source is generated), error
  norm ``rms(err / (atol + max(|y|, |y_new|) rtol))``, step-size controller (safety 0.9,
  factors 0.2 .. 10, exponent -1/5, no growth right after a rejection, the minimum step
  ``10 ulp(t)``), ``select_initial_step``, FSAL, ``max_step`` and clipping at the piece's end;
* the same dense output (the quartic interpolant ``h Q p(x) + y_old``, ``Q = K^T P``) for the
  log times, and the same time clamp below a breakpoint for every evaluation;
* the same failures: a non-finite stage restarts from the last accepted step with steps of an
  eighth of the gap (then normal steps once past it), or raises :class:`NonFinite`; a kernel
  that raises becomes :class:`KernelFault` at the evaluation's time and state; a step below
  the minimum is :class:`SolverFailure` with scipy's message; a non-finite logged output is
  :class:`NonFinite`. ``simulate`` diagnoses them as on the plain path.

The products (stages, error estimate, RMS norm, interpolant) are the same BLAS calls numpy
makes for scipy, on arrays of the same shapes, so with numpy and scipy on the same OpenBLAS
kernels (as the wheels are) the numbers are scipy's bit for bit: the same steps, the same
evaluation count, the same samples. The loop runs in chunks of
:data:`RK45_CHUNK_STEPS` accepted steps, so Python reports progress and sees Ctrl-C.
"""

from __future__ import annotations

import math
import time as _time
from typing import Any

import numpy as np

from blocksim.run.solvers import (
    BELOW_FLOOR_STEPS,
    KernelFault,
    NonFinite,
    Progress,
    SolverFailure,
    Trajectory,
    apply_hit,
    budget_failure,
    end_hit,
    sample_logger,
)

#: Accepted steps per call of the compiled loop (~15 ms for the AHV loop): between calls,
#: Python hands the samples to the trajectory, reports progress and sees Ctrl-C.
RK45_CHUNK_STEPS = 1000

#: scipy's message for a step below the minimum (``OdeSolver.TOO_SMALL_STEP``).
TOO_SMALL_STEP = "Required step size is less than spacing between numbers."

SIG_RK45 = ("int64(float64[::1], boolean, int64, float64, int64, float64[::1], int64[::1], "
            "float64[::1], float64[::1], float64[::1], float64[::1], float64[::1], "
            "float64[:, ::1], float64[:, ::1], float64[:, ::1], int64[::1], float64[::1], "
            "float64[:, ::1], float64[:, ::1], float64[::1], float64[::1])")

# Slots of the float state array S and the integer state array I shared with the loop.
S_T, S_H, S_B, S_BM, S_MAXSTEP, S_RTOL, S_ATOL, S_TF, S_TRES, S_TOLD, S_SQN, S_FLOOR = range(12)
I_NFEV, I_NSTEPS, I_LOGGED, I_NEXT, I_BUF, I_PHASE, I_BELOW = range(7)
# Which buffer holds the state of the evaluation in progress (for KernelFault / NonFinite).
BUF_XS, BUF_YN, BUF_Y, BUF_YD = range(4)
# What the loop returns.
(ST_RUNNING, ST_DONE, ST_NONFINITE, ST_LOG_NONFINITE, ST_TOO_SMALL, ST_PAST_TROUBLE,
 ST_BELOW_FLOOR) = range(7)

# The helpers are inlined into rk45 (numba IR). FN holds the addresses of the diagram's rhs
# and outputs (blocksim.backends.numba.loops), NY its number of outputs.
_TEMPLATE = '''

# -- RK45: scipy.integrate.RK45 compiled (blocksim.backends.numba.rk45) ----------------------
{TABLEAU}

@njit(cache=True, inline="always")
def _dot_kt(K, s, a, out):
    """out = K[:s].T @ a, as numpy computes it: BLAS dgemv on the (n, s) view, or a dot
    product when n == 1 (numpy takes a one-row matrix for a vector)."""
    if K.shape[1] == 1:
        out[0] = np.dot(K.reshape(K.shape[0])[:s], a)
    else:
        np.dot(K[:s].T, a, out)


@njit(cache=True, inline="always")
def _dot_qp(Q, p, out):
    """out = Q @ p (the dense output), as numpy computes it (see _dot_kt)."""
    if Q.shape[0] == 1:
        out[0] = np.dot(Q.reshape(Q.shape[1]), p)
    else:
        np.dot(Q, p, out)


@njit(cache=True, inline="always")
def _rk45_fun(FN, t, x, out, S, I, buf, P, W):
    """One evaluation as integrate_adaptive's fun: counted (before the call, as scipy counts),
    time clamped below the piece's end, then x and out checked finite."""
    S[{S_TF}] = t
    I[{I_BUF}] = buf
    I[{I_NFEV}] += 1
    call_evaluate(FN[0], t if t < S[{S_B}] else S[{S_BM}], x, out, P, W, 0)
    for m in range(x.shape[0]):
        if not (math.isfinite(x[m]) and math.isfinite(out[m])):
            return False
    return True


@njit(cache=True, inline="always")
def _rk45_log(FN, NY, tk, x, final, S, I, keep, TLOG, XLOG, YLOG, YD, P, W):
    """Log sample tk of state x (copied to YD first, so a fault names this state)."""
    n = YD.shape[0]
    for m in range(n):
        YD[m] = x[m]
    S[{S_TF}] = tk
    I[{I_BUF}] = {BUF_YD}
    call_evaluate(FN[1], tk if (tk < S[{S_B}] or final) else S[{S_BM}], YD, YD, P, W, 1)
    for m in range(NY):
        if not math.isfinite(W[m]):
            return False
    j = I[{I_LOGGED}]
    TLOG[j] = tk
    for m in range(n):
        XLOG[j, m] = YD[m]
    for m in range(keep.shape[0]):
        YLOG[j, m] = W[keep[m]]
    I[{I_LOGGED}] = j + 1
    return True


@njit(cache=True, nogil=True)
def rk45(FN, NY, te, final, start, first_step, max_steps, S, I, Y, F, YN, XS, YD, K, Q, T, keep,
         TLOG, XLOG, YLOG, P, W):
    """Up to max_steps accepted RK45 steps of one piece; scipy.integrate.RK45's arithmetic.

    start: 0 go on, 1 a new piece (log the samples at its start, then initialise), 2 a
    restart (initialise only). Initialising evaluates F = f(t, Y) and the first step
    (first_step if positive, else scipy's select_initial_step). Returns a ST_* status.

    The products go through BLAS on views shaped as scipy's, as numpy's do: a plain loop
    sums in another order (and without FMA), and adaptive trajectories amplify round-off
    (a 1-ulp change of rtol moves scipy's own AHV result by 1e-9 of the signals' scale,
    and its noise-level observer states by percent), so only the same sums give the
    same numbers.
    """
    n = Y.shape[0]
    DY = T[0, :n]
    R = T[1, :n]
    PV = T[2, :4]
    CM = T[3, :n]  # 1 for a continuous state, 0 for a discrete or held one
    nte = te.shape[0]
    rtol = S[{S_RTOL}]
    atol = S[{S_ATOL}]
    t_bound = S[{S_B}]
    sqn = S[{S_SQN}]
    if start:
        I[{I_PHASE}] = 0
        if start == 1:
            k = I[{I_NEXT}]
            while k < nte and te[k] <= S[{S_T}]:
                if not _rk45_log(FN, NY, te[k], Y, final, S, I, keep, TLOG, XLOG, YLOG, YD, P, W):
                    return {ST_LOG_NONFINITE}
                k += 1
                I[{I_NEXT}] = k
        t0 = S[{S_T}]
        if not _rk45_fun(FN, t0, Y, F, S, I, {BUF_Y}, P, W):
            return {ST_NONFINITE}
        if first_step > 0.0:
            S[{S_H}] = first_step
        else:
            # scipy.integrate._ivp.common.select_initial_step, direction +1, order 4
            interval = abs(t_bound - t0)
            for m in range(n):
                R[m] = Y[m] / (atol + abs(Y[m]) * rtol) * CM[m]
            d0 = math.sqrt(np.dot(R, R)) / sqn
            for m in range(n):
                R[m] = F[m] / (atol + abs(Y[m]) * rtol)
            d1 = math.sqrt(np.dot(R, R)) / sqn
            if d0 < 1e-5 or d1 < 1e-5:
                h0 = 1e-6
            else:
                h0 = 0.01 * d0 / d1
            if interval < h0:
                h0 = interval
            for m in range(n):
                XS[m] = Y[m] + h0 * F[m]
            f1 = K[1]
            if not _rk45_fun(FN, t0 + h0, XS, f1, S, I, {BUF_XS}, P, W):
                return {ST_NONFINITE}
            for m in range(n):
                R[m] = (f1[m] - F[m]) / (atol + abs(Y[m]) * rtol)
            d2 = math.sqrt(np.dot(R, R)) / sqn / h0
            if d1 <= 1e-15 and d2 <= 1e-15:
                h1 = h0 * 1e-3
                if not h1 > 1e-6:
                    h1 = 1e-6
            else:
                h1 = (0.01 / (d2 if d2 > d1 else d1)) ** 0.2
            h = 100 * h0
            if h1 < h:
                h = h1
            if interval < h:
                h = interval
            if S[{S_MAXSTEP}] < h:
                h = S[{S_MAXSTEP}]
            S[{S_H}] = h
    I[{I_PHASE}] = 1
    max_step = S[{S_MAXSTEP}]
    for _ in range(max_steps):
        t = S[{S_T}]
        min_step = 10 * abs(np.nextafter(t, np.inf) - t)
        h_abs = S[{S_H}]
        if h_abs > max_step:
            h_abs = max_step
        elif h_abs < min_step:
            h_abs = min_step
        rejected = False
        while True:
            if h_abs < min_step:
                return {ST_TOO_SMALL}
            t_new = t + h_abs
            if t_new - t_bound > 0:
                t_new = t_bound
            h = t_new - t
            h_abs = abs(h)
            for m in range(n):
                K[0, m] = F[m]
            for s in range(1, 6):
                _dot_kt(K, s, _RK45_A[s, :s], DY)
                for m in range(n):
                    XS[m] = Y[m] + DY[m] * h
                if not _rk45_fun(FN, t + _RK45_C[s] * h, XS, K[s], S, I, {BUF_XS}, P, W):
                    return {ST_NONFINITE}
            _dot_kt(K, 6, _RK45_B, DY)
            for m in range(n):
                YN[m] = Y[m] + h * DY[m]
            if not _rk45_fun(FN, t + h, YN, K[6], S, I, {BUF_YN}, P, W):
                return {ST_NONFINITE}
            _dot_kt(K, 7, _RK45_E, DY)
            for m in range(n):
                ym = abs(Y[m])
                yn = abs(YN[m])
                R[m] = (DY[m] * h) / (atol + (ym if ym > yn else yn) * rtol)
            error_norm = math.sqrt(np.dot(R, R)) / sqn
            if error_norm < 1:
                if error_norm == 0:
                    factor = 10.0
                else:
                    factor = 0.9 * error_norm ** -0.2
                    if not factor < 10.0:
                        factor = 10.0
                if rejected and not factor < 1.0:
                    factor = 1.0
                h_abs *= factor
                break
            factor = 0.9 * error_norm ** -0.2
            if not factor > 0.2:
                factor = 0.2
            h_abs *= factor
            rejected = True
        # accepted: t_old, t, h; the samples in (t, t_new] from the dense output
        S[{S_TOLD}] = t
        S[{S_T}] = t_new
        S[{S_H}] = h_abs
        I[{I_NSTEPS}] += 1
        k = I[{I_NEXT}]
        if k < nte and te[k] <= t_new:
            np.dot(K.T, _RK45_P, Q)
            while k < nte and te[k] <= t_new:
                tk = te[k]
                if tk == t_new:
                    ok = _rk45_log(FN, NY, tk, YN, final, S, I, keep, TLOG, XLOG, YLOG, YD, P, W)
                else:
                    x = (tk - t) / h
                    PV[0] = x
                    PV[1] = PV[0] * x
                    PV[2] = PV[1] * x
                    PV[3] = PV[2] * x
                    _dot_qp(Q, PV, DY)
                    for m in range(n):
                        XS[m] = h * DY[m] + Y[m]
                    ok = _rk45_log(FN, NY, tk, XS, final, S, I, keep, TLOG, XLOG, YLOG, YD, P, W)
                if not ok:
                    return {ST_LOG_NONFINITE}
                k += 1
                I[{I_NEXT}] = k
        for m in range(n):
            Y[m] = YN[m]
            F[m] = K[6, m]
        # steps in a row inside the piece below the run's time resolution: integrate_adaptive
        # stops after as many (blocksim.run.solvers.BELOW_FLOOR_STEPS)
        if t_new - t_bound < 0 and h < S[{S_FLOOR}]:
            I[{I_BELOW}] += 1
            if I[{I_BELOW}] > {BELOW_FLOOR_STEPS}:
                return {ST_BELOW_FLOOR}
        else:
            I[{I_BELOW}] = 0
        if t_new - t_bound >= 0:
            return {ST_DONE}
        if S[{S_TRES}] > -math.inf and t_new > S[{S_TRES}]:
            return {ST_PAST_TROUBLE}
    return {ST_RUNNING}
'''


#: scipy's RK45 (Dormand-Prince 5(4)) tableau, ``scipy.integrate.RK45``'s C, A, B, E and P as
#: Python floats (each repr round-trips): written out so that loading a compiled plan does not
#: import scipy.integrate; tests/fast/test_rk45.py checks them against scipy's arrays.
RK45_TABLEAU: dict[str, list] = {
    "C": [0.0, 0.2, 0.3, 0.8, 0.8888888888888888, 1.0],
    "A": [[0.0, 0.0, 0.0, 0.0, 0.0], [0.2, 0.0, 0.0, 0.0, 0.0], [0.075, 0.225, 0.0, 0.0, 0.0],
          [0.9777777777777777, -3.7333333333333334, 3.5555555555555554, 0.0, 0.0],
          [2.9525986892242035, -11.595793324188385, 9.822892851699436, -0.2908093278463649,
           0.0],
          [2.8462752525252526, -10.757575757575758, 8.906422717743473, 0.2784090909090909,
           -0.2735313036020583]],
    "B": [0.09114583333333333, 0.0, 0.44923629829290207, 0.6510416666666666,
          -0.322376179245283, 0.13095238095238096],
    "E": [-0.0012326388888888888, 0.0, 0.0042527702905061394, -0.03697916666666667,
          0.05086379716981132, -0.0419047619047619, 0.025],
    "P": [[1.0, -2.8535800653862835, 3.0717434641059005, -1.1270175653862835],
          [0.0, 0.0, 0.0, 0.0],
          [0.0, 4.023133379230305, -6.249321565289, 2.675424484351598],
          [0.0, -3.7324019615885042, 10.068970589843675, -5.685526961588504],
          [0.0, 2.5548038301849423, -6.399112377351017, 3.5219323679207912],
          [0.0, -1.3744241142186024, 3.272657752246729, -1.7672812570757455],
          [0.0, 1.3824689317781436, -3.764937863556287, 2.382468931778144]],
}


def _tableau() -> str:
    """The RK45 coefficients as module constants (the same text the generated source has
    always had, so compiled plans cached before stay valid)."""
    return "\n".join(f"_RK45_{k} = np.array({RK45_TABLEAU[k]!r})" for k in "CABEP")


def rk45_source() -> str:
    """The compiled RK45 loop's source (part of :mod:`blocksim.backends.numba.loops`)."""
    names = {k: str(v) for k, v in globals().items()
             if k.startswith(("S_", "I_", "BUF_", "ST_")) and isinstance(v, int)}
    names["BELOW_FLOOR_STEPS"] = str(BELOW_FLOOR_STEPS)
    src = _TEMPLATE.replace("{TABLEAU}", _tableau())
    for k, v in names.items():
        src = src.replace("{" + k + "}", v)
    return src


def applies(n_states: int, rtol: float, atol: float, max_step: float) -> bool:
    """Whether the compiled loop reproduces scipy here. Outside it (no states, scipy's warning
    and clamp of a tiny ``rtol``, its errors for a bad ``max_step`` or ``atol``), the caller
    keeps scipy's solver on the compiled right-hand side."""
    eps = float(np.finfo(float).eps)
    return (n_states > 0 and np.isscalar(rtol) and np.isscalar(atol)
            and float(rtol) >= 100 * eps and float(atol) >= 0.0 and float(max_step) > 0.0)


def integrate_rk45(
    run: Any,
    x0: np.ndarray,
    times: Any,
    settings: Any,
    keep: np.ndarray | None,
    progress: Progress | None = None,
    traj: Trajectory | None = None,
) -> Trajectory:
    """:func:`blocksim.run.solvers.integrate_adaptive` with ``solver="RK45"`` on the compiled loop.

    Same pieces, log times, counts and exceptions; ``run`` is a
    :class:`~blocksim.backends.numba.run.FastRun` (a compiled plan bound to a run's parameters),
    ``times`` and ``settings`` the run's :class:`~blocksim.run.settings.RunTimes` and
    :class:`~blocksim.run.settings.RunSettings`.
    """
    pieces, t_log = times.pieces, times.t_log
    rtol, atol, max_step = settings.rtol, settings.atol, settings.max_step
    traj = traj if traj is not None else Trajectory()
    loop = run.plan.prepare_rk45()
    n = run.n_states
    Y = np.array(x0, dtype=np.float64)
    F, YN, XS, YD = (np.empty(n) for _ in range(4))
    K = np.empty((7, n))
    Q = np.empty((n, 4))
    T = np.empty((4, max(n, 4)))
    # The error norm counts the continuous states only (blocksim.run.partial): the others
    # have zero derivative, so they add nothing to it but their count to its divisor and
    # their values to the initial step's d0; CM masks d0, the divisor is sqrt(n_continuous).
    cidx = run.plan.plan.layout.continuous_index
    T[3, :n] = 1.0
    if cidx is not None:
        T[3, :n] = 0.0
        T[3, cidx] = 1.0
    n_norm = n if cidx is None else len(cidx)
    kidx = (np.arange(run.n_outputs, dtype=np.int64) if keep is None
            else np.ascontiguousarray(keep, dtype=np.int64))
    buffers = (XS, YN, Y, YD)
    S = np.zeros(12)
    S[S_FLOOR] = settings.step_floor()
    I = np.zeros(7, dtype=np.int64)  # noqa: E741 (the loop's name for it)
    S[S_RTOL], S[S_ATOL], S[S_SQN] = rtol, atol, n_norm ** 0.5  # scipy's norm divisor
    max_step = float(max_step)
    last_report = _time.perf_counter()
    hit = run.hit
    hit_at = ({float(th): r for r, th in enumerate(times.hits)} if hit is not None else {})
    for j, (a, b) in enumerate(pieces):
        final = j == len(pieces) - 1
        if a in hit_at:  # a sample hit: applied before the piece (and its sample at a)
            apply_hit(hit, a, Y, times.due[hit_at[a]])
        final_log = final and b not in hit_at
        mask = (t_log >= a) & ((t_log <= b) if final_log else (t_log < b))
        te = np.ascontiguousarray(t_log[mask], dtype=np.float64)
        TLOG = np.empty(te.size)
        XLOG = np.empty((te.size, n))
        YLOG = np.empty((te.size, kidx.size))
        S[S_T], S[S_B], S[S_BM] = a, b, math.nextafter(b, -math.inf)
        S[S_MAXSTEP], S[S_TRES] = max_step, -math.inf
        I[I_LOGGED] = I[I_NEXT] = 0
        start, first = 1, 0.0
        flushed = 0
        nfev0, steps0 = int(I[I_NFEV]), int(I[I_NSTEPS])
        try:
            while True:
                try:
                    status = int(loop(te, final, start, first, RK45_CHUNK_STEPS, S, I, Y, F,
                                      YN, XS, YD, K, Q, T, kidx, TLOG, XLOG, YLOG, run.P,
                                      run.W))
                except Exception as exc:  # a block function raised: at that evaluation
                    raise KernelFault(float(S[S_TF]), buffers[int(I[I_BUF])].copy(),
                                      exc) from exc
                finally:
                    logged = int(I[I_LOGGED])
                    if logged > flushed:
                        traj.t.extend(TLOG[flushed:logged].tolist())
                        traj.X.extend(XLOG[flushed:logged].copy())
                        traj.Y.extend(YLOG[flushed:logged].copy())
                        flushed = logged
                start, first = 0, 0.0
                if status in (ST_RUNNING, ST_DONE):  # the evaluation budget, per chunk
                    stop = budget_failure("RK45", settings, traj.n_rhs + int(I[I_NFEV]) - nfev0,
                                          float(S[S_T]), float(S[S_T] - S[S_TOLD]),
                                          int(I[I_BELOW]), Y)
                    if stop is not None:
                        raise stop
                if status == ST_RUNNING:
                    if progress is not None:
                        now = _time.perf_counter()
                        if now - last_report > 0.25:
                            progress(float(S[S_T]))
                            last_report = now
                    continue
                if status == ST_DONE:
                    break
                t_ok = float(S[S_T])
                if status == ST_NONFINITE:
                    t_bad = float(S[S_TF])
                    err = NonFinite(t_bad, Y.copy(), t_ok, buffers[int(I[I_BUF])].copy())
                    gap = t_bad - t_ok
                    if I[I_PHASE] == 0 or not gap > 1e-9 * max(1.0, abs(t_ok)):
                        raise err  # at a (re)start scipy's constructor raises it, too
                    # integrate_adaptive's narrowing: from the last accepted step, steps of
                    # an eighth of the gap, until past the trouble
                    h = gap / 8.0
                    S[S_MAXSTEP], S[S_TRES] = min(max_step, h), t_bad
                    start, first = 2, h
                elif status == ST_PAST_TROUBLE:
                    S[S_MAXSTEP], S[S_TRES] = max_step, -math.inf
                    start = 2
                elif status == ST_LOG_NONFINITE:
                    raise NonFinite(float(S[S_TF]), YD.copy(), t_ok)
                elif status == ST_BELOW_FLOOR:
                    stop = budget_failure("RK45", settings, traj.n_rhs + int(I[I_NFEV]) - nfev0,
                                          t_ok, float(S[S_T] - S[S_TOLD]), int(I[I_BELOW]), Y)
                    if stop is None:  # pragma: no cover - the loop tested the same bound
                        raise RuntimeError("compiled RK45 stopped below a floor it was not given")
                    raise stop
                elif status == ST_TOO_SMALL:
                    raise SolverFailure(f"RK45 failed at t = {t_ok:.6g} s: {TOO_SMALL_STEP}",
                                        t_ok, Y.copy())
                else:  # pragma: no cover - the loop returns only the statuses above
                    raise RuntimeError(f"compiled RK45 returned status {status}")
        finally:
            traj.n_rhs += int(I[I_NFEV]) - nfev0
            traj.n_steps += int(I[I_NSTEPS]) - steps0
        if progress is not None:
            progress(b)
    # a hit at the end: applied, then its sample logged as the plain path logs it
    end_hit(hit, hit_at, times, Y, sample_logger(run.outputs, keep, traj, [times.t1, Y]))
    return traj
