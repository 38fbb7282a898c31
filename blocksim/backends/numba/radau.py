"""scipy's Radau (implicit Runge-Kutta, Radau IIA of order 5) compiled once per machine.

Through ``scipy.integrate.Radau`` a step of Van der Pol at mu = 1000 costs tens of
microseconds of Python (the Newton iteration's array temporaries, ``lu_factor`` /
``lu_solve`` wrappers, the dense-output object) around a few compiled right-hand-side calls
of a microsecond. :func:`radau_source` is that solver written for numba: a module of its own
in the cache directory (not part of the shared loop module of
:mod:`blocksim.backends.numba.loops`, so that adding it recompiles none of the RK4/RK45
loops), compiled with an explicit signature on first use and cached by numba per machine.
It calls the diagram's compiled ``evaluate`` by address like the other loops, and LAPACK's
``dgetrf``/``dgetrs``/``zgetrf``/``zgetrs`` (the routines ``scipy.linalg.lu_factor`` and
``lu_solve`` call) by address (:mod:`blocksim.backends.numba.lapack`).

It is scipy's algorithm (``scipy/integrate/_ivp/radau.py``), with scipy's constants
(:data:`RADAU_CONSTANTS`, checked against scipy's module by the tests): the simplified Newton
iteration of ``solve_collocation_system`` (at most 6 iterations, its convergence-rate tests),
the error estimate (with the extra solve after a rejection), ``predict_factor``, the step
control (safety ``0.9 (2 NEWTON_MAXITER + 1) / (2 NEWTON_MAXITER + n_iter)``, factors
0.2 .. 10, no change below 1.2), the Jacobian's reuse (``current_jac``: a Newton failure with
an old Jacobian asks for a new one, a slowly converging accepted step too) and the LU
factorisations' (recomputed when the step changes), ``select_initial_step`` (order 3),
``RadauDenseOutput`` (for the Newton's starting guess and the log times), ``max_step``, the
minimum step (10 ulp of t), the time clamp below a piece's end. The products are the BLAS
calls numpy makes for scipy (``np.dot`` on arrays of the same shapes and layouts), the
element-wise complex product ``M_complex * (W[1] + 1j W[2])`` is written out as numpy's loop
computes it (with one rounding per ``a b - c d`` where its SIMD loop uses FMA instructions,
:func:`numpy_fuses_complex_products`), and the LU is LAPACK's, so the numbers are scipy's
bit for bit on the same OpenBLAS kernels (tests/fast/test_radau.py compares them with
``assert_array_equal``). Floating-point errors follow numpy (``error_model="numpy"``: a
division by zero gives inf or NaN, as numpy's scalars do in scipy's code, not an exception).

The Jacobian itself is computed in Python: the loop returns :data:`ST_NEED_JAC` with its
state in its arrays, the driver (:mod:`blocksim.backends.numba.radau_driver`) evaluates the
diagram's Jacobian or scipy's ``num_jac`` exactly as scipy's Radau would, writes it into the
loop's ``J`` and calls the loop again, which resumes where it stopped.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np

#: scipy's Radau constants (``scipy.integrate._ivp.radau``) as Python literals (each repr
#: round-trips): written out so that loading the loop does not import scipy.integrate.
RADAU_CONSTANTS: dict[str, Any] = {
    "C": [0.15505102572168222, 0.6449489742783178, 1.0],
    "E": [-10.048809399827414, 1.382142733160748, -0.3333333333333333],
    "MU_REAL": 3.637834252744496,
    "MU_COMPLEX": complex(2.6810828736277523, -3.050430199247411),
    "T": [[0.09443876248897524, -0.1412552950209542, 0.03002919410514742],
          [0.2502131229653333, 0.20412935229379994, -0.3829421127572619],
          [1.0, 1.0, 0.0]],
    "TI": [[4.178718591551904, 0.32768282076106237, 0.5233764454994495],
           [-4.178718591551904, -0.32768282076106237, 0.47662355450055044],
           [0.5028726349457868, -2.571926949855605, 0.5960392048282249]],
    "P": [[10.048809399827414, -25.62959144707664, 15.580782047249224],
          [-1.382142733160748, 10.296258113743303, -8.914115380582556],
          [0.3333333333333333, -2.6666666666666665, 3.3333333333333335]],
    "NEWTON_MAXITER": 6,
}

#: Accepted steps per call of the compiled loop: between calls Python reports progress and
#: sees Ctrl-C.
RADAU_CHUNK_STEPS = 500

SIG_RADAU = ("int64(int64[::1], int64[::1], int64, float64[::1], boolean, int64, float64, "
             "int64, float64[::1], int64[::1], float64[:, ::1], float64[:, :, ::1], "
             "float64[:, :, ::1], float64[:, ::1], float64[::1], float64[::1], "
             "float64[:, ::1], int64[::1], float64[:, ::1], float64[:, ::1], "
             "complex128[:, ::1], complex128[::1], complex128[:, ::1], int32[:, ::1], "
             "int32[::1], uint8[::1], int64[::1], float64[::1], float64[:, ::1], "
             "float64[:, ::1], float64[::1], float64[::1])")

# Slots of the float state S and the integer state I shared with the driver.
(S_T, S_H, S_B, S_BM, S_MAXSTEP, S_RTOL, S_ATOL, S_TF, S_TRES, S_TOLD, S_SQN, S_SQ3N, S_FLOOR,
 S_NTOL, S_HOLD, S_EOLD, S_LHA, S_LHOLD, S_LEOLD, S_TNEW, S_HSTEP, S_ENORM, S_HNEXT, S_HD,
 S_RATE) = range(25)
N_S = 25
(I_NFEV, I_NSTEPS, I_LOGGED, I_NEXT, I_PHASE, I_BELOW, I_RESUME, I_HAVE_OLD, I_LHAVE, I_REJ,
 I_SOL, I_CJ, I_LU, I_HASJAC, I_NLU, I_BUDGET, I_NITER, I_FMA, I_BUF) = range(19)
N_I = 19
# Rows of V (vectors of the solver's size).
V_Y, V_F, V_YN, V_FNEW, V_YO, V_SC, V_ER, V_ZE, V_BR, V_TMP, V_SC2 = range(11)
N_V = 11
# Matrices (3, n) of M: the collocation solution Z, its start Z0, Newton's W and dW, F.
M_Z, M_Z0, M_W, M_DW, M_F = range(5)
N_M = 5
# Where the loop resumes after a Jacobian (I_RESUME).
RES_NONE, RES_INIT, RES_STEP, RES_POST = range(4)
# What _step returns when it needs a Jacobian (inside the step / before committing it).
STEP_JAC, STEP_JAC_POST = 10, 11
# What the loop returns.
(ST_RUNNING, ST_DONE, ST_NONFINITE, ST_LOG_NONFINITE, ST_TOO_SMALL, ST_PAST_TROUBLE,
 ST_BELOW_FLOOR, ST_NEED_JAC, ST_BUDGET) = range(9)


_HEAD = '''"""scipy's Radau compiled (written by blocksim.backends.numba.radau; do not edit)."""

