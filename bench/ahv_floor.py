"""The floor of the AHV loop: the paper's Figure 1 closed loop as one hand-fused numba function.

``diagrams/fig1_ahv_dsc_ndo.toml`` (reference filters, DSC stages, tracking differentiators,
NDOs, decoupling, saturation, the plant with its channel-level disturbances and the
parameter-uncertainty schedule) written again, straight from the equations of
``docs/paper-scenario.md`` and ``docs/ahv-model.md``, as one right-hand side
``rhs(t, x, dx, P, W)``. The vehicle's own equations (the state derivative, the channel map
with ``F`` and ``B``, the channel Jacobian ``J_T``) are the generated exact Lie derivatives of
:mod:`ahv_blocks._model_generated` (``derivatives_1d``, ``channel_terms_1d``,
``channel_jacobian_1d`` of :mod:`ahv_blocks.model`), called directly; the loop's wiring,
controller, observers, filters and disturbances are written out here, not taken from the
blocks' kernels or from blocksim's plan. The state vector has the order of blocksim's model
of the diagram (:data:`STATE_NAMES`), so the two can be compared state by state.

``P`` holds the nominal AHV parameter vector (26 entries, ``PARAM_NAMES`` order) and then
``Lambda`` (percent); ``W`` is scratch (:data:`N_WORK` floats). Everything else is a constant
of the diagram file, repeated here (:data:`GAINS`).

The floor is driven by the RK45 loop blocksim's compiled path uses
(:func:`blocksim.backends.numba.rk45.rk45_source`, scipy's Dormand-Prince step for step) and
its Python driver (:func:`blocksim.backends.numba.rk45.integrate_rk45`), logging the states
only (:func:`run_rk45`). :func:`time_rhs` times many calls of any ``rhs(t, x, dx, P, W)`` in
one compiled loop. ``make_rhs(jit=False)`` is the same function as plain Python (the smoke
test uses it, without compiling).
"""

from __future__ import annotations

import math
import time
from types import SimpleNamespace
from typing import Any

import numpy as np

from ahv_blocks import model as gen

try:  # numba is optional: without it the floor is reported as not available
    import numba
except ImportError:  # pragma: no cover - depends on the environment
    numba = None

#: The state order of blocksim's model of ``diagrams/fig1_ahv_dsc_ndo.toml``.
STATE_NAMES = (
    "V_ref.x[0]", "V_ref.x[1]", "h_ref.x[0]", "h_ref.x[1]",
    "plant.V", "plant.gamma", "plant.alpha", "plant.q", "plant.h", "plant.beta",
    "plant.beta_dot",
    "dsc_v1.int_e", "td_v1.x1", "td_v1.x2", "dsc_v2.int_e", "td_v2.x1", "td_v2.x2",
    "dsc_v3.int_e",
    "dsc_h1.int_e", "td_h1.x1", "td_h1.x2", "dsc_h2.int_e", "td_h2.x1", "td_h2.x2",
    "dsc_h3.int_e", "td_h3.x1", "td_h3.x2", "dsc_h4.int_e",
    "ndo_v1.z_hat", "ndo_v1.d_hat", "ndo_v2.z_hat", "ndo_v2.d_hat", "ndo_v3.z_hat",
    "ndo_v3.d_hat", "ndo_h1.z_hat", "ndo_h1.d_hat", "ndo_h2.z_hat", "ndo_h2.d_hat",
    "ndo_h3.z_hat", "ndo_h3.d_hat", "ndo_h4.z_hat", "ndo_h4.d_hat",
)
N_STATES = len(STATE_NAMES)
N_P = len(gen.PARAM_NAMES)
N_UNC = len(gen.UNCERTAIN_PARAMS)
#: P = [nominal AHV parameters (26), Lambda (percent)]
P_LAMBDA = N_P
#: W = [true parameters (26), J_T row-major (49), right-hand side of the solve (7)]
W_PT, W_J, W_B = 0, N_P, N_P + 49
N_WORK = N_P + 49 + 7

