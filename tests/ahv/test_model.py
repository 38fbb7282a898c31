"""Tests of the pure-numpy AHV model: dynamics, exact Lie derivatives, trim, compiled kernels.

The generated equations are checked against an independent reference written here straight from
docs/ahv-model.md ('State, input, equations', 'Coefficient fits'); the channel map, its
Jacobian and the decoupling terms F, B are checked against 4th-order central differences
(Richardson) of that reference at 60 random states near trim, for both parameter sets.
Parameters, derived outputs, input checks and the generated module: test_model_params.py.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from ahv_blocks import model as am
from ahv_blocks.model import (
    UNCERTAIN_MASK,
    AHVParams,
    TrimError,
    channel_jacobian,
    channel_map,
    channel_terms,
    derivatives,
    derivatives_jacobian,
    derived_outputs,
    feedback_terms,
    trim,
)

REPO = Path(__file__).resolve().parents[2]
GENERATED = REPO / "ahv_blocks" / "_model_generated.py"
SETS = ("paper", "classic")
V_TRIM, H_TRIM = 4590.0, 33528.0
N_RANDOM = 60
FD_TOL = 1e-6

# Finite-difference steps per state (V, gamma, alpha, q, h, beta, beta_dot): small against the
# scale on which each function varies, large against rounding (4th-order stencil: truncation
# ~ step^4, rounding ~ eps/step).
FD_STEP = np.array([2.0, 1e-3, 1e-4, 1e-3, 2.0, 1e-3, 1e-3])
# Steps along the vector field for d/dt checks: the fastest-moving component moves this much.
# Larger than FD_STEP because the V and h rows carry rounding eps*|V|/tau against a small V'.
DIR_STEP = 10.0 * FD_STEP
# Half-widths of the random box around trim: used to weigh Jacobian columns.
BOX = np.array([100.0, 0.05, 0.05, 0.05, 500.0, 0.4, 0.5])


# ---------------------------------------------------------------------------------------------
# Independent reference (hand-written from docs/ahv-model.md, 'State, input, equations'; not
# generated)
# ---------------------------------------------------------------------------------------------


def reference_rhs(x: np.ndarray, u: np.ndarray, p: AHVParams) -> tuple[np.ndarray, np.ndarray]:
    """(x', scale) for one state; scale[i] = sum of |terms| of x'_i, for relative errors."""
    V, g, a, q, h, b, bd = (float(v) for v in x)
    bc, de = (float(v) for v in u)
    r = h + p.R_E
    rho = p.rho0 * math.exp(-(h - p.h0) / p.hs)
    qbar = 0.5 * rho * V * V
    CL = p.CL_a * a
    CD = p.CD_a2 * a * a + p.CD_a * a + p.CD_0
    CT = p.CT_b * b + p.CT_0 if b < 1.0 else p.CT_0_hi + p.CT_b_hi * b
    CMa = p.CM_a2 * a * a + p.CM_a * a + p.CM_0
    CMq = p.cbar / (2.0 * V) * q * (p.CMq_a2 * a * a + p.CMq_a * a + p.CMq_0)
    CMde = p.ce * (de - a)
    L, D, T = qbar * p.s * CL, qbar * p.s * CD, qbar * p.s * CT
    Myy = qbar * p.s * p.cbar * (CMa + CMq + CMde)
    t_v = (T * math.cos(a) / p.m, D / p.m, p.mu * math.sin(g) / r**2)
    t_g = (
        L / (p.m * V),
        T * math.sin(a) / (p.m * V),
        (p.mu - V * V * r) * math.cos(g) / (V * r * r),
    )
    g_dot = t_g[0] + t_g[1] - t_g[2]
    t_q = tuple(qbar * p.s * p.cbar * c / p.Iyy for c in (CMa, CMq, CMde))
    t_b = (2 * p.zeta * p.wn * bd, p.wn**2 * b, p.wn**2 * bc)
    xdot = np.array([
        t_v[0] - t_v[1] - t_v[2], g_dot, q - g_dot, Myy / p.Iyy, V * math.sin(g), bd,
        -t_b[0] - t_b[1] + t_b[2],
    ])  # fmt: skip
    scale = np.array([
        sum(map(abs, t_v)), sum(map(abs, t_g)), abs(q) + sum(map(abs, t_g)), sum(map(abs, t_q)),
        abs(V * math.sin(g)), abs(bd), sum(map(abs, t_b)),
    ])  # fmt: skip
    return xdot, scale


def reference_rhs_batch(X: np.ndarray, U: np.ndarray, p: AHVParams) -> np.ndarray:
    return np.array([reference_rhs(x, u, p)[0] for x, u in zip(X, U, strict=True)])


def richardson(fun, X: np.ndarray, dX: np.ndarray) -> np.ndarray:
    """4th-order central difference of ``fun`` along ``dX`` (per row), times the step length."""
    return (8.0 * (fun(X + dX) - fun(X - dX)) - (fun(X + 2 * dX) - fun(X - 2 * dX))) / 12.0


@pytest.fixture(scope="module", params=SETS)
def case(request):
    """(params, trim, random states X (N,7), random inputs U (N,2)) for one parameter set."""
    p = AHVParams.named(request.param)
    tr = trim(p, V=V_TRIM, h=H_TRIM)
    rng = np.random.default_rng(20240611 + SETS.index(request.param))
    X = np.tile(tr.x, (N_RANDOM, 1))
    X[:, 0] += rng.uniform(-100.0, 100.0, N_RANDOM)
    X[:, 1] += rng.uniform(-0.05, 0.05, N_RANDOM)
    X[:, 2] += rng.uniform(-0.05, 0.05, N_RANDOM)
    X[:, 3] += rng.uniform(-0.05, 0.05, N_RANDOM)
    X[:, 4] += rng.uniform(-500.0, 500.0, N_RANDOM)
    X[:, 5] = rng.uniform(0.1, 0.9, N_RANDOM)
    X[:, 6] = rng.uniform(-0.5, 0.5, N_RANDOM)
    U = np.column_stack([rng.uniform(0.0, 1.0, N_RANDOM), rng.uniform(-0.3, 0.3, N_RANDOM)])
    return p, tr, X, U


# ---------------------------------------------------------------------------------------------
# Error measures (also used to report the numbers in docs/ahv-model.md)
# ---------------------------------------------------------------------------------------------


def rhs_error(p: AHVParams, X: np.ndarray, U: np.ndarray) -> float:
    """max |generated x' - reference x'| / (sum of |terms|), over states and rows."""
    gen = derivatives(X, U, p)
    errs = []
    for x, u, g in zip(X, U, gen, strict=True):
        ref, scale = reference_rhs(x, u, p)
        errs.append(np.abs(g - ref) / np.maximum(scale, 1e-300))
    return float(np.max(errs))


def jacobian_fd_error(p: AHVParams, X: np.ndarray) -> float:
    """channel_jacobian vs Richardson differences of channel_map, row-scaled by the box."""
    J = channel_jacobian(X, p)
    J_fd = np.empty_like(J)
    for j in range(7):
        dX = np.zeros_like(X)
        dX[:, j] = FD_STEP[j]
        J_fd[:, :, j] = richardson(lambda Y: channel_map(Y, p), X, dX) / FD_STEP[j]
    weight = np.abs(J) * BOX  # size of each column's contribution over the box
    denom = weight.max(axis=-1, keepdims=True)
    return float(np.max(np.abs(J_fd - J) * BOX / denom))


def _tau(X: np.ndarray, Xdot: np.ndarray) -> np.ndarray:
    """Per-row time step so that tau * x' moves each component at most DIR_STEP."""
    return 1.0 / np.max(np.abs(Xdot) / DIR_STEP, axis=1)


def level_errors(p: AHVParams, X: np.ndarray, U: np.ndarray) -> dict[str, float]:
    """Time derivative of each channel level vs the next level (and F + B u at the top).

    ``fd``: Richardson difference of channel_map along the reference vector field f_ref(x, u);
    ``exact``: the generated J_T f_ref. Errors are relative to sum_j |J_kj f_j|.
    """
    Xdot = reference_rhs_batch(X, U, p)
    tau = _tau(X, Xdot)[:, None]
    d_fd = richardson(lambda Y: channel_map(Y, p), X, tau * Xdot) / tau
    J = channel_jacobian(X, p)
    d_exact = np.einsum("nij,nj->ni", J, Xdot)
    scale = np.einsum("nij,nj->ni", np.abs(J), np.abs(Xdot))
    T, F, B = channel_terms(X, p)
    top = F + np.einsum("nij,nj->ni", B, U)
    # Expected d/dt of rows (V, V', V'', h, h', h'', h''').
    expected = np.column_stack([T[:, 1], T[:, 2], top[:, 0], T[:, 4], T[:, 5], T[:, 6], top[:, 1]])
    return {
        "fd": float(np.max(np.abs(d_fd - expected) / scale)),
        "exact": float(np.max(np.abs(d_exact - expected) / scale)),
    }


def input_matrix_fd_error(p: AHVParams, X: np.ndarray, U: np.ndarray) -> float:
    """B vs differences in u of the Richardson d/dt of (V'', h''') along f_ref(x, u)."""
    _, F, B = channel_terms(X, p)
    errs = []
    for k in range(2):
        tops = []
        for sign in (1.0, -1.0):
            Uk = U.copy()
            Uk[:, k] += sign * 0.1
            Xdot = reference_rhs_batch(X, Uk, p)
            tau = _tau(X, Xdot)[:, None]
            d = richardson(lambda Y: channel_map(Y, p), X, tau * Xdot) / tau
            tops.append(d[:, [2, 6]])
        B_fd = (tops[0] - tops[1]) / 0.2
        # relative to the size of the input's effect over its range (beta_c 1, delta_e 0.3)
        rng_u = np.array([1.0, 0.3])
        denom = np.max(np.abs(B) * rng_u, axis=-1)
        errs.append(np.abs(B_fd - B[:, :, k]) * rng_u[k] / denom)
    return float(np.max(errs))


# ---------------------------------------------------------------------------------------------
# Trim
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", SETS)
def test_trim_nominal(name):
    p = AHVParams.named(name)
    tr = trim(p, V=V_TRIM, h=H_TRIM)
    assert tr.residual < 1e-10
    assert np.max(np.abs(derivatives(tr.x, tr.u, p))) < 1e-10  # gamma = 0: h' = 0 too
    assert 0.0 < tr.beta < 1.0 and tr.beta_c == tr.beta
    assert abs(tr.delta_e) < 0.1  # limit is 0.52 rad
    assert 0.0 < math.degrees(tr.alpha) < 5.0
    assert tr.x.tolist() == [V_TRIM, 0.0, tr.alpha, 0.0, H_TRIM, tr.beta, 0.0]
    assert tr.u.tolist() == [tr.beta, tr.delta_e]
    # Independent check on the reference equations.
    ref, _ = reference_rhs(tr.x, tr.u, p)
    assert np.max(np.abs(ref)) < 1e-10
    text = str(tr)
    assert "alpha=" in text and "beta=" in text and "delta_e=" in text and "\n" not in text
    assert "TrimResult(" in repr(tr)


def test_trim_known_values():
    # The classic winged cone trims at alpha ~ 1.79 deg, beta ~ 0.176 at Mach 15, 110 000 ft.
    tr = trim(AHVParams.classic(), V=V_TRIM, h=H_TRIM)
    assert tr.alpha == pytest.approx(math.radians(1.7895), abs=1e-5)
    assert tr.beta == pytest.approx(0.1762, abs=1e-4)
    tr = trim(AHVParams.paper(), V=V_TRIM, h=H_TRIM)
    assert tr.alpha == pytest.approx(0.0106076, abs=1e-6)
    assert tr.beta == pytest.approx(0.1510407, abs=1e-6)


def test_trim_high_throttle_branch():
    p = AHVParams.classic()
    tr = trim(p, V=V_TRIM, h=47000.0)
    assert tr.beta > 1.0 and tr.residual < 1e-10
    d = derived_outputs(tr.x, p, tr.u)
    ct = d[4] / (d[1] * p.s)
    assert ct == pytest.approx(p.CT_0_hi + p.CT_b_hi * tr.beta, rel=1e-14)
    assert np.max(np.abs(reference_rhs(tr.x, tr.u, p)[0])) < 1e-10


def test_trim_climb_and_perturbed():
    p = AHVParams.paper()
    tr = trim(p, V=V_TRIM, h=H_TRIM, gamma=0.02)
    xdot = derivatives(tr.x, tr.u, p)
    assert tr.residual < 1e-10
    assert xdot[4] == pytest.approx(V_TRIM * math.sin(0.02), rel=1e-15)
    for delta in (-0.15, 0.15):
        tr = trim(p.perturbed(delta), V=V_TRIM, h=H_TRIM)
        assert tr.residual < 1e-10 and 0.0 < tr.beta < 1.0
    tr_vec = trim(p.to_vector(), V=V_TRIM, h=H_TRIM)  # flat vectors are accepted too
    assert tr_vec.alpha == trim(p, V=V_TRIM, h=H_TRIM).alpha


def test_trim_failure_is_clear():
    with pytest.raises(TrimError, match="did not converge"):
        trim(AHVParams.paper(), V=100.0, h=H_TRIM)
    with pytest.raises(ValueError, match="V > 0"):
        trim(AHVParams.paper(), V=-1.0, h=H_TRIM)


@pytest.mark.parametrize("name", SETS)
def test_decoupling_vanishes_at_trim(name):
    p = AHVParams.named(name)
    tr = trim(p, V=V_TRIM, h=H_TRIM)
    F, B = feedback_terms(tr.x, p)
    total = F + B @ tr.u
    scale = np.abs(F) + np.abs(B) @ np.abs(tr.u)
    assert np.all(np.abs(total) <= 1e-9 * scale)
    T = channel_map(tr.x, p)
    assert T[0] == V_TRIM and T[3] == H_TRIM
    assert np.all(np.abs(T[[1, 2, 4, 5, 6]]) < 1e-10)
    assert abs(np.linalg.det(B)) > 0.0


# ---------------------------------------------------------------------------------------------
# Dynamics and Lie derivatives
# ---------------------------------------------------------------------------------------------


def test_rhs_matches_reference(case):
    p, _, X, U = case
    assert rhs_error(p, X, U) < 1e-13
    Xh = X.copy()
    Xh[:, 5] = np.linspace(1.0, 2.5, len(X))  # high-throttle branch, beta = 1 exactly included
    assert rhs_error(p, Xh, U) < 1e-13


def test_channel_jacobian_vs_finite_differences(case):
    p, _, X, _ = case
    assert jacobian_fd_error(p, X) < FD_TOL
    Xh = X.copy()
    Xh[:, 5] = np.linspace(1.1, 2.5, len(X))
    assert jacobian_fd_error(p, Xh) < FD_TOL


def test_levels_are_time_derivatives(case):
    p, _, X, U = case
    errs = level_errors(p, X, U)
    assert errs["fd"] < FD_TOL
    assert errs["exact"] < 1e-12
    Xh = X.copy()
    Xh[:, 5] = np.linspace(1.1, 2.5, len(X))
    errs = level_errors(p, Xh, U)
    assert errs["fd"] < FD_TOL and errs["exact"] < 1e-12


def test_input_matrix_vs_finite_differences(case):
    p, _, X, U = case
    assert input_matrix_fd_error(p, X, U) < FD_TOL


def test_input_matrix_closed_form(case):
    # B in closed form (it is the paper's eq. (16) b_ij with dT/dalpha = 0, which holds here):
    # b11 = wn^2 cos(a) T_b/m, b12 = k (-T sin a - D_a)/m, b21 = wn^2 sin(a + g) T_b/m,
    # b22 = k (T cos(a + g) + L_a cos g - D_a sin g)/m, with k = qbar s cbar ce/Iyy.
    p, _, X, _ = case
    _, _, B = channel_terms(X, p)
    V, g, a, h, b = X[:, 0], X[:, 1], X[:, 2], X[:, 4], X[:, 5]
    qs = 0.5 * p.rho0 * np.exp(-(h - p.h0) / p.hs) * V * V * p.s
    T, T_b = qs * (p.CT_b * b + p.CT_0), qs * p.CT_b
    L_a, D_a = qs * p.CL_a, qs * (2.0 * p.CD_a2 * a + p.CD_a)
    k = qs * p.cbar * p.ce / p.Iyy
    B_cf = np.stack(
        [
            np.stack([p.wn**2 * np.cos(a) * T_b / p.m, k * (-T * np.sin(a) - D_a) / p.m], -1),
            np.stack(
                [
                    p.wn**2 * np.sin(a + g) * T_b / p.m,
                    k * (T * np.cos(a + g) + L_a * np.cos(g) - D_a * np.sin(g)) / p.m,
                ],
                -1,
            ),
        ],
        -2,
    )
    assert np.allclose(B, B_cf, rtol=1e-13, atol=0.0)


def test_channel_levels_do_not_depend_on_u(case):
    p, _, X, U = case
    J = channel_jacobian(X, p)
    # u enters x' only through q' (delta_e) and beta'' (beta_c): every level below the top has
    # exactly zero sensitivity to q and beta_dot where needed for relative degrees 3 and 4.
    for row in (0, 1, 3, 4, 5):
        assert np.all(J[:, row, 3] == 0.0) and np.all(J[:, row, 6] == 0.0)
    assert np.all(J[:, 2, 3] != 0.0) and np.all(J[:, 6, 3] != 0.0)
    # ... and the d/dt of those levels is the same for two different inputs.
    d = [np.einsum("nij,nj->ni", J, derivatives(X, Ui, p)) for Ui in (U, U[::-1])]
    assert np.array_equal(d[0][:, [0, 1, 3, 4, 5]], d[1][:, [0, 1, 3, 4, 5]])


def test_altitude_levels_match_kinematics(case):
    p, _, X, U = case
    T = channel_map(X, p)
    xd = derivatives(X, U, p)
    V, g = X[:, 0], X[:, 1]
    assert np.allclose(T[:, 4], V * np.sin(g), rtol=1e-15, atol=0.0)
    h2 = xd[:, 0] * np.sin(g) + V * xd[:, 1] * np.cos(g)
    scale = np.abs(xd[:, 0] * np.sin(g)) + np.abs(V * xd[:, 1] * np.cos(g))
    assert np.all(np.abs(T[:, 5] - h2) <= 1e-13 * scale)


def test_rhs_jacobian_vs_finite_differences(case):
    p, _, X, U = case
    A, Bu = derivatives_jacobian(X, U, p)
    A_fd = np.empty_like(A)
    for j in range(7):
        dX = np.zeros_like(X)
        dX[:, j] = FD_STEP[j]
        A_fd[:, :, j] = richardson(lambda Y: derivatives(Y, U, p), X, dX) / FD_STEP[j]
    denom = (np.abs(A) * BOX).max(axis=-1, keepdims=True)
    assert np.max(np.abs(A_fd - A) * BOX / denom) < FD_TOL
    for k in range(2):
        dU = np.zeros_like(U)
        dU[:, k] = 0.01
        col = (derivatives(X, U + dU, p) - derivatives(X, U - dU, p)) / 0.02
        assert np.allclose(col, Bu[:, :, k], rtol=1e-9, atol=1e-12)


def test_batch_equals_scalar_exactly(case):
    p, _, X, U = case
    pv = p.to_vector()
    P = np.tile(pv, (len(X), 1)) * (1.0 + 0.01 * np.arange(len(X)))[:, None] * UNCERTAIN_MASK
    P += pv * (1.0 - UNCERTAIN_MASK)
    for params in (p, pv, P):
        batch = {
            "rhs": derivatives(X, U, params),
            "A": derivatives_jacobian(X, U, params)[0],
            "T": channel_map(X, params),
            "J": channel_jacobian(X, params),
            "F": feedback_terms(X, params)[0],
            "B": feedback_terms(X, params)[1],
            "D": derived_outputs(X, params, U),
        }
        for i in range(0, len(X), 7):
            pi = params[i] if isinstance(params, np.ndarray) and params.ndim == 2 else params
            single = {
                "rhs": derivatives(X[i], U[i], pi),
                "A": derivatives_jacobian(X[i], U[i], pi)[0],
                "T": channel_map(X[i], pi),
                "J": channel_jacobian(X[i], pi),
                "F": feedback_terms(X[i], pi)[0],
                "B": feedback_terms(X[i], pi)[1],
                "D": derived_outputs(X[i], pi, U[i]),
            }
            for key, value in single.items():
                assert np.array_equal(batch[key][i], value), key
    assert derivatives(X, U, p).shape == (N_RANDOM, 7)
    assert channel_jacobian(X, p).shape == (N_RANDOM, 7, 7)
    assert feedback_terms(X[0], p)[1].shape == (2, 2)
    assert channel_terms(X, p)[2].shape == (N_RANDOM, 2, 2)


# ---------------------------------------------------------------------------------------------
# Generated code compiled with numba
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def jitted():
    """The scalar kernels compiled once with numba.njit (skips if numba is not installed)."""
    numba = pytest.importorskip("numba")
    kernels = {
        name: numba.njit(getattr(am, name))
        for name in (
            "derivatives_1d", "derivatives_jacobian_1d", "aero_1d", "channel_map_1d",
            "channel_terms_1d", "channel_jacobian_1d", "speed_of_sound_1d",
        )
    }  # fmt: skip
    terms = kernels["channel_terms_1d"]

    # The way a compiled block uses them: called from another jitted function on 1-D arrays.
    @numba.njit
    def top_levels(x, u, p):
        t = terms(x, p)
        return t[7] + t[9] * u[0] + t[10] * u[1], t[8] + t[11] * u[0] + t[12] * u[1]

    kernels["top_levels"] = top_levels
    return kernels


def test_scalar_kernels_compile_with_numba(case, jitted):
    p, tr, X, U = case
    pv = p.to_vector()
    for i in (0, 1, 2):
        x, u = X[i], U[i]
        A, Bu = derivatives_jacobian(x, u, p)
        checks = [
            ("derivatives_1d", (x, u, pv), derivatives(x, u, p)),
            ("derivatives_jacobian_1d", (x, u, pv), np.concatenate([A, Bu], axis=1)),
            ("aero_1d", (x, u, pv), derived_outputs(x, p, u)[:6]),
            ("channel_map_1d", (x, pv), channel_map(x, p)),
            ("channel_terms_1d", (x, pv), np.concatenate([a.ravel() for a in channel_terms(x, p)])),
            ("channel_jacobian_1d", (x, pv), channel_jacobian(x, p)),
        ]  # fmt: skip
        for name, args, expected in checks:
            got = np.array(jitted[name](*args))
            expected = expected.ravel()
            tol = 1e-12 * np.max(np.abs(expected))
            assert np.allclose(got, expected, rtol=1e-12, atol=tol), name

    assert jitted["speed_of_sound_1d"](X[0, 4]) == pytest.approx(am.speed_of_sound(X[0, 4]), 1e-14)

    top_levels = jitted["top_levels"]
    F, B = feedback_terms(tr.x, p)
    expected = F + B @ tr.u
    got = np.array(top_levels(tr.x, tr.u, pv))
    assert np.allclose(got, expected, rtol=1e-12, atol=1e-12 * np.max(np.abs(F)))
