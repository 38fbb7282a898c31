"""The compiled Radau loop's helpers, as source text (:mod:`blocksim.backends.numba.radau`).

One evaluation and one logged sample (as the other compiled loops make them), the products
shaped as numpy shapes them for scipy, LAPACK's LU, scipy's RMS norm, the simplified Newton
iteration (``solve_collocation_system``) and ``predict_factor``. The names they use (slots,
constants) are defined by the module :func:`blocksim.backends.numba.radau.radau_source`
writes.
"""

KERNELS = '''
@njit(cache=True, error_model="numpy", inline="always")
def _fun(FN, t, y, out, S, I, CI, XB, P, W):
    """One evaluation as integrate_adaptive's fun on the solver's vector y: counted (before
    the call, as scipy counts), y put into the full state (the held rest of a hybrid
    diagram stays), time clamped below the piece's end, the full x and x' checked finite."""
    S[S_TF] = t
    I[I_NFEV] += 1
    I[I_BUF] = 0
    XF = XB[0]
    DX = XB[1]
    for m in range(CI.shape[0]):
        XF[CI[m]] = y[m]
    call_evaluate(FN[0], t if t < S[S_B] else S[S_BM], XF, DX, P, W, 0)
    for m in range(XF.shape[0]):
        if not (math.isfinite(XF[m]) and math.isfinite(DX[m])):
            return False
    for m in range(CI.shape[0]):
        out[m] = DX[CI[m]]
    return True


@njit(cache=True, error_model="numpy", inline="always")
def _log(FN, NY, tk, y, final, S, I, CI, XB, keep, TLOG, XLOG, YLOG, P, W):
    """Log sample tk of the solver's vector y (the full state in YD, so a fault names it)."""
    XF = XB[0]
    YD = XB[2]
    for m in range(XF.shape[0]):
        YD[m] = XF[m]
    for m in range(CI.shape[0]):
        YD[CI[m]] = y[m]
    S[S_TF] = tk
    I[I_BUF] = 2
    call_evaluate(FN[1], tk if (tk < S[S_B] or final) else S[S_BM], YD, YD, P, W, 1)
    for m in range(NY):
        if not math.isfinite(W[m]):
            return False
    j = I[I_LOGGED]
    TLOG[j] = tk
    for m in range(YD.shape[0]):
        XLOG[j, m] = YD[m]
    for m in range(keep.shape[0]):
        YLOG[j, m] = W[keep[m]]
    I[I_LOGGED] = j + 1
    return True


@njit(cache=True, error_model="numpy", inline="always")
def _mvt(A, v, out):
    """out = A.T @ v for A of shape (3, n), as numpy computes it: BLAS gemv on the
    transposed view, or a dot product when n == 1 (numpy takes a one-row matrix for a
    vector)."""
    if A.shape[1] == 1:
        out[0] = np.dot(A.reshape(A.shape[0]), v)
    else:
        np.dot(A.T, v, out)


@njit(cache=True, error_model="numpy", inline="always")
def _mm(A, B, out):
    """out = A @ B for A (3, 3) and B (3, n), as numpy computes it: gemm, or gemv when
    n == 1 (B is then a column)."""
    if B.shape[1] == 1:
        np.dot(A, B.reshape(B.shape[0]), out.reshape(out.shape[0]))
    else:
        np.dot(A, B, out)


@njit(cache=True, error_model="numpy", inline="always")
def _rm(A, B, out):
    """out = A @ B for A (n, 3) and B (3, 3), as numpy computes it: gemm, or gemv on B.T
    when n == 1 (A is then a row)."""
    if A.shape[0] == 1:
        np.dot(B.T, A.reshape(A.shape[1]), out.reshape(out.shape[1]))
    else:
        np.dot(A, B, out)


@njit(cache=True, error_model="numpy", inline="always")
def _mv(A, v, out):
    """out = A @ v for A (n, 3), as numpy computes it: gemv, or a dot product when n == 1."""
    if A.shape[0] == 1:
        out[0] = np.dot(A.reshape(A.shape[1]), v)
    else:
        np.dot(A, v, out)


@njit(cache=True, error_model="numpy")
def _lu(LA, J, h, LR, LC, PIV, IW, I):
    """lu_factor(MU_REAL / h I - J) and lu_factor(MU_COMPLEX / h I - J) (dgetrf, zgetrf),
    the matrices built as numpy builds them and stored column-major (LR[j, i] = A[i, j])."""
    n = J.shape[0]
    mr = MU_REAL / h
    cr = MU_COMPLEX_RE / h
    ci = MU_COMPLEX_IM / h
    for i in range(n):
        for j in range(n):
            d = 1.0 if i == j else 0.0
            LR[j, i] = mr * d - J[i, j]
            LC[j, i] = complex(cr * d - J[i, j], ci if i == j else 0.0)
    IW[0] = n
    IW[1] = n
    IW[2] = n
    c_call6(LA[0], IW[0:1], IW[1:2], LR, IW[2:3], PIV[0], IW[3:4])
    c_call6(LA[2], IW[0:1], IW[1:2], LC, IW[2:3], PIV[1], IW[3:4])
    I[I_NLU] += 2
    I[I_LU] = 1


@njit(cache=True, error_model="numpy", inline="always")
def _solve(addr, LU, piv, b, IW, CH):
    """lu_solve(LU, b) in place (dgetrs / zgetrs, one right-hand side)."""
    n = b.shape[0]
    IW[1] = n
    IW[2] = n
    IW[4] = 1
    IW[5] = n
    c_call9(addr, CH, IW[1:2], IW[4:5], LU, IW[2:3], piv, b, IW[5:6], IW[3:4])


@njit(cache=True, error_model="numpy", inline="always")
def _norm(R, sq):
    """scipy's RMS norm: np.linalg.norm (sqrt of a BLAS dot) over sqrt(size)."""
    return math.sqrt(np.dot(R, R)) / sq


@njit(cache=True, error_model="numpy")
def _newton(FN, LA, t, h, S, I, V, M, FC, LR, LC, PIV, BC, R3, IW, CH, CI, XB, P, W):
    """solve_collocation_system: 1 converged, 0 not, -1 a non-finite evaluation. The
    number of iterations goes to I[I_NITER], the last rate to S[S_RATE] (NaN: none)."""
    n = V.shape[1]
    Y = V[V_Y]
    SC = V[V_SC]
    YS = V[V_TMP]
    BR = V[V_BR]
    Z = M[M_Z]
    Z0 = M[M_Z0]
    WW = M[M_W]
    DW = M[M_DW]
    FF = M[M_F]
    tol = S[S_NTOL]
    mr = MU_REAL / h
    cr = MU_COMPLEX_RE / h
    ci = MU_COMPLEX_IM / h
    fused = I[I_FMA] == 1
    _mm(_TI, Z0, WW)
    for i in range(3):
        for m in range(n):
            Z[i, m] = Z0[i, m]
    dw_old = -1.0
    rate = math.nan
    converged = 0
    k = 0
    for k in range(NEWTON_MAXITER):
        for i in range(3):
            for m in range(n):
                YS[m] = Y[m] + Z[i, m]
            if not _fun(FN, t + h * _C[i], YS, FF[i], S, I, CI, XB, P, W):
                I[I_NITER] = k + 1
                return -1
        _mvt(FF, _TI_REAL, BR)
        for m in range(n):
            BR[m] = BR[m] - mr * WW[0, m]
        for i in range(3):
            for m in range(n):
                FC[i, m] = complex(FF[i, m], 0.0)
        _mvt(FC, _TI_COMPLEX, BC)
        for m in range(n):
            # M_complex * (W[1] + 1j W[2]), numpy's complex arithmetic written out
            a = WW[1, m]
            b = WW[2, m]
            re = a + (0.0 * b - 0.0)
            im = 0.0 + b
            g = BC[m]
            if fused:  # numpy's SIMD loop on a CPU with FMA
                pr = fma(cr, re, -(ci * im))
                pi = fma(cr, im, ci * re)
            else:
                pr = cr * re - ci * im
                pi = cr * im + ci * re
            BC[m] = complex(g.real - pr, g.imag - pi)
        _solve(LA[1], LR, PIV[0], BR, IW, CH)
        _solve(LA[3], LC, PIV[1], BC, IW, CH)
        for m in range(n):
            DW[0, m] = BR[m]
            DW[1, m] = BC[m].real
            DW[2, m] = BC[m].imag
        for i in range(3):
            for m in range(n):
                R3[i * n + m] = DW[i, m] / SC[m]
        dw = _norm(R3, S[S_SQ3N])
        if dw_old >= 0.0:
            rate = dw / dw_old
        if dw_old >= 0.0 and (rate >= 1 or rate ** float(NEWTON_MAXITER - k) / (1 - rate) * dw
                              > tol):
            break
        for i in range(3):
            for m in range(n):
                WW[i, m] += DW[i, m]
        _mm(_T, WW, Z)
        if dw == 0 or (dw_old >= 0.0 and rate / (1 - rate) * dw < tol):
            converged = 1
            break
        dw_old = dw
    I[I_NITER] = k + 1
    S[S_RATE] = rate
    return converged


@njit(cache=True, error_model="numpy", inline="always")
def _predict(h_abs, h_abs_old, have_old, error_norm, error_norm_old):
    """predict_factor (scipy's, None for 'no old values' as have_old == 0)."""
    if have_old == 0 or error_norm == 0:
        multiplier = 1.0
    else:
        multiplier = h_abs / h_abs_old * (error_norm_old / error_norm) ** 0.25
    if not multiplier < 1:
        multiplier = 1.0
    if error_norm == 0:
        return math.inf
    return multiplier * error_norm ** -0.25


'''

__all__ = ["KERNELS"]