#: The constants of the diagram file's [parameters] (Table 4, Section IV, Table 2, Table 3,
#: and the resolutions of docs/paper-scenario.md).
GAINS: dict[str, Any] = {
    "V0": 4590.0, "h0": 33528.0, "V_final": 4640.0, "h_final": 33578.0,
    "k1": (0.5, 1.5, 2.5, 0.5, 1.5, 2.0, 2.5),          # v1, v2, v3, h1, h2, h3, h4
    "k2": (0.05, 0.1, 0.5, 0.05, 0.1, 0.3, 0.5),
    "G_td": (0.005, 50.0, 0.005, 0.5, 50.0),            # z_v1, z_v2, z_h1, z_h2, z_h3
    "a_td": 3.0, "b_td": 1.0,
    "G_ndo": 20.0, "a_ndo": 3.0, "b_ndo": 1.0, "ndo_weight": 1.0,
    "t_on": 150.0, "disturbance_scale": 1.0, "Lambda": 5.0, "omega_unc": 0.1,
    "u_min": (0.0, -0.52), "u_max": (1.0, 0.52), "max_condition": 1e12,
    # eq. (45): y'' + 0.15 y' + 0.005 y = 0.005 u, realised as w'' + 0.15 w' + 0.005 w = u,
    # y = 0.005 w, y' = 0.005 w', state (w', w) (the LTI block's python-control realisation)
    "ref_a1": 0.15, "ref_a0": 0.005, "ref_b0": 0.005,
}


