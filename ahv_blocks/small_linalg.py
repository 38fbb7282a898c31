"""Small dense linear algebra in scalar code: the same on the plain and compiled paths."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

_LinAlgError = np.linalg.LinAlgError


def solve_small(a: Sequence[float], b: Sequence[float]) -> list[float]:
    """``x`` with ``A x = b``: ``a`` holds the ``n * n`` entries of ``A`` row by row, ``b`` the
    ``n`` right-hand sides (tuples, lists or 1-D arrays).

    Gaussian elimination with partial pivoting (the first largest ``|pivot|`` of each column,
    as LAPACK's ``dgetrf``), in scalar code that numba compiles in a fraction of a second and
    that runs on Python floats as fast as ``np.linalg.solve`` on small arrays; the plant uses
    it on both paths for its 7x7 channel Jacobian, so they agree to the bit. (numba's generic
    ``np.linalg.solve`` took about a third of the AHV loop's compilation.) Raises
    ``np.linalg.LinAlgError`` for an exactly singular ``A``, as ``np.linalg.solve`` does.
    """
    n = len(b)
    m = [float(v) for v in a]
    x = [float(v) for v in b]
    for k in range(n):
        piv = k
        big = abs(m[k * n + k])
        for i in range(k + 1, n):
            v = abs(m[i * n + k])
            if v > big:
                big = v
                piv = i
        if big == 0.0:
            raise _LinAlgError("Singular matrix")
        if piv != k:
            for j in range(k, n):
                m[k * n + j], m[piv * n + j] = m[piv * n + j], m[k * n + j]
            x[k], x[piv] = x[piv], x[k]
        pivot = m[k * n + k]
        for i in range(k + 1, n):
            f = m[i * n + k] / pivot
            if f != 0.0:
                for j in range(k + 1, n):
                    m[i * n + j] -= f * m[k * n + j]
                x[i] -= f * x[k]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for j in range(i + 1, n):
            s -= m[i * n + j] * x[j]
        x[i] = s / m[i * n + i]
    return x


def solve_small_array(a: Sequence[float], b: Sequence[float]) -> np.ndarray:
    """:func:`solve_small` on arrays, for the compiled path (its compiled alias): the same
    elimination, the same operations in the same order, so the same bits; the working copies
    are two arrays, not lists of boxed floats (numba builds a list element by element, and
    the AHV loop solves once per evaluation while the disturbances act)."""
    n = len(b)
    m = np.empty(n * n)
    for i in range(n * n):
        m[i] = a[i]
    x = np.empty(n)
    for i in range(n):
        x[i] = b[i]
    for k in range(n):
        piv = k
        big = abs(m[k * n + k])
        for i in range(k + 1, n):
            v = abs(m[i * n + k])
            if v > big:
                big = v
                piv = i
        if big == 0.0:
            raise _LinAlgError("Singular matrix")
        if piv != k:
            for j in range(k, n):
                m[k * n + j], m[piv * n + j] = m[piv * n + j], m[k * n + j]
            x[k], x[piv] = x[piv], x[k]
        pivot = m[k * n + k]
        for i in range(k + 1, n):
            f = m[i * n + k] / pivot
            if f != 0.0:
                for j in range(k + 1, n):
                    m[i * n + j] -= f * m[k * n + j]
                x[i] -= f * x[k]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for j in range(i + 1, n):
            s -= m[i * n + j] * x[j]
        x[i] = s / m[i * n + i]
    return x


def matvec_small(a: Sequence[float], v: Sequence[float]) -> list[float]:
    """``A v`` with ``a`` the ``n * n`` entries of ``A`` row by row (sums in index order):
    scalar code for the blocks, the same on both paths and no BLAS call per evaluation."""
    n = len(v)
    out = [0.0] * n
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += a[i * n + j] * v[j]
        out[i] = s
    return out



def matvec_small_array(a: Sequence[float], v: Sequence[float]) -> np.ndarray:
    """:func:`matvec_small` into an array, for the compiled path (its compiled alias): the
    same sums in the same order (numba builds ``[0.0] * n`` as a list, which also compiles
    slowly)."""
    n = len(v)
    out = np.empty(n)
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += a[i * n + j] * v[j]
        out[i] = s
    return out
