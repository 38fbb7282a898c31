"""The compiled Radau loop's step and loop, as source text (:mod:`blocksim.backends.numba.radau`).

``_step`` is ``Radau._step_impl`` (returning to the driver, with its state in the arrays,
where it needs a Jacobian), ``_commit`` the end of an accepted step, ``radau`` the loop over
the steps of a piece with the initialisation (``select_initial_step``), the logged samples
from the dense output, the below-floor rule and the evaluation budget.
"""

STEP = '''
@njit(cache=True, error_model="numpy")
def _step(FN, LA, S, I, V, M, Q, PM, J, LR, LC, BC, FC, PIV, R3, IW, CH, CI, XB, P, W,
          resume):
    """Radau._step_impl. resume: 1 back with the Jacobian asked for inside the step.
    Returns 0 (accepted and committed), STEP_JAC / STEP_JAC_POST (a Jacobian is needed: at
    (t, y, f) inside the step, or at the new point before the step is committed),
    ST_TOO_SMALL or ST_NONFINITE."""
    n = V.shape[1]
    t = S[S_T]
    Y = V[V_Y]
    F = V[V_F]
    YN = V[V_YN]
    SC = V[V_SC]
    ER = V[V_ER]
    ZE = V[V_ZE]
    SC2 = V[V_SC2]
    YS = V[V_TMP]
    Z = M[M_Z]
    Z0 = M[M_Z0]
    rtol = S[S_RTOL]
    atol = S[S_ATOL]
    t_bound = S[S_B]
    min_step = 10 * abs(np.nextafter(t, np.inf) - t)
    if resume:
        h_abs = S[S_LHA]
        rejected = I[I_REJ] == 1
    else:
        h_abs = S[S_H]
        if h_abs > S[S_MAXSTEP]:
            h_abs = S[S_MAXSTEP]
            I[I_LHAVE] = 0
        elif h_abs < min_step:
            h_abs = min_step
            I[I_LHAVE] = 0
        else:
            I[I_LHAVE] = I[I_HAVE_OLD]
            S[S_LHOLD] = S[S_HOLD]
            S[S_LEOLD] = S[S_EOLD]
        rejected = False
    while True:  # until a step is accepted
        if resume:
            t_new = S[S_TNEW]
            h = S[S_HSTEP]
        else:
            if h_abs < min_step:
                return ST_TOO_SMALL
            t_new = t + h_abs
            if t_new - t_bound > 0:
                t_new = t_bound
            h = t_new - t
            h_abs = abs(h)
            if I[I_SOL]:  # Z0 = sol(t + h C).T - y
                hd = S[S_HD]
                told = S[S_TOLD]
                for i in range(3):
                    x = ((t + h * _C[i]) - told) / hd
                    PM[0, i] = x
                    PM[1, i] = PM[0, i] * x
                    PM[2, i] = PM[1, i] * x
                _rm(Q[0], PM, Q[1])
                YO = V[V_YO]
                for i in range(3):
                    for m in range(n):
                        Z0[i, m] = (Q[1, m, i] + YO[m]) - Y[m]
            else:
                for i in range(3):
                    for m in range(n):
                        Z0[i, m] = 0.0
            for m in range(n):
                SC[m] = atol + abs(Y[m]) * rtol
        converged = 0
        while True:  # until the Newton iteration converges or gives up
            if resume:  # the Jacobian asked for is in J
                resume = 0
                I[I_CJ] = 1
                I[I_LU] = 0
            if I[I_LU] == 0:
                _lu(LA, J, h, LR, LC, PIV, IW, I)
            converged = _newton(FN, LA, t, h, S, I, V, M, FC, LR, LC, PIV, BC, R3, IW, CH,
                                CI, XB, P, W)
            if converged < 0:
                return ST_NONFINITE
            if converged or I[I_CJ]:
                break
            S[S_LHA] = h_abs
            S[S_TNEW] = t_new
            S[S_HSTEP] = h
            I[I_REJ] = 1 if rejected else 0
            return STEP_JAC
        if not converged:
            h_abs *= 0.5
            I[I_LU] = 0
            continue
        for m in range(n):
            YN[m] = Y[m] + Z[2, m]
        _mvt(Z, _E, ZE)
        for m in range(n):
            ZE[m] = ZE[m] / h
            ER[m] = F[m] + ZE[m]
        _solve(LA[1], LR, PIV[0], ER, IW, CH)
        for m in range(n):
            ya = abs(Y[m])
            yb = abs(YN[m])
            SC2[m] = atol + (ya if ya > yb else yb) * rtol
            R3[m] = ER[m] / SC2[m]
        error_norm = _norm(R3[:n], S[S_SQN])
        n_iter = I[I_NITER]
        safety = 0.9 * (2 * NEWTON_MAXITER + 1) / (2 * NEWTON_MAXITER + n_iter)
        if rejected and error_norm > 1:
            for m in range(n):
                YS[m] = Y[m] + ER[m]
            if not _fun(FN, t, YS, ER, S, I, CI, XB, P, W):
                return ST_NONFINITE
            for m in range(n):
                ER[m] = ER[m] + ZE[m]
            _solve(LA[1], LR, PIV[0], ER, IW, CH)
            for m in range(n):
                R3[m] = ER[m] / SC2[m]
            error_norm = _norm(R3[:n], S[S_SQN])
        if error_norm > 1:
            factor = _predict(h_abs, S[S_LHOLD], I[I_LHAVE], error_norm, S[S_LEOLD])
            sf = safety * factor
            h_abs *= sf if sf > MIN_FACTOR else MIN_FACTOR
            I[I_LU] = 0
            rejected = True
            continue
        break
    recompute_jac = I[I_HASJAC] == 1 and n_iter > 2 and S[S_RATE] > 1e-3
    factor = _predict(h_abs, S[S_LHOLD], I[I_LHAVE], error_norm, S[S_LEOLD])
    sf = safety * factor
    factor = sf if sf < MAX_FACTOR else float(MAX_FACTOR)
    if not recompute_jac and factor < 1.2:
        factor = 1.0
    else:
        I[I_LU] = 0
    if not _fun(FN, t_new, YN, V[V_FNEW], S, I, CI, XB, P, W):
        return ST_NONFINITE
    S[S_TNEW] = t_new
    S[S_ENORM] = error_norm
    S[S_HNEXT] = h_abs * factor
    if recompute_jac:
        I[I_CJ] = 1
        return STEP_JAC_POST
    if I[I_HASJAC] == 1:
        I[I_CJ] = 0
    _commit(S, I, V, M, Q)
    return 0


@njit(cache=True, error_model="numpy", inline="always")
def _commit(S, I, V, M, Q):
    """The end of _step_impl: the accepted step becomes the solver's state."""
    n = V.shape[1]
    S[S_HOLD] = S[S_H]
    S[S_EOLD] = S[S_ENORM]
    I[I_HAVE_OLD] = 1
    S[S_H] = S[S_HNEXT]
    t = S[S_T]
    t_new = S[S_TNEW]
    for m in range(n):
        V[V_YO, m] = V[V_Y, m]
        V[V_Y, m] = V[V_YN, m]
        V[V_F, m] = V[V_FNEW, m]
    S[S_TOLD] = t
    S[S_T] = t_new
    S[S_HD] = t_new - t
    _zq(M[M_Z], Q[0])
    I[I_SOL] = 1
    I[I_NSTEPS] += 1


@njit(cache=True, error_model="numpy", inline="always")
def _zq(Z, Q):
    """Q = Z.T @ P (the dense output's coefficients), as numpy computes it."""
    if Z.shape[1] == 1:
        np.dot(_P.T, Z.reshape(Z.shape[0]), Q.reshape(Q.shape[1]))
    else:
        np.dot(Z.T, _P, Q)


@njit(cache=True, error_model="numpy", nogil=True)
def radau(FN, LA, NY, te, final, start, first_step, max_steps, S, I, V, M, Q, PM, PV, R3, XB,
          CI, J, LR, LC, BC, FC, PIV, IW, CH, keep, TLOG, XLOG, YLOG, P, W):
    """Up to max_steps accepted Radau steps of one piece; scipy.integrate.Radau's arithmetic.

    start: 0 go on (after a Jacobian, where the loop left off), 1 a new piece (log the
    samples at its start, then initialise), 2 a restart (initialise only). Initialising
    evaluates F = f(t, Y) and the first step (first_step if positive, else scipy's
    select_initial_step), then asks for the Jacobian. Returns a ST_* status; ST_NEED_JAC:
    write J at (t, y, f) (I[I_RESUME] == RES_POST: at the new point, V[V_YN], V[V_FNEW],
    S[S_TNEW]) and call again with start 0.
    """
    n = V.shape[1]
    Y = V[V_Y]
    F = V[V_F]
    nte = te.shape[0]
    rtol = S[S_RTOL]
    atol = S[S_ATOL]
    t_bound = S[S_B]
    if start:
        I[I_PHASE] = 0
        if start == 1:
            k = I[I_NEXT]
            while k < nte and te[k] <= S[S_T]:
                if not _log(FN, NY, te[k], Y, final, S, I, CI, XB, keep, TLOG, XLOG, YLOG,
                            P, W):
                    return ST_LOG_NONFINITE
                k += 1
                I[I_NEXT] = k
        t0 = S[S_T]
        if not _fun(FN, t0, Y, F, S, I, CI, XB, P, W):
            return ST_NONFINITE
        if first_step > 0.0:
            S[S_H] = first_step
        else:
            # scipy.integrate._ivp.common.select_initial_step, direction +1, order 3
            SC = V[V_SC]
            R = R3[:n]
            YS = V[V_TMP]
            F1 = V[V_ER]
            interval = abs(t_bound - t0)
            for m in range(n):
                SC[m] = atol + abs(Y[m]) * rtol
                R[m] = Y[m] / SC[m]
            d0 = _norm(R, S[S_SQN])
            for m in range(n):
                R[m] = F[m] / SC[m]
            d1 = _norm(R, S[S_SQN])
            if d0 < 1e-5 or d1 < 1e-5:
                h0 = 1e-6
            else:
                h0 = 0.01 * d0 / d1
            if interval < h0:
                h0 = interval
            for m in range(n):
                YS[m] = Y[m] + h0 * F[m]
            if not _fun(FN, t0 + h0, YS, F1, S, I, CI, XB, P, W):
                return ST_NONFINITE
            for m in range(n):
                R[m] = (F1[m] - F[m]) / SC[m]
            d2 = _norm(R, S[S_SQN]) / h0
            if d1 <= 1e-15 and d2 <= 1e-15:
                h1 = h0 * 1e-3
                if not h1 > 1e-6:
                    h1 = 1e-6
            else:
                h1 = (0.01 / (d2 if d2 > d1 else d1)) ** 0.25
            h = 100 * h0
            if h1 < h:
                h = h1
            if interval < h:
                h = interval
            if S[S_MAXSTEP] < h:
                h = S[S_MAXSTEP]
            S[S_H] = h
        I[I_HAVE_OLD] = 0
        I[I_SOL] = 0
        I[I_CJ] = 1
        I[I_LU] = 0
        if I[I_HASJAC] == 1:
            I[I_RESUME] = RES_INIT
            return ST_NEED_JAC
    if I[I_RESUME] == RES_INIT:
        I[I_RESUME] = RES_NONE
    I[I_PHASE] = 1
    for _ in range(max_steps):
        res = I[I_RESUME]
        I[I_RESUME] = RES_NONE
        if res == RES_POST:
            _commit(S, I, V, M, Q)
        else:
            st = _step(FN, LA, S, I, V, M, Q, PM, J, LR, LC, BC, FC, PIV, R3, IW, CH, CI, XB,
                       P, W, res == RES_STEP)
            if st == STEP_JAC or st == STEP_JAC_POST:
                I[I_RESUME] = RES_STEP if st == STEP_JAC else RES_POST
                return ST_NEED_JAC
            if st != 0:
                return st
        # accepted: the samples in (t_old, t] from the dense output
        t = S[S_TOLD]
        t_new = S[S_T]
        h = t_new - t
        k = I[I_NEXT]
        if k < nte and te[k] <= t_new:
            YO = V[V_YO]
            YS = V[V_TMP]
            while k < nte and te[k] <= t_new:
                tk = te[k]
                if tk == t_new:
                    ok = _log(FN, NY, tk, Y, final, S, I, CI, XB, keep, TLOG, XLOG, YLOG, P, W)
                else:
                    x = (tk - t) / S[S_HD]
                    PV[0] = x
                    PV[1] = PV[0] * x
                    PV[2] = PV[1] * x
                    _mv(Q[0], PV, YS)
                    for m in range(n):
                        YS[m] = YS[m] + YO[m]
                    ok = _log(FN, NY, tk, YS, final, S, I, CI, XB, keep, TLOG, XLOG, YLOG,
                              P, W)
                if not ok:
                    return ST_LOG_NONFINITE
                k += 1
                I[I_NEXT] = k
        # steps in a row inside the piece below the run's time resolution
        # (blocksim.run.solvers.BELOW_FLOOR_STEPS), and the evaluation budget
        if t_new - t_bound < 0 and 0.0 < h < S[S_FLOOR]:
            I[I_BELOW] += 1
        else:
            I[I_BELOW] = 0
        if I[I_NFEV] > I[I_BUDGET]:
            return ST_BUDGET
        if I[I_BELOW] > BELOW_FLOOR_STEPS:
            return ST_BELOW_FLOOR
        if t_new - t_bound >= 0:
            return ST_DONE
        if S[S_TRES] > -math.inf and t_new > S[S_TRES]:
            return ST_PAST_TROUBLE
    return ST_RUNNING
'''

__all__ = ["STEP"]