def make_rhs(jit: bool = True, shifted_sine: bool = False) -> Any:
    """The fused right-hand side ``rhs(t, x, dx, P, W)`` (compiled with numba when ``jit``).

    Table 2's cosines are ``cos(w t)``; with ``shifted_sine`` they are ``sin(w t + pi/2)``, as
    the disturbance block evaluates every term (then the two right-hand sides agree to the
    bit: the only round-off difference between them is there).
    """
    g = GAINS
    K1V1, K1V2, K1V3, K1H1, K1H2, K1H3, K1H4 = g["k1"]
    K2V1, K2V2, K2V3, K2H1, K2H2, K2H3, K2H4 = g["k2"]
    GV1, GV2, GH1, GH2, GH3 = g["G_td"]
    ATD, BTD = g["a_td"], g["b_td"]
    GN, AN, BN, WN = g["G_ndo"], g["a_ndo"], g["b_ndo"], g["ndo_weight"]
    GN2 = GN * GN
    T_ON, DSCALE, OMEGA = g["t_on"], g["disturbance_scale"], g["omega_unc"]
    V0, H0, VF, HF = g["V0"], g["h0"], g["V_final"], g["h_final"]
    UMIN0, UMIN1 = g["u_min"]
    UMAX0, UMAX1 = g["u_max"]
    MAXC = g["max_condition"]
    RA1, RA0, RB0 = g["ref_a1"], g["ref_a0"], g["ref_b0"]
    NU, NP = N_UNC, N_P
    WPT, WJ, WB = W_PT, W_J, W_B
    SHIFT, HALF_PI = bool(shifted_sine), math.pi / 2
    if jit:
        nj = numba.njit(cache=False, fastmath=False)
        f_model, channel_terms, channel_jacobian = (
            nj(gen.derivatives_1d), nj(gen.channel_terms_1d), nj(gen.channel_jacobian_1d))
        asinh, sin, cos, sqrt, nan = math.asinh, math.sin, math.cos, math.sqrt, math.nan
    else:
        f_model, channel_terms, channel_jacobian = (
            gen.derivatives_1d, gen.channel_terms_1d, gen.channel_jacobian_1d)
        asinh, sin, cos, sqrt, nan = math.asinh, math.sin, math.cos, math.sqrt, math.nan

    def rhs(t, x, dx, P, W):
        # -- reference filters, eq. (45): steps at t = 0 through 0.005/(s^2 + 0.15 s + 0.005)
        uv = VF if t >= 0.0 else V0
        uh = HF if t >= 0.0 else H0
        v_ref = RB0 * x[1]
        dv_ref = RB0 * x[0]
        h_ref = RB0 * x[3]
        dh_ref = RB0 * x[2]
        dx[0] = -RA1 * x[0] - RA0 * x[1] + uv
        dx[1] = x[0]
        dx[2] = -RA1 * x[2] - RA0 * x[3] + uh
        dx[3] = x[2]
        # -- channel linearisation of the measured state (nominal model)
        xp = x[4:11]
        ct = channel_terms(xp, P)
        v1, v2, v3 = ct[0], ct[1], ct[2]
        h1, h2, h3, h4 = ct[3], ct[4], ct[5], ct[6]
        F0, F1 = ct[7], ct[8]
        b00, b01, b10, b11 = ct[9], ct[10], ct[11], ct[12]
        # -- DSC, eqs. (33)-(34): e_k = x_k - z_{k-1}, z_k = -k1 e_k - k2 int e_k - d_hat_k
        #    + dz_{k-1} - e_{k-1}; dz from the TDs (18) on the virtual laws
        e_v1 = v1 - v_ref
        z_v1 = -K1V1 * e_v1 - K2V1 * x[11] - WN * x[29] + dv_ref
        e_v2 = v2 - z_v1
        z_v2 = -K1V2 * e_v2 - K2V2 * x[14] - WN * x[31] + x[13] - e_v1
        e_v3 = v3 - z_v2
        nu_v = -K1V3 * e_v3 - K2V3 * x[17] - WN * x[33] + x[16] - e_v2
        # -- DSC, eqs. (43)-(44) (z_h1 with h'_ref)
        e_h1 = h1 - h_ref
        z_h1 = -K1H1 * e_h1 - K2H1 * x[18] - WN * x[35] + dh_ref
        e_h2 = h2 - z_h1
        z_h2 = -K1H2 * e_h2 - K2H2 * x[21] - WN * x[37] + x[20] - e_h1
        e_h3 = h3 - z_h2
        z_h3 = -K1H3 * e_h3 - K2H3 * x[24] - WN * x[39] + x[23] - e_h2
        e_h4 = h4 - z_h3
        nu_h = -K1H4 * e_h4 - K2H4 * x[27] - WN * x[41] + x[26] - e_h3
        # -- decoupling U = B^-1 ([nu_v, nu_h] - F), NaN when B is near-singular
        r0 = nu_v - F0
        r1 = nu_h - F1
        det = b00 * b11 - b01 * b10
        fro2 = b00 * b00 + b01 * b01 + b10 * b10 + b11 * b11
        ok = det != 0.0
        if ok:
            disc = sqrt(max(fro2 * fro2 - 4.0 * det * det, 0.0))
            smax2 = 0.5 * (fro2 + disc)
            ok = sqrt(smax2 * smax2 / (det * det)) <= MAXC
        if ok:
            U0 = (b11 * r0 - b01 * r1) / det
            U1 = (b00 * r1 - b10 * r0) / det
        else:
            U0 = nan
            U1 = nan
        # -- Table 3's limits
        U0 = min(max(U0, UMIN0), UMAX0)
        U1 = min(max(U1, UMIN1), UMAX1)
        # -- the plant: true parameters p0 (1 + Lambda% sin(omega t)) from t_on on
        if t >= T_ON:
            a = P[P_LAMBDA] * 0.01 * sin(OMEGA * t)
            for i in range(NU):
                W[WPT + i] = P[i] * (1.0 + a)
        else:
            for i in range(NU):
                W[WPT + i] = P[i]
        for i in range(NU, NP):
            W[WPT + i] = P[i]
        f = f_model(xp, (U0, U1), W[WPT:WPT + NP])
        for i in range(7):
            dx[4 + i] = f[i]
        # -- Table 2's channel disturbances, entering as J_T(x)^-1 d (nominal J_T)
        if t >= T_ON and DSCALE != 0.0:
            s2 = sin(0.02 * t)
            s4 = sin(0.04 * t)
            if SHIFT:
                c2 = sin(0.02 * t + HALF_PI)
                c4 = sin(0.04 * t + HALF_PI)
            else:
                c2 = cos(0.02 * t)
                c4 = cos(0.04 * t)
            W[WB + 0] = DSCALE * (0.02 * s4)
            W[WB + 1] = DSCALE * (0.04 * c2)
            W[WB + 2] = DSCALE * (0.02 * s4 + 0.04 * c2)
            W[WB + 3] = DSCALE * (0.04 * s2)
            W[WB + 4] = DSCALE * (0.02 * c4)
            W[WB + 5] = DSCALE * (0.04 * s2 + 0.02 * c4)
            W[WB + 6] = DSCALE * (0.02 * s4 + 0.04 * s2)
            jt = channel_jacobian(xp, P)
            for i in range(49):
                W[WJ + i] = jt[i]
            # Gaussian elimination with partial pivoting, then back substitution
            for k in range(7):
                piv = k
                big = abs(W[WJ + 7 * k + k])
                for i in range(k + 1, 7):
                    v = abs(W[WJ + 7 * i + k])
                    if v > big:
                        big = v
                        piv = i
                if piv != k:
                    for j in range(k, 7):
                        tmp = W[WJ + 7 * k + j]
                        W[WJ + 7 * k + j] = W[WJ + 7 * piv + j]
                        W[WJ + 7 * piv + j] = tmp
                    tmp = W[WB + k]
                    W[WB + k] = W[WB + piv]
                    W[WB + piv] = tmp
                pivot = W[WJ + 7 * k + k]
                for i in range(k + 1, 7):
                    fk = W[WJ + 7 * i + k] / pivot
                    if fk != 0.0:
                        for j in range(k + 1, 7):
                            W[WJ + 7 * i + j] -= fk * W[WJ + 7 * k + j]
                        W[WB + i] -= fk * W[WB + k]
            for i in range(6, -1, -1):
                s = W[WB + i]
                for j in range(i + 1, 7):
                    s -= W[WJ + 7 * i + j] * W[WB + j]
                W[WB + i] = s / W[WJ + 7 * i + i]
            for i in range(7):
                dx[4 + i] += W[WB + i]
        # -- DSC error integrals and the tracking differentiators (18) on z_v1, z_v2, z_h1..3
        dx[11] = e_v1
        dx[12] = x[13]
        dx[13] = -GV1 * GV1 * (ATD * asinh(BTD * (x[12] - z_v1)) + ATD * asinh(BTD * x[13] / GV1))
        dx[14] = e_v2
        dx[15] = x[16]
        dx[16] = -GV2 * GV2 * (ATD * asinh(BTD * (x[15] - z_v2)) + ATD * asinh(BTD * x[16] / GV2))
        dx[17] = e_v3
        dx[18] = e_h1
        dx[19] = x[20]
        dx[20] = -GH1 * GH1 * (ATD * asinh(BTD * (x[19] - z_h1)) + ATD * asinh(BTD * x[20] / GH1))
        dx[21] = e_h2
        dx[22] = x[23]
        dx[23] = -GH2 * GH2 * (ATD * asinh(BTD * (x[22] - z_h2)) + ATD * asinh(BTD * x[23] / GH2))
        dx[24] = e_h3
        dx[25] = x[26]
        dx[26] = -GH3 * GH3 * (ATD * asinh(BTD * (x[25] - z_h3)) + ATD * asinh(BTD * x[26] / GH3))
        dx[27] = e_h4
        # -- the seven NDOs (25)/(35): known part = next channel state, or F + B U at the top
        top_v = F0 + b00 * U0 + b01 * U1
        top_h = F1 + b10 * U0 + b11 * U1
        dx[28] = v2 + x[29]
        dx[29] = -GN2 * (AN * asinh(BN * (x[28] - v1)) + AN * asinh(BN * x[29] / GN))
        dx[30] = v3 + x[31]
        dx[31] = -GN2 * (AN * asinh(BN * (x[30] - v2)) + AN * asinh(BN * x[31] / GN))
        dx[32] = top_v + x[33]
        dx[33] = -GN2 * (AN * asinh(BN * (x[32] - v3)) + AN * asinh(BN * x[33] / GN))
        dx[34] = h2 + x[35]
        dx[35] = -GN2 * (AN * asinh(BN * (x[34] - h1)) + AN * asinh(BN * x[35] / GN))
        dx[36] = h3 + x[37]
        dx[37] = -GN2 * (AN * asinh(BN * (x[36] - h2)) + AN * asinh(BN * x[37] / GN))
        dx[38] = h4 + x[39]
        dx[39] = -GN2 * (AN * asinh(BN * (x[38] - h3)) + AN * asinh(BN * x[39] / GN))
        dx[40] = top_h + x[41]
        dx[41] = -GN2 * (AN * asinh(BN * (x[40] - h4)) + AN * asinh(BN * x[41] / GN))

    if not jit:
        return rhs
    return numba.njit("void(float64, float64[::1], float64[::1], float64[::1], float64[::1])",
                      cache=False, fastmath=False)(rhs)


