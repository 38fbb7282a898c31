"""The compiled half of the implicit solvers' Jacobian: eliminating the signals.

:class:`blocksim.analysis.coupling.StateJacobian` writes each block's own matrices into the
sparse coupling of the right-hand side's signals ``Y`` and states ``X``:

    Y = Gyy Y + Gyx X,        X' = Gxy Y + Gxx X,

as values ``V`` at positions ``(R, C)``, grouped by ``B``: entries ``B[0]:B[1]`` are ``Gyy``,
``B[1]:B[2]`` ``Gyx``, ``B[2]:B[3]`` ``Gxy`` and ``B[3]:B[4]`` ``Gxx``. The rows of ``Y`` are
in schedule order, so ``I - Gyy`` is lower triangular, and :func:`eliminate` gives

    dX'/dX = Gxx + Gxy (I - Gyy)^-1 Gyx

by one forward substitution over the entries, in one compiled call. The function is the same
for every diagram (its sizes are arguments), so numba compiles it once per machine and keeps
it in its disk cache beside this file.
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: The one compiled signature of :func:`eliminate`.
SIG_ELIMINATE = ("float64[:, ::1](float64[::1], int64[::1], int64[::1], int64[::1], int64, "
                 "int64, float64[:, ::1])")


def eliminate_py(V: np.ndarray, R: np.ndarray, C: np.ndarray, B: np.ndarray, n: int, ny: int,
                 Z: np.ndarray) -> np.ndarray:
    """``Gxx + Gxy (I - Gyy)^-1 Gyx`` from the entries ``V`` at ``(R, C)`` grouped by ``B``
    (see the module's docstring); ``Z`` (``ny x n``) is work space. The ``Gyy`` entries are
    sorted by row. Returns a new ``n x n`` array."""
    Z[:, :] = 0.0
    for k in range(B[1], B[2]):  # Z = Gyx
        Z[R[k], C[k]] += V[k]
    for k in range(B[0], B[1]):  # row by row: Z[r] += Gyy[r, c] Z[c], every c < r done
        r, c, v = R[k], C[k], V[k]
        for j in range(n):
            Z[r, j] += v * Z[c, j]
    A = np.zeros((n, n))
    for k in range(B[3], B[4]):
        A[R[k], C[k]] += V[k]
    for k in range(B[2], B[3]):
        i, c, v = R[k], C[k], V[k]
        for j in range(n):
            A[i, j] += v * Z[c, j]
    return A


_compiled: list[Any] = []


def eliminate() -> Any:
    """The compiled :func:`eliminate_py` (numba, loaded from its disk cache after the first
    compile on this machine).

    Raises:
        ImportError: numba is not installed.
    """
    if not _compiled:
        import numba

        fn = numba.njit(SIG_ELIMINATE, cache=True, nogil=True)(eliminate_py)
        _compiled.append(fn)
    return _compiled[0]


__all__ = ["SIG_ELIMINATE", "eliminate", "eliminate_py"]