import math

import numpy as np
from numba import njit

from blocksim.backends.numba.intrinsics import call_evaluate
from blocksim.backends.numba.lapack import c_call6, c_call9, fma
'''


def radau_source() -> str:
    """The compiled Radau module's source: the constants and slot numbers, then the loop."""
    from blocksim.run.solvers import BELOW_FLOOR_STEPS

    c = RADAU_CONSTANTS
    lines = [_HEAD]
    for key in ("C", "E", "T", "TI", "P"):
        lines.append(f"_{key} = np.array({c[key]!r})")
    lines.append("_TI_REAL = _TI[0].copy()")
    lines.append("_TI_COMPLEX = _TI[1] + 1j * _TI[2]")
    lines.append(f"MU_REAL = {c['MU_REAL']!r}")
    lines.append(f"MU_COMPLEX_RE = {c['MU_COMPLEX'].real!r}")
    lines.append(f"MU_COMPLEX_IM = {c['MU_COMPLEX'].imag!r}")
    lines.append(f"NEWTON_MAXITER = {c['NEWTON_MAXITER']}")
    lines.append("MIN_FACTOR = 0.2")
    lines.append("MAX_FACTOR = 10")
    lines.append(f"BELOW_FLOOR_STEPS = {BELOW_FLOOR_STEPS}")
    prefixes = ("S_", "I_", "V_", "M_", "RES_", "ST_", "STEP_")
    for name, value in sorted(globals().items()):
        if name.startswith(prefixes) and isinstance(value, int):
            lines.append(f"{name} = {value}")
    from blocksim.backends.numba.radau_kernels import KERNELS
    from blocksim.backends.numba.radau_step import STEP

    return "\n".join(lines) + "\n" + KERNELS + STEP


#: Serialises compiling the module's functions in this process.
_lock = threading.Lock()


def radau_module() -> Any:
    """The compiled Radau module (written to the cache directory and imported once per
    process; its loop compiles, or loads from numba's cache, on :func:`prepare`)."""
    from blocksim.backends.numba import cache

    return cache.shared_module("radau", radau_source)


def prepare() -> tuple[Any, str]:
    """The loop compiled for :data:`SIG_RADAU` (or loaded from numba's cache):
    ``(dispatcher, "hit" | "miss" | "memory")``."""
    fn = radau_module().radau
    with _lock:
        if fn.signatures:
            return fn, "memory"
        fn.compile(SIG_RADAU)
    return fn, "hit" if sum(fn.stats.cache_hits.values()) else "miss"


_fused: list[bool] = []


def numpy_fuses_complex_products() -> bool:
    """Whether numpy's complex multiplication rounds ``ar br - ai bi`` once (its SIMD loop
    with FMA instructions, on a CPU that has them) rather than each product: the compiled
    Newton iteration computes ``M_complex * (W[1] + 1j W[2])`` the same way (found once per
    process from numpy's own results on a few values)."""
    if not _fused:
        rng = np.random.default_rng(12345)
        a = rng.standard_normal(64) + 1j * rng.standard_normal(64)
        c = complex(2.6810828736277523 / 3.7e-3, -3.050430199247411 / 3.7e-3)
        got = c * a
        plain = (c.real * a.real - c.imag * a.imag) + 1j * (c.real * a.imag + c.imag * a.real)
        _fused.append(not np.array_equal(got, plain))
    return _fused[0]


def is_cached() -> bool:
    """Whether the loop is compiled in this process or numba's disk cache holds it for this
    machine (its index, current for the module file; reads one small file)."""
    fn = radau_module().radau
    if fn.signatures:
        return True
    try:  # numba's own check of its index: present and made from this very file
        return bool(fn._cache._cache_file._load_index())
    except Exception:  # noqa: BLE001 - numba's internals moved, or no cache: say no
        return False


def applies(n_states: int, rtol: float, atol: float, max_step: float,
            jac: dict[str, Any] | None) -> bool:
    """Whether the compiled loop reproduces scipy's Radau for these settings and Jacobian
    options (``blocksim.analysis.jacobian.solver_jacobian``'s): states, scalar tolerances
    scipy takes as they are (``rtol >= 100 eps``, ``atol >= 0``), ``max_step > 0``, and a
    dense Jacobian (a callable returning arrays, a constant array, or none: scipy's dense
    differences). A sparse one (``jac_sparsity``, a CSC-returning ``jac``) makes scipy use
    SuperLU and grouped differences: that run keeps scipy's solver."""
    eps = float(np.finfo(float).eps)
    if not (n_states > 0 and np.isscalar(rtol) and np.isscalar(atol)
            and float(rtol) >= 100 * eps and float(atol) >= 0.0 and float(max_step) > 0.0):
        return False
    opts = jac or {}
    if opts.get("jac_sparsity") is not None or set(opts) - {"jac", "jac_sparsity"}:
        return False
    fn = opts.get("jac")
    if fn is None:
        return True
    if callable(fn):  # the diagram's StateJacobian, dense (its sparse flag off)
        return not bool(getattr(fn, "sparse", True))
    return isinstance(fn, np.ndarray)


__all__ = ["RADAU_CHUNK_STEPS", "RADAU_CONSTANTS", "SIG_RADAU", "applies", "is_cached",
           "numpy_fuses_complex_products", "prepare",
           "radau_module", "radau_source"]