def parameters(Lambda: float | None = None) -> np.ndarray:
    """``P``: the nominal (``paper``) AHV parameters, then Lambda (percent)."""
    from ahv_blocks.model import AHVParams

    lam = GAINS["Lambda"] if Lambda is None else Lambda
    return np.concatenate([AHVParams.paper().to_vector(), [float(lam)]])


def initial_state() -> np.ndarray:
    """x(0): the filters at rest at the trim values, the plant at trim, the observers at the
    channel values at trim (docs/paper-scenario.md, 'Initial state'), all else 0."""
    from ahv_blocks.model import AHVParams, trim

    g = GAINS
    x = np.zeros(N_STATES)
    x[1] = g["V0"] / g["ref_b0"]
    x[3] = g["h0"] / g["ref_b0"]
    x[4:11] = trim(AHVParams.paper(), V=g["V0"], h=g["h0"]).x
    x[28] = g["V0"]
    x[34] = g["h0"]
    return x


# -- the compiled pieces: the fused rhs, the RK45 loop around it, a timing loop ----------------
_compiled: dict[str, Any] = {}
#: compile times of the first calls (s)
COMPILE_S: dict[str, float] = {}


def available() -> bool:
    """Whether numba can be imported here."""
    return numba is not None


def compiled_rhs() -> Any:
    """The compiled fused ``rhs(t, x, dx, P, W)`` (compiled on the first call)."""
    if "rhs" not in _compiled:
        t0 = time.perf_counter()
        fn = make_rhs(jit=True)
        fn(0.0, initial_state(), np.empty(N_STATES), parameters(), np.zeros(N_WORK))
        fn(200.0, initial_state(), np.empty(N_STATES), parameters(), np.zeros(N_WORK))
        COMPILE_S["rhs"] = time.perf_counter() - t0
        _compiled["rhs"] = fn
    return _compiled["rhs"]


def _floor_evaluate(rhs: Any) -> Any:
    """The fused rhs as the loop calls a diagram's functions: ``evaluate(t, X, dX, P, W,
    mode)``, the right-hand side for mode 0, nothing for mode 1 (the floor logs states only)."""

    def evaluate(t, X, dX, P, W, mode):  # noqa: ANN001, ANN202 - numba function
        if mode == 0:
            rhs(t, X, dX, P, W)

    return evaluate


def rk45_loop() -> Any:
    """blocksim's compiled RK45 loop (the one its fast path runs for every diagram,
    :mod:`blocksim.backends.numba.loops`) on the fused rhs, with no outputs (NY = 0: only
    states are logged)."""
    if "rk45" not in _compiled:
        from blocksim.backends.numba.loops import bind_rk45

        rhs = compiled_rhs()
        evaluate = numba.njit("void(float64, float64[::1], float64[::1], float64[::1], "
                              "float64[::1], int64)")(_floor_evaluate(rhs))
        t0 = time.perf_counter()
        loop = bind_rk45(evaluate, 0)  # compiled once per machine, then from the cache
        COMPILE_S["rk45"] = time.perf_counter() - t0
        _compiled["rk45"] = loop
        _compiled["rk45_functions"] = evaluate  # the address the loop calls stays valid
    return _compiled["rk45"]


def run_rk45(t_end: float = 300.0, rtol: float = 1e-7, atol: float = 1e-9,
             log_dt: float = 0.01, Lambda: float | None = None) -> dict[str, Any]:
    """The floor's run: blocksim's RK45 driver and compiled loop on the fused rhs, pieces
    split at t_on as blocksim splits them, states logged at ``log_dt``."""
    from blocksim.backends.numba.rk45 import integrate_rk45
    from blocksim.run.settings import RunSettings

    loop = rk45_loop()
    settings = RunSettings(solver="RK45", t_start=0.0, t_end=t_end, rtol=rtol, atol=atol,
                           log_dt=log_dt).check()
    times = settings.times([0.0, GAINS["t_on"]])  # the blocks' breakpoints (steps, switch-on)
    every_state = SimpleNamespace(layout=SimpleNamespace(continuous_index=None))  # all continuous
    run = SimpleNamespace(plan=SimpleNamespace(prepare_rk45=lambda: loop, plan=every_state),
                          n_states=N_STATES, n_outputs=0, P=parameters(Lambda),
                          W=np.zeros(N_WORK), hit=None)  # no discrete sample hits
    t0 = time.perf_counter()
    traj = integrate_rk45(run, initial_state(), times, settings, None)
    wall = time.perf_counter() - t0
    return {"wall_s": wall, "n_rhs": traj.n_rhs, "n_steps": traj.n_steps,
            "t": np.array(traj.t), "X": np.array(traj.X).reshape(len(traj.t), N_STATES)}


def _time_loop(rhs, ts, XS, dx, P, W, reps):  # noqa: ANN001 - numba function
    acc = 0.0
    n = ts.shape[0]
    for _ in range(reps):
        for k in range(n):
            rhs(ts[k], XS[k], dx, P, W)
            acc += dx[0]
    return acc


def _time_outputs_loop(outputs, ts, XS, P, W, reps):  # noqa: ANN001 - numba function
    acc = 0.0
    n = ts.shape[0]
    for _ in range(reps):
        for k in range(n):
            outputs(ts[k], XS[k], P, W)
            acc += W[0]
    return acc


def time_outputs(outputs: Any, ts: np.ndarray, XS: np.ndarray, P: np.ndarray, W: np.ndarray,
                 reps: int) -> float:
    """µs per call of a compiled generated module's ``outputs(t, x, P, W)`` (best of 3)."""
    if "time_outputs" not in _compiled:
        _compiled["time_outputs"] = numba.njit(cache=False)(_time_outputs_loop)
    loop = _compiled["time_outputs"]
    ts = np.ascontiguousarray(ts, dtype=np.float64)
    XS = np.ascontiguousarray(XS, dtype=np.float64)
    loop(outputs, ts[:1], XS[:1], P, W, 1)
    best = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        loop(outputs, ts, XS, P, W, reps)
        best = min(best, (time.perf_counter() - t0) / (reps * len(ts)) * 1e6)
    return best


def time_rhs(rhs: Any, ts: np.ndarray, XS: np.ndarray, P: np.ndarray, W: np.ndarray,
             reps: int, rounds: int = 5) -> dict[str, Any]:
    """µs per call of a compiled ``rhs(t, x, dx, P, W)`` over the states ``XS`` at times
    ``ts``, called ``reps`` times each from one compiled loop (no Python between calls);
    the best and the median of ``rounds`` rounds."""
    if "time" not in _compiled:
        _compiled["time"] = numba.njit(cache=False)(_time_loop)
    loop = _compiled["time"]
    ts = np.ascontiguousarray(ts, dtype=np.float64)
    XS = np.ascontiguousarray(XS, dtype=np.float64)
    dx = np.empty(XS.shape[1])
    loop(rhs, ts[:1], XS[:1], dx, P, W, 1)  # compile for this rhs
    per: list[float] = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        loop(rhs, ts, XS, dx, P, W, reps)
        per.append((time.perf_counter() - t0) / (reps * len(ts)) * 1e6)
    return {"us_best": min(per), "us_median": float(np.median(per)), "rounds_us": per,
            "calls_per_round": reps * len(ts)}
